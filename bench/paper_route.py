"""The paper-size route end to end: the S preset prior (173M, the paper's linear head) on a
tokenizer of the paper's code shapes (6 groups x 128 codes x 128 dims), trained a few steps,
saved, loaded through the pipeline, sampled with guidance, saved and reloaded as a pipeline
folder (the same sample again), and its sample evaluated.

    python -m bench paper_route                       # CPU, 3 steps, batch 4 (minutes)
    python bench/paper_route.py --device cuda --flow-steps 300 --batch-size 64 \\
        --corpus small --tokenizer-steps 300 --sample-batch 32 --name gpu_flow

No quality is implied (a few steps); what it checks is that every stage runs at full width on
the device with the shapes the paper uses, so a first GPU run meets no shape or device bug.
The tokenizer is narrow (width 16) and briefly trained: the prior only sees its code shapes.
The evaluator is a small one trained briefly on the same corpus; the sample's numbers are the
protocol's per-motion quantities (distance to its caption, retrieval rank among 32 test
captions, smoothness) and mean nothing about the method at this training length.

Writes bench/results/<name>.json (default paper_route_<device>): stages run, shapes, parameter
count, seconds per stage, the sample's metrics. `bench/gpu_flow.sh` runs this with CUDA.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

from bench.common import check_device, write_result  # noqa: E402

PROMPT = "a person walks forward"
PROMPT_TOKENS = "a/DET person/NOUN walk/VERB forward/ADV".split()
RANK_POOL = 32  # captions the sample is ranked among, as in R-Precision


class _Stages:
    """Seconds per named stage, synchronising the device so GPU work is counted."""

    def __init__(self, device: str):
        self.device = device
        self.seconds: dict[str, float] = {}

    def run(self, name: str, fn):
        if self.device.startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        out = fn()
        if self.device.startswith("cuda"):
            torch.cuda.synchronize()
        self.seconds[name] = time.perf_counter() - start
        print(f"{name}: {self.seconds[name]:.1f} s", flush=True)
        return out


def paper_tokenizer_config(steps: int):
    """The `tiny` tokenizer run, widened to the paper's codes: K = 128 entries of d = 128."""
    from mogeflow.tokenizer.config import TokenizerConfig, train_preset

    return train_preset("tiny", steps=steps,
                        tokenizer=TokenizerConfig(width=16, code_dim=128, num_codes=128, depth=1))


def sample_metrics(motion, dataset, evaluator) -> dict:
    """The one sample's per-motion protocol quantities."""
    from mogeflow.eval.smoothness import clip_smoothness

    test = dataset.split("test")
    pool = [PROMPT_TOKENS] + [list(s.captions[0].tokens) for s in test
                              if s.captions[0].text != PROMPT][:RANK_POOL - 1]
    text_emb = evaluator.encode_texts(pool)
    motion_emb = evaluator.encode_motions([motion.features])[0]
    dist = np.linalg.norm(text_emb - motion_emb, axis=1)
    smooth = clip_smoothness(motion.features, motion.skeleton)
    return {"frames": int(motion.features.shape[0]),
            "finite": bool(np.isfinite(motion.features).all() and np.isfinite(motion.joints).all()),
            "distance_to_caption": float(dist[0]),
            "caption_rank_among_32": int((dist < dist[0]).sum()) + 1,
            "embedding_norm": float(np.linalg.norm(motion_emb)),
            "yaw_travel_deg": smooth.yaw_travel, "yaw_travel_1s_deg": smooth.yaw_travel_1s,
            "jitter_deg": smooth.jitter, "jerk_m_per_s3": smooth.jerk}


