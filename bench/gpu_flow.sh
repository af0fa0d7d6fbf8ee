#!/usr/bin/env bash
# GPU check of the paper-size route (< 8 minutes on one H100), the same code path as the CPU
# check `python -m bench paper_route`: the small built-in corpus, a narrow tokenizer with the
# paper's code shapes (6 x 128 x 128) trained 300 steps, the S preset prior (175M, linear head)
# trained 300 steps at batch 64 and saved, loaded through the pipeline, one guided sample
# (10 Euler steps, s = 4), a save_pretrained round trip, a briefly trained evaluator scoring the
# sample, and sampling of 32 prompts x 196 frames timed. Writes bench/results/gpu_flow.json.
# Run from the repository root: bash bench/gpu_flow.sh
set -euo pipefail
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 MPLBACKEND=Agg
PY=${PY:-.venv/bin/python}
"$PY" bench/paper_route.py --device cuda --corpus small --tokenizer-steps 300 \
    --flow-steps 300 --batch-size 64 --evaluator-steps 300 --sample-batch 32 --name gpu_flow \
    ${WORK:+--work-dir "$WORK"}
