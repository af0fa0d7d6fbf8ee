"""The `mogeflow` command: run the notebook chain, generate from a prompt, run the demo."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _cmd_run(args) -> int:
    from mogeflow.pipeline_runner import NotebookFailed, run_chain

    try:
        result = run_chain(args.preset, args.out, start_from=args.from_notebook,
                           only=args.only, dataset=args.dataset)
    except NotebookFailed as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"report: {result.report}")
    return 0


def _cmd_demo(args) -> int:
    args.preset, args.from_notebook, args.only = "demo", None, None
    return _cmd_run(args)


def _cmd_sample(args) -> int:
    from mogeflow.pipeline import MoGeFlowPipeline

    if not Path(args.prior).is_dir():
        print(f"error: no trained prior at {args.prior}; train one with `mogeflow run` "
              "(its 03_flow_training/prior folder) or pass --prior DIR", file=sys.stderr)
        return 2
    pipeline = MoGeFlowPipeline.from_pretrained(args.prior)
    motion = pipeline([args.prompt], lengths=[args.frames] if args.frames else None,
                      steps=args.steps, guidance=args.guidance, solver=args.solver,
                      terminal=args.terminal, seed=args.seed)[0]
    out = Path(args.out)
    from mogeflow.viz import export

    writers = {".mp4": export.to_mp4, ".gif": export.to_gif, ".npy": export.to_npy,
               ".bvh": export.to_bvh, ".npz": lambda m, p: m.save(p)}
    if out.suffix not in writers:
        print(f"error: --out must end in one of {sorted(writers)}, got {out.name}",
              file=sys.stderr)
        return 2
    writers[out.suffix](motion, out)
    print(f"wrote {out} ({motion.num_frames} frames, {motion.duration:.1f} s)")
    if args.bvh:
        export.to_bvh(motion, out.with_suffix(".bvh"))
        print(f"wrote {out.with_suffix('.bvh')}")
    return 0


def preset_table(presets: dict) -> str:
    """The chain presets as a text table: one row per setting, one column per preset, then
    the prompts (once when every preset shares them)."""
    from dataclasses import asdict

    settings = {name: asdict(preset) for name, preset in presets.items()}
    fields = [f for f in next(iter(settings.values())) if f not in ("name", "notebooks",
                                                                     "prompts")]
    rows = [["setting", *settings]] + [
        [field, *("-" if s[field] is None else str(s[field]) for s in settings.values())]
        for field in fields]
    widths = [max(len(row[c]) for row in rows) for c in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip()
             for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    prompts = {name: s["prompts"] for name, s in settings.items()}
    shared = len(set(prompts.values())) == 1
    for name, texts in ([("every preset", next(iter(prompts.values())))] if shared
                        else prompts.items()):
        lines += ["", f"prompts of {name}:", *(f"  {text}" for text in texts)]
    return "\n".join(lines)


def _cmd_presets(args) -> int:
    from mogeflow.pipeline_runner import PRESETS

    print(preset_table(PRESETS))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mogeflow", description="MoGeFlow: text-to-motion through codebook geometry.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="run or resume the notebook chain under one run folder")
    run.add_argument("--preset", default="tiny", help="tiny | demo | bench | paper")
    run.add_argument("--out", default=None, help="run folder (default runs/PRESET)")
    run.add_argument("--from", dest="from_notebook", default=None,
                     help="rerun from this notebook on, e.g. 03_flow_training")
    run.add_argument("--only", nargs="+", default=None, help="run just these notebooks")
    run.add_argument("--dataset", default="builtin",
                     help="'builtin' or the path of a HumanML3D/KIT-ML folder")
    run.set_defaults(func=_cmd_run)

    demo = sub.add_parser("demo", help="the main job: the demo preset on the built-in corpus")
    demo.add_argument("--out", default="runs/demo")
    demo.add_argument("--dataset", default="builtin")
    demo.set_defaults(func=_cmd_demo)

    sample = sub.add_parser("sample", help="generate one motion from a prompt")
    sample.add_argument("prompt")
    sample.add_argument("--prior", required=True, help="a trained prior folder")
    sample.add_argument("--out", default="sample.mp4", help=".mp4 | .gif | .npy | .bvh | .npz")
    sample.add_argument("--bvh", action="store_true", help="also write a BVH beside --out")
    sample.add_argument("--frames", type=int, default=None, help="length (40..196 at 20 fps); "
                        "default: predicted from the prompt")
    sample.add_argument("--steps", type=int, default=25)
    sample.add_argument("--guidance", type=float, default=4.0)
    sample.add_argument("--solver", default="euler", help="euler | heun | midpoint")
    sample.add_argument("--terminal", default="nearest", help="nearest | continuous")
    sample.add_argument("--seed", type=int, default=0)
    sample.set_defaults(func=_cmd_sample)

    presets = sub.add_parser("presets", help="list the chain presets")
    presets.set_defaults(func=_cmd_presets)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "out", "") is None:
        args.out = f"runs/{args.preset}"
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