def run(work: Path, *, device: str, corpus: str, tokenizer_steps: int, flow_steps: int,
        batch_size: int, evaluator_steps: int, sample_steps: int, guidance: float,
        sample_batch: int) -> dict:
    from mogeflow.data import load_dataset
    from mogeflow.eval.train_evaluator import EvaluatorTrainConfig, train_evaluator
    from mogeflow.flow.train import CodeCaptionSet, FlowTrainConfig, train_flow
    from mogeflow.pipeline import MoGeFlowPipeline
    from mogeflow.tokenizer.train import train_tokenizer

    stages = _Stages(device)
    ds = stages.run("corpus", lambda: load_dataset("builtin", size=corpus, progress=False))
    tok = stages.run("tokenizer_train", lambda: train_tokenizer(
        ds, paper_tokenizer_config(tokenizer_steps), work / "tok", device=device,
        progress=False).tokenizer)
    sets = stages.run("code_export", lambda: [CodeCaptionSet.from_export(
        tok.export_codes(ds, s, work / f"{s}.npz", progress=False), ds, tok)
        for s in ("train", "val")])
    config = FlowTrainConfig.for_preset(
        "S", steps=flow_steps, batch_size=batch_size, warmup_steps=max(1, flow_steps // 6),
        val_every=flow_steps, val_batches=1, checkpoint_every=flow_steps, log_every=1)
    prior_dir = stages.run("flow_train_and_save", lambda: train_flow(
        tok, *sets, config, work / "flow", device=device,
        tokenizer_dir=work / "tok" / "tokenizer", progress=False))
    pipe = stages.run("pipeline_load", lambda: MoGeFlowPipeline.from_pretrained(
        prior_dir, device=device))
    motion = stages.run("sample_one", lambda: pipe([PROMPT], [196], steps=sample_steps,
                                                   guidance=guidance, seed=0)[0])
    stages.run("pipeline_save", lambda: pipe.save_pretrained(work / "pipeline"))
    reloaded = stages.run("pipeline_reload", lambda: MoGeFlowPipeline.from_pretrained(
        work / "pipeline", device=device))
    again = stages.run("sample_one_reloaded", lambda: reloaded(
        [PROMPT], [196], steps=sample_steps, guidance=guidance, seed=0)[0])
    evaluator = stages.run("evaluator_train", lambda: train_evaluator(
        ds, EvaluatorTrainConfig(steps=evaluator_steps, batch_size=32, eval_every=
                                 evaluator_steps, checkpoint_every=evaluator_steps),
        out_dir=work / "evaluator", device=device, progress=False))
    metrics = stages.run("evaluate_sample", lambda: sample_metrics(motion, ds, evaluator))
    result = {}
    if sample_batch > 1:
        prompts = [PROMPT] * sample_batch
        pipe(prompts, [196] * sample_batch, steps=sample_steps, guidance=guidance, seed=0)
        stages.run("sample_batch", lambda: pipe(prompts, [196] * sample_batch,
                                                steps=sample_steps, guidance=guidance, seed=0))
        result["sampling_ms_per_motion"] = 1000 * stages.seconds["sample_batch"] / sample_batch
    field = pipe.prior.field
    history = [json.loads(line) for line in
               (work / "flow" / "history.jsonl").read_text().splitlines()]
    return {
        "device": torch.cuda.get_device_name() if device.startswith("cuda") else device,
        "ran": ["built-in corpus", "tokenizer train + export codes", "S prior train + save",
                "pipeline load (prior folder)", "guided sample", "save_pretrained + reload + "
                "the same sample", "evaluator train", "sample evaluation"],
        "corpus": corpus,
        "tokenizer": {"steps": tokenizer_steps, **{k: getattr(tok.config, k) for k in (
            "width", "code_dim", "num_codes")}, "groups": len(tok.group_names)},
        "flow": {"preset": "S", "steps": flow_steps, "batch_size": batch_size,
                 "velocity_head": field.config.velocity_head, "hidden": field.config.hidden,
                 "depth": field.config.depth, "heads": field.config.heads,
                 "field_parameters": sum(p.numel() for p in field.parameters()),
                 "text_encoder": pipe.text_encoder.__class__.__name__,
                 "history": history},
        "sample": {"prompt": PROMPT, "frames": 196, "solver_steps": sample_steps,
                   "guidance": guidance, "features_shape": list(motion.features.shape),
                   "joints_shape": list(motion.joints.shape),
                   "codes_shape": list(motion.codes.shape),
                   "reloaded_sample_max_abs_difference": float(
                       np.abs(again.features - motion.features).max()), **metrics},
        "evaluator_steps": evaluator_steps,
        "seconds": stages.seconds, **result,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python bench/paper_route.py")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--corpus", default="tiny", help="built-in corpus size")
    parser.add_argument("--tokenizer-steps", type=int, default=20)
    parser.add_argument("--flow-steps", type=int, default=3)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--evaluator-steps", type=int, default=20)
    parser.add_argument("--sample-steps", type=int, default=10)
    parser.add_argument("--guidance", type=float, default=4.0)
    parser.add_argument("--sample-batch", type=int, default=1,
                        help="also time a batch of this many 196-frame samples (> 1)")
    parser.add_argument("--name", help="result stem (default paper_route_<device>)")
    parser.add_argument("--work-dir", help="keep the artifacts here (default: a temp folder)")
    args = parser.parse_args(argv if argv is not None else [])
    check_device(args.device)
    options = dict(device=args.device, corpus=args.corpus, tokenizer_steps=args.tokenizer_steps,
                   flow_steps=args.flow_steps, batch_size=args.batch_size,
                   evaluator_steps=args.evaluator_steps, sample_steps=args.sample_steps,
                   guidance=args.guidance, sample_batch=args.sample_batch)
    name = args.name or f"paper_route_{args.device.split(':')[0]}"
    if args.work_dir:
        result = run(Path(args.work_dir), **options)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            result = run(Path(tmp), **options)
    write_result(name, result)


if __name__ == "__main__":
    main(sys.argv[1:])
