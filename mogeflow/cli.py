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
    page = Path(result.report).with_suffix(".html")
    print(f"report: {page} (and {Path(result.report).name})" if page.exists()
          else f"report: {result.report}")
    return 0


def _cmd_demo(args) -> int:
    args.preset, args.from_notebook, args.only = "demo", None, None
    return _cmd_run(args)


WRITERS = (".mp4", ".gif", ".npy", ".bvh", ".npz")


def _check_sample_args(args) -> None:
    """Every argument of `mogeflow sample`, with the pipeline's own checks, before any load."""
    from mogeflow.checks import (
        check_lengths,
        check_number,
        check_prompts,
        check_sampling,
        check_seed,
    )
    from mogeflow.flow.length import min_frames_for
    from mogeflow.motion.skeleton import SKELETONS

    if (args.prompt is None) == (args.timeline is None):
        raise ValueError("give either a prompt or --timeline FILE (one 'seconds<TAB>prompt' "
                         "per line), not both or neither")
    if args.timeline is not None:
        from mogeflow.flow.compose import read_timeline

        if args.frames is not None:
            raise ValueError("--frames does not apply to --timeline: each row gives its "
                             "seconds")
        check_number(args.transition, "--transition")
        args.rows = read_timeline(args.timeline)
    else:
        check_prompts([args.prompt], name="prompt")
    # the prior's own shortest length (HumanML3D 40, KIT-ML 24) is checked once it is loaded
    check_lengths(args.frames, 1, name="--frames",
                  min_frames=min(min_frames_for(s) for s in SKELETONS))
    check_sampling(steps=args.steps, guidance=args.guidance, solver=args.solver,
                   terminal=args.terminal, guidance_interval=args.guidance_interval,
                   head_temperature=args.head_temperature,
                   names={k: f"--{k.replace('_', '-')}" for k in
                          ("steps", "guidance", "solver", "terminal", "guidance_interval",
                           "head_temperature")})
    if args.guidance_interval is not None and args.timeline is not None:
        raise ValueError("--guidance-interval applies to one prompt, not to --timeline (its "
                         "transitions set their own guidance)")
    if args.head_temperature is not None and args.timeline is not None:
        raise ValueError("--head-temperature applies to one prompt, not to --timeline (a "
                         "timeline samples the field at temperature 1)")
    check_seed(args.seed, name="--seed")
    out = Path(args.out)
    if out.suffix not in WRITERS:
        raise ValueError(f"--out must end in one of {list(WRITERS)}, got {out.name!r}")
    if not out.parent.is_dir():
        raise ValueError(f"--out: folder {str(out.parent)!r} does not exist")
    _check_bvh_args(args, out)
    if args.prior == "builtin":
        from mogeflow.pretrained import pretrained_folder

        pretrained_folder("builtin")
        return
    prior = Path(args.prior)
    if not prior.is_dir():
        raise ValueError(f"--prior: no trained prior at {args.prior}; train one with "
                         "`mogeflow run` (its 03_flow_training/prior folder) or pass --prior DIR")
    if not ((prior / "pipeline.json").is_file() or (prior / "config.json").is_file()):
        raise ValueError(f"--prior: {args.prior} holds neither pipeline.json nor a prior "
                         "config.json; pass a save_pretrained or train_flow folder")


def _bvh_outputs(args, out: Path) -> list[Path]:
    """The BVH files `sample` writes: --out when it ends in .bvh, and --bvh [PATH]."""
    paths = [out] if out.suffix == ".bvh" else []
    if args.bvh is not None:
        paths.append(out.with_suffix(".bvh") if args.bvh is True else Path(args.bvh))
    return list(dict.fromkeys(paths))


def _check_bvh_args(args, out: Path) -> None:
    """--bvh PATH, --rig and --rig-mapping: the rig template must parse and fit its mapping."""
    from mogeflow.motion.bvh_retarget import check_template

    if args.bvh not in (None, True):
        path = Path(args.bvh)
        if path.suffix != ".bvh":
            raise ValueError(f"--bvh must end in .bvh, got {path.name!r}")
        if not path.parent.is_dir():
            raise ValueError(f"--bvh: folder {str(path.parent)!r} does not exist")
    if args.rig_mapping is not None and args.rig is None:
        raise ValueError("--rig-mapping maps the joints of a --rig template; pass --rig too")
    if args.rig is None:
        return
    if not _bvh_outputs(args, out):
        raise ValueError("--rig needs a BVH output: pass --bvh [PATH] or --out NAME.bvh")
    if args.rig_mapping is not None and not Path(args.rig_mapping).is_file():
        raise ValueError(f"--rig-mapping: no JSON mapping file at {args.rig_mapping}")
    try:
        check_template(args.rig, args.rig_mapping)
    except (ValueError, FileNotFoundError) as err:
        raise ValueError(f"--rig: {err}") from None


