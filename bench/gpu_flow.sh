#!/usr/bin/env bash
# GPU check of the flow prior (< 8 minutes on one H100): build the small built-in corpus,
# train a cpu-preset tokenizer briefly, train the S preset prior (175M) for 300 steps, then time
# sampling of 32 prompts x 196 frames with 10 Euler steps and guidance. Writes
# bench/results/gpu_flow.json. Run from the repository root: bash bench/gpu_flow.sh
set -euo pipefail
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 MPLBACKEND=Agg
PY=${PY:-.venv/bin/python}
WORK=${WORK:-$(mktemp -d)}
"$PY" - "$WORK" <<'PYEOF'
import json, sys, time
from pathlib import Path

import torch

from bench.common import write_result
from mogeflow.data import load_dataset
from mogeflow.flow.train import CodeCaptionSet, FlowTrainConfig, train_flow
from mogeflow.pipeline import MoGeFlowPipeline
from mogeflow.tokenizer.config import train_preset
from mogeflow.tokenizer.train import train_tokenizer

work = Path(sys.argv[1])
assert torch.cuda.is_available(), "no CUDA device"
t0 = time.perf_counter()
ds = load_dataset("builtin", size="small", progress=False)
tok = train_tokenizer(ds, train_preset("cpu", steps=300), work / "tok", device="cuda",
                      progress=False).tokenizer
sets = [CodeCaptionSet.from_export(tok.export_codes(ds, s, work / f"{s}.npz", progress=False),
                                   ds, tok) for s in ("train", "val")]
t1 = time.perf_counter()
config = FlowTrainConfig.for_preset("S", steps=300, warmup_steps=50, lr=2e-4, val_every=100,
                                    checkpoint_every=300)
prior_dir = train_flow(tok, *sets, config, work / "flow", device="cuda",
                       tokenizer_dir=work / "tok" / "tokenizer", progress=False)
torch.cuda.synchronize()
t2 = time.perf_counter()
pipe = MoGeFlowPipeline.from_pretrained(prior_dir, device="cuda")
prompts = ["a person walks forward", "a person jumps in place"] * 16
pipe(prompts, [196] * 32, steps=10, guidance=4.0, seed=0)
torch.cuda.synchronize()
t3 = time.perf_counter()
pipe(prompts, [196] * 32, steps=10, guidance=4.0, seed=0)
torch.cuda.synchronize()
t4 = time.perf_counter()
history = [json.loads(l) for l in (work / "flow" / "history.jsonl").read_text().splitlines()]
write_result("gpu_flow", {
    "device": torch.cuda.get_device_name(), "data_and_tokenizer_s": t1 - t0,
    "flow_S_300_steps_s": t2 - t1, "flow_steps_per_s": 300 / (t2 - t1),
    "sampling_ms_per_motion_32x196_euler10_cfg": 1000 * (t4 - t3) / 32,
    "val_flow": [r["val_flow"] for r in history if "val_flow" in r]})
PYEOF
