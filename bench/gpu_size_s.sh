#!/usr/bin/env bash
# GPU comparison at the paper's field size, the CPU headline's question asked at S: MoGeFlow
# (lever size_S: the S field, 756 wide, 12 deep, 14 heads, with the cpu preset's recipe) on the
# shipped PartVQ and on its shuffled codebook, beside a categorical prior of the same body,
# `STEPS` optimiser steps each (default 2000) from training seed `SEED` (default 0), scored with
# the shipped evaluator on the headline's draws (test split, `REPEATS` repeats, default 5,
# guidance 2). One call of bench/geometry_control.py; run bench/gpu_flow.sh first, the shape
# and device check of the paper route, in its own call. Writes
# bench/results/geometry_control_size_S[_seed<N>].{json,md}; the priors stay under $ROOT
# (default runs/bench_gpu) for a rerun that scores without retraining. Time not measured: at an
# estimated 0.05-0.1 s per S step on one H100, three priors of 2000 steps take 5-10 minutes.
# Run from the repository root: bash bench/gpu_size_s.sh
set -euo pipefail
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 MPLBACKEND=Agg
PY=${PY:-.venv/bin/python}
"$PY" bench/geometry_control.py --lever size_S --device cuda --steps "${STEPS:-2000}" \
    --seed "${SEED:-0}" --repeats "${REPEATS:-5}" --threads 8 --root "${ROOT:-runs/bench_gpu}"
