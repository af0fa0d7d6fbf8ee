"""Flow prior benchmark: sampling speed and FLOP/s on this machine; quality when given artifacts.

    python -m bench flow                      # speed only (builds cpu-sized artifacts itself)
    python bench/flow.py --pipeline DIR --quality --skip-speed --repeats 5
                                              # + R@3 / FID / sweep with the frozen evaluator

Speed: 32 prompts x 196 frames, 10 Euler steps with guidance (one batched cond+uncond forward
per step), `cpu` presets, end to end through the pipeline (text encoding, ODE, projection,
decoding, joint recovery): ms per motion (target <= 100 ms on 2 cores). Achieved FLOP/s of the
prior's forward (counted by torch's FlopCounterMode) is set against a large matmul measured in
the same run. Results: bench/results/flow.json (speed) and flow_quality.{json,md} (`--name`
for another stem; flow_quality_linear_head.md is the paper's linear head, same budget).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

from bench.common import RESULTS, best_of, write_result  # noqa: E402

PROMPTS = ["a person walks forward", "a person jumps in place", "someone turns left slowly",
           "a man kicks with his right leg"]


def matmul_flops(n: int = 2048) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    return 2 * n ** 3 / best_of(lambda: a @ b, repeats=3)


def cpu_artifacts(root: Path):
    """A cpu-preset tokenizer (1 step) and prior (1 step) on the tiny corpus: right sizes for
    timing, no quality implied."""
    from mogeflow.data import load_dataset
    from mogeflow.flow.code_captions import code_caption_sets
    from mogeflow.flow.train import FlowTrainConfig, train_flow
    from mogeflow.tokenizer.config import train_preset
    from mogeflow.tokenizer.train import train_tokenizer

    ds = load_dataset("builtin", size="tiny", progress=False)
    tok = train_tokenizer(ds, train_preset("cpu", steps=1), root / "tok", device="cpu",
                          progress=False).tokenizer
    sets = code_caption_sets(tok, ds, root / "codes", progress=False)
    return train_flow(tok, *sets, FlowTrainConfig.for_preset("cpu", steps=1, val_batches=1),
                      root / "flow", tokenizer_dir=root / "tok" / "tokenizer", progress=False)


def speed(pipe, batch: int = 32, frames: int = 196, steps: int = 10, guidance: float = 4.0
          ) -> dict:
    prompts = [PROMPTS[i % len(PROMPTS)] for i in range(batch)]
    seconds = best_of(lambda: pipe(prompts, [frames] * batch, steps=steps, guidance=guidance,
                                   seed=0), repeats=3)
    field = pipe.prior.field
    cfg = field.config
    x = torch.randn(2 * batch, frames // 4, cfg.num_groups, cfg.group_dim)
    text = pipe.text_encoder.encode(prompts + [""] * batch)
    args = dict(**text.as_conditions(), frame_mask=torch.ones(2 * batch, frames // 4,
                                                              dtype=torch.bool))
    t = torch.rand(2 * batch)
    with torch.no_grad():
        with FlopCounterMode(display=False) as counter:
            field(x, t, **args)
        forward_s = best_of(lambda: field(x, t, **args), repeats=3)
    flops = counter.get_total_flops()
    reference = matmul_flops()
    return {"batch": batch, "frames": frames, "euler_steps": steps, "guidance": guidance,
            "ms_per_motion": 1000 * seconds / batch, "target_ms_per_motion": 100,
            "forward_gflop": flops / 1e9, "forward_ms": 1000 * forward_s,
            "forward_gflops_per_s": flops / forward_s / 1e9,
            "matmul_gflops_per_s": reference / 1e9,
            "fraction_of_matmul": flops / forward_s / reference,
            "field_parameters": sum(p.numel() for p in field.parameters())}


def sweep_settings(steps_grid, guidance_grid, base_steps: int = 10, base_guidance: float = 4.0
                   ) -> list[tuple[int, float, str]]:
    """(steps, guidance, terminal) rows, one factor at a time around (10, 4.0): every steps
    count at the base guidance with both terminals, every guidance at the base steps (nearest).
    The full cross product costs 24 protocol rows; this is 10 with the same grids."""
    rows = [(n, base_guidance, mode) for n in steps_grid for mode in ("nearest", "continuous")]
    rows += [(base_steps, s, "nearest") for s in guidance_grid if s != base_guidance]
    return rows


def quality(pipe, dataset, repeats: int, steps_grid, guidance_grid) -> dict:
    """The evaluator table for each setting of `sweep_settings`, beside the real-motion row and
    the tokenizer's reconstruction (the FID floor any prior on this tokenizer faces), plus each
    row's attribute accuracy on the split's whole clips."""
    from mogeflow.eval.attributes import attribute_accuracy
    from mogeflow.eval.protocol import evaluate, tokenizer_reconstruction
    from mogeflow.eval.train_evaluator import load_evaluator

    rows = {"tokenizer reconstruction": tokenizer_reconstruction(pipe.tokenizer)}
    for n, s, mode in sweep_settings(steps_grid, guidance_grid):
        rows[f"euler{n} s={s:g} {mode}"] = (
            lambda c, lengths, seed, n=n, s=s, mode=mode:
            pipe.generate_fn(c, lengths, seed, steps=n, guidance=s, terminal=mode))
    result = evaluate(rows, dataset, split="test", repeats=repeats, mm_prompts=0,
                      evaluator=load_evaluator(dataset))
    print(result.table())
    attributes = {"real motion": attribute_accuracy(dataset, "test")}
    attributes.update({name: attribute_accuracy(dataset, "test", fn)
                       for name, fn in rows.items()})
    return {**result.to_dict(), "attributes": attributes}


def quality_markdown(table: dict) -> str:
    """| row | R@1 | R@2 | R@3 | FID | MM-Dist | Diversity | R@3 / real | attribute acc. |"""
    from mogeflow.baselines.comparison import interval_cell

    metrics = ("R@1", "R@2", "R@3", "FID", "MM-Dist", "Diversity")
    real = table["summary"]["real motion"]["R@3"]["mean"]
    lines = ["| row | " + " | ".join(metrics) + " | R@3 / real | attribute acc. |",
             "|---" * (len(metrics) + 3) + "|"]
    for row, summary in table["summary"].items():
        cells = [interval_cell(summary[m]) for m in metrics]
        lines.append(f"| {row} | " + " | ".join(cells) +
                     f" | {summary['R@3']['mean'] / real:.3f} | " +
                     interval_cell(table["attributes"].get(row)) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--pipeline", help="pipeline or prior folder (default: build cpu-size)")
    parser.add_argument("--tokenizer", help="the prior's tokenizer folder, for a prior folder "
                                            "that records none")
    parser.add_argument("--dataset", default="builtin")
    parser.add_argument("--size", default="small")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quality", action="store_true", help="also run the evaluator table")
    parser.add_argument("--steps-grid", type=int, nargs="+", default=[10, 25, 50])
    parser.add_argument("--guidance-grid", type=float, nargs="+",
                        default=[1.0, 2.0, 4.0, 6.0, 8.0])
    parser.add_argument("--skip-speed", action="store_true")
    parser.add_argument("--name", default="flow_quality",
                        help="results file stem under bench/results (default flow_quality)")
    args = parser.parse_args(argv if argv is not None else [])
    from mogeflow.pipeline import MoGeFlowPipeline

    with tempfile.TemporaryDirectory() as tmp:
        source = args.pipeline or cpu_artifacts(Path(tmp))
        pipe = MoGeFlowPipeline.from_pretrained(source, tokenizer_dir=args.tokenizer)
        if not args.skip_speed:
            run_speed(pipe, args)
        if args.quality:
            from mogeflow.data import load_dataset

            ds = load_dataset(args.dataset, size=args.size, progress=False)
            table = quality(pipe, ds, args.repeats, args.steps_grid, args.guidance_grid)
            write_result(args.name, {"pipeline": str(args.pipeline), "repeats": args.repeats,
                                          "prior": pipe.info.train, "table": table})
            (RESULTS / f"{args.name}.md").write_text(
                f"# MoGeFlow prior sweep ({args.repeats} repeats, test split of "
                f"{ds.name}; prior {args.pipeline})\n\n" + quality_markdown(table))


def run_speed(pipe, args) -> None:
    start = time.perf_counter()
    # on a shared machine one thread often beats two (no hand-offs between busy cores)
    by_threads = {}
    for threads in sorted({1, os.cpu_count() or 1}):
        torch.set_num_threads(threads)
        by_threads[threads] = speed(pipe)
    best = min(by_threads.values(), key=lambda r: r["ms_per_motion"])
    write_result("flow", {"speed": best, "speed_by_threads": by_threads,
                          "pipeline": str(args.pipeline or "cpu-size, untrained"),
                          "speed_seconds": time.perf_counter() - start})


if __name__ == "__main__":
    main(sys.argv[1:])