def _cmd_sample(args) -> int:
    _check_sample_args(args)
    from mogeflow.pipeline import MoGeFlowPipeline
    from mogeflow.viz import to_gif, to_mp4, to_npy

    pipeline = MoGeFlowPipeline.from_pretrained(args.prior)
    settings = dict(steps=args.steps, guidance=args.guidance, solver=args.solver,
                    terminal=args.terminal, seed=args.seed)
    if args.timeline is not None:
        try:
            motion = pipeline.compose(args.rows, transition_seconds=args.transition,
                                      **settings)
        except ValueError as err:
            raise ValueError(f"--timeline {args.timeline}: {err}") from None
    else:
        motion = pipeline([args.prompt], lengths=args.frames,
                          guidance_interval=args.guidance_interval,
                          head_temperature=args.head_temperature, **settings)[0]
    out = Path(args.out)
    writers = {".mp4": to_mp4, ".gif": to_gif, ".npy": to_npy,
               ".npz": lambda m, p: m.save(p)}
    bvh_paths = _bvh_outputs(args, out)
    if out.suffix != ".bvh":
        writers[out.suffix](motion, out)
        print(f"wrote {out} ({motion.num_frames} frames, {motion.duration:.1f} s)")
    for path in bvh_paths:
        motion.to_bvh(path, rig=args.rig, mapping=args.rig_mapping)
        on = f" on the rig of {args.rig}" if args.rig else ""
        print(f"wrote {path} ({motion.num_frames} frames, {motion.duration:.1f} s{on})")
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


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (the usage is one `--help` away)."""

    def error(self, message: str):
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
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
    sample.add_argument("prompt", nargs="?", default=None,
                        help="the motion to generate (or give --timeline)")
    sample.add_argument("--timeline", default=None, metavar="FILE",
                        help="compose one long motion from FILE: one 'seconds<TAB>prompt' "
                             "per line")
    sample.add_argument("--transition", type=float, default=2.0,
                        help="seconds regenerated around each --timeline boundary")
    sample.add_argument("--prior", default="builtin",
                        help="a trained prior or pipeline folder (default: 'builtin', the "
                             "pretrained pipeline that ships with the package)")
    sample.add_argument("--out", default="sample.mp4", help=".mp4 | .gif | .npy | .bvh | .npz")
    sample.add_argument("--bvh", nargs="?", const=True, default=None, metavar="PATH",
                        help="also write a BVH, at PATH or beside --out")
    sample.add_argument("--rig", default=None, metavar="TEMPLATE.bvh",
                        help="write the BVH on this character's skeleton (its hierarchy, "
                        "rest pose and channels; CMU, HumanIK, Mixamo, SMPL or Biovision "
                        "joint names, else --rig-mapping)")
    sample.add_argument("--rig-mapping", default=None, metavar="MAP.json",
                        help="joint mapping of the --rig template (the format of `python -m "
                        "data_prep.bvh_folder --help`)")
    sample.add_argument("--frames", type=int, default=None,
                        help="length in frames (HumanML3D 40..196 at 20 fps, KIT-ML 24..196 "
                             "at 12.5 fps); default: predicted from the prompt")
    sample.add_argument("--steps", type=int, default=None,
                        help="ODE steps (default: the pipeline's; 10 for 'builtin')")
    sample.add_argument("--guidance", type=float, default=None,
                        help="guidance scale (default: the pipeline's; 2.0 for 'builtin')")
    sample.add_argument("--guidance-interval", type=float, nargs=2, default=None,
                        metavar=("LO", "HI"),
                        help="guide only for flow time LO <= t <= HI (t = 0 noise, 1 data); "
                             "default: everywhere")
    sample.add_argument("--head-temperature", type=float, default=None,
                        help="the codebook head's softmax temperature (> 0; default 1, as "
                             "trained; below 1 leans to the likeliest codes)")
    sample.add_argument("--solver", default=None, help="euler | heun | midpoint")
    sample.add_argument("--terminal", default=None, help="nearest | continuous")
    sample.add_argument("--seed", type=int, default=0)
    sample.set_defaults(func=_cmd_sample)

    presets = sub.add_parser("presets", help="list the chain presets")
    presets.set_defaults(func=_cmd_presets)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run a command; a bad argument or input is one line on stderr and exit status 2."""
    args = build_parser().parse_args(argv)
    if getattr(args, "out", "") is None:
        args.out = f"runs/{args.preset}"
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
