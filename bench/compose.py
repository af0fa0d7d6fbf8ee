"""Composition of long motions from timelines of built-in test captions (`pipe.compose`).

Held-out sequences: chains of 3-4 whole test-split clips of the small built-in corpus (no
real mocap), about 30 s each, fixed seeds; each row of a timeline is one clip's first
caption for that clip's duration. Per sequence:

- `compose`: `pipe.compose(timeline)` (context 2 s, transition 2 s, blended prompts);
- `no_transition`: the same without the transition pass (sequential continuation only);
- `stitched`: each row generated alone (`pipe([caption], [frames])`) and the features
  concatenated, then decoded to joints once (root trajectory continuous, poses jump);
- `alone`: the rows generated alone, each its own motion.

Measures:
- Seam spike. The speed of a frame step is its largest joint displacement; at a boundary b
  the spike is the largest step within 1 frame of b (`mogeflow.eval.seams`). The "source" is
  the rows generated alone, placed end to end; its typical step at the same frames is the
  median step of those alone motions within 1 s of b, their own seam step excluded (the last
  second of the outgoing row, the first of the incoming one). Ratio = spike / that step. The
  `seam_ratio_local`: the spike over the same motion's own median step within 1 s of b
  (the spike's steps excluded), i.e. whether the seam stands out from its surroundings; the
  same local ratio of real motion at the built-in clips' own action changes (ground-truth
  segment starts inside a clip) is the level of a natural transition.
  Also reported: the spike against the source's median step over the whole sequence
  (`seam_spike`, as bench/edit.py reports it) and at every seam between held and generated
  latent frames inside the composition (window edges).
- Attribute accuracy (`mogeflow.eval.attributes.check_clip` against each row's clip's ground
  truth): each composed row's frames against the same prompt generated alone, and real motion.
- Foot skating (the protocol's measure, `physics_summary`: mean slide of feet in contact
  below 5 cm, m/frame) over +-0.5 s around each boundary against the same motion's frames
  away from boundaries, the alone motions, and real motion (whole test clips of the chains).

Artifacts: the cpu recipe's prior (800 steps, endpoint weighting + code cross-entropy) and its
tokenizer from bench/flow_recipe.py's cache ($MOGEFLOW_CACHE/bench/flow_recipe); never
retrained here. Run by hand, one thread: `nice -n 10 python bench/compose.py` ->
bench/results/compose.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

from bench.common import write_result  # noqa: E402

SETTINGS = dict(steps=10, guidance=2.0, solver="euler", terminal="nearest")
TRANSITION_SECONDS, CONTEXT_SECONDS = 2.0, 2.0
SEQUENCES, TARGET_SECONDS, MIN_CLIP_FRAMES = 8, 30.0, 120
SKATE_HALF_WINDOW = 10  # frames each side of a boundary (0.5 s at 20 fps)
TYPICAL_WINDOW = 20     # frames each side of a boundary for the typical step (1 s)


def frame_steps(joints: np.ndarray) -> np.ndarray:
    """(T-1,) largest joint displacement of each frame step (step k: frame k -> k + 1)."""
    return np.linalg.norm(np.diff(joints.astype(np.float64), axis=0), axis=-1).max(-1)


def spike(joints: np.ndarray, b: int) -> float:
    """Largest step within 1 frame of boundary frame b (steps b-2 .. b, as `seam_spike`)."""
    s = frame_steps(joints)
    return float(s[max(0, b - 2):min(len(s), b + 1)].max())


def typical_step(before: np.ndarray, after: np.ndarray) -> float:
    """Median step of the last second of `before` and the first second of `after` (joints)."""
    return float(np.median(np.concatenate([frame_steps(before[-TYPICAL_WINDOW - 1:]),
                                           frame_steps(after[:TYPICAL_WINDOW + 1])])))


def local_step(joints: np.ndarray, b: int) -> float:
    """Median step of the same motion within 1 s of boundary frame b, the spike's own steps
    (b-2 .. b) excluded: how fast the motion moves around the seam."""
    s = frame_steps(joints)
    return float(np.median(np.concatenate([s[max(0, b - 2 - TYPICAL_WINDOW):max(0, b - 2)],
                                           s[b + 1:b + 1 + TYPICAL_WINDOW]])))


def skating(joints: np.ndarray) -> float:
    from mogeflow.eval.attributes import physics_summary

    return physics_summary([joints])["foot_skating_m_per_frame"]


def accuracy(joints: np.ndarray, attrs: dict) -> list[bool]:
    from mogeflow.eval.attributes import check_clip

    return [c.ok for c in check_clip(joints, attrs)]


def chains(dataset, rng: np.random.Generator, count: int = SEQUENCES) -> list[list]:
    """`count` chains of distinct whole test clips with ground truth, each chain 3-4 clips
    and about TARGET_SECONDS long."""
    pool = []
    for s in dataset.split("test"):
        attrs = dataset.attributes(s.clip)
        if s.start == 0 and s.name == s.clip and attrs is not None and not attrs.get("real") \
                and s.length >= MIN_CLIP_FRAMES:
            pool.append((s, attrs))
    order = rng.permutation(len(pool))
    out, used = [], 0
    for _ in range(count):
        chain, seconds = [], 0.0
        while (seconds < TARGET_SECONDS or len(chain) < 3) and len(chain) < 4:
            s, attrs = pool[order[used]]
            used += 1
            chain.append((s, attrs))
            seconds += s.length / dataset.fps
        out.append(chain)
    return out


def summary(values) -> dict:
    v = np.asarray(list(values), dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"n": 0}
    return {"median": float(np.median(v)), "mean": float(v.mean()), "max": float(v.max()),
            "n": int(v.size)}


def evaluate(pipe, dataset, sequences: list[list]) -> dict:
    from mogeflow.eval.seams import seam_spike
    from mogeflow.motion.motion import Motion

    fps = dataset.fps
    rows = []
    for k, chain in enumerate(sequences):
        timeline = [(s.captions[0].text, s.length / fps) for s, _ in chain]
        composed = pipe.compose(timeline, transition_seconds=TRANSITION_SECONDS,
                                context_seconds=CONTEXT_SECONDS, seed=k, **SETTINGS)
        plain = pipe.compose(timeline, transition_seconds=0.0, context_seconds=CONTEXT_SECONDS,
                             seed=k, **SETTINGS)
        info = composed.meta["compose"]
        frames = [seg["frames"] for seg in info["segments"]]
        alone = [pipe([text], [b - a], seed=k, **SETTINGS)[0]
                 for (text, _), (a, b) in zip(timeline, frames, strict=True)]
        stitched = Motion.from_features(np.concatenate([m.features for m in alone]),
                                        fps=fps)
        real = [dataset.motion(s) for s, _ in chain]
        bounds = info["boundaries"]
        typical = [typical_step(alone[i].joints, alone[i + 1].joints)
                   for i in range(len(alone) - 1)]
        row = {"sequence": k, "clips": [s.name for s, _ in chain],
               "timeline": [[t, round(sec, 2)] for t, sec in timeline],
               "frames": composed.num_frames, "seconds": composed.num_frames / fps,
               "boundaries": bounds, "transitions": info["transitions"],
               "typical_step_m": typical}
        for name, m in (("compose", composed), ("no_transition", plain),
                        ("stitched", stitched)):
            row[f"seam_ratio_{name}"] = [spike(m.joints, b) / t
                                         for b, t in zip(bounds, typical, strict=True)]
            row[f"seam_ratio_local_{name}"] = [spike(m.joints, b) / local_step(m.joints, b)
                                               for b in bounds]
            row[f"seam_spike_vs_source_median_{name}"] = seam_spike(stitched, m, bounds).tolist()
        # every held/generated seam inside the composition (window edges), against its median
        edges = sorted({e for w in info["windows"] for e in w["generated"]
                        if 0 < e < composed.num_frames})
        row["window_edge_spike_vs_own_median"] = seam_spike(composed, composed, edges).tolist()
        # real motion at its own action changes (ground-truth segment starts inside a clip)
        real_ratios = []
        for m, (_, attrs) in zip(real, chain, strict=True):
            for seg in attrs["segments"][1:]:
                b = int(seg["start"])
                if TYPICAL_WINDOW < b < m.num_frames - TYPICAL_WINDOW - 1:
                    real_ratios.append(spike(m.joints, b) / local_step(m.joints, b))
        row["seam_ratio_real_action_changes"] = real_ratios
        # attribute accuracy per row: composed frames vs the prompt alone vs real motion
        for name, per_row in (
                ("compose", [composed.joints[a:b] for a, b in frames]),
                ("no_transition", [plain.joints[a:b] for a, b in frames]),
                ("alone", [m.joints for m in alone]), ("real", [m.joints for m in real])):
            row[f"attribute_checks_{name}"] = [accuracy(j, attrs) for j, (_, attrs) in
                                               zip(per_row, chain, strict=True)]
        # foot skating around the boundaries and away from them
        near = np.zeros(composed.num_frames, dtype=bool)
        for b in bounds:
            near[max(0, b - SKATE_HALF_WINDOW):b + SKATE_HALF_WINDOW] = True
        for name, m in (("compose", composed), ("no_transition", plain),
                        ("stitched", stitched)):
            row[f"skate_at_seams_{name}"] = [skating(m.joints[max(0, b - SKATE_HALF_WINDOW):
                                                              b + SKATE_HALF_WINDOW])
                                             for b in bounds]
            row[f"skate_away_from_seams_{name}"] = float(np.nanmean(
                [skating(m.joints[a:b]) for a, b in _runs(~near[:m.num_frames])]))
        row["skate_alone"] = [skating(m.joints) for m in alone]
        row["skate_real"] = [skating(m.joints) for m in real]
        rows.append(row)
        print(f"{k + 1}/{len(sequences)}: {composed.num_frames / fps:.1f} s, seam ratio "
              f"compose {np.round(row['seam_ratio_compose'], 2).tolist()} stitched "
              f"{np.round(row['seam_ratio_stitched'], 2).tolist()}", flush=True)
    return aggregate(rows)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) of each run of True of at least 3 frames."""
    out, start = [], None
    for i, v in enumerate([*mask.tolist(), False]):
        if v and start is None:
            start = i
        elif not v and start is not None:
            if i - start >= 3:
                out.append((start, i))
            start = None
    return out


def aggregate(rows: list[dict]) -> dict:
    def flat(key):
        return [v for r in rows for v in r[key]]

    def share(key):
        flags = [ok for r in rows for checks in r[key] for ok in checks]
        return float(np.mean(flags)) if flags else float("nan")

    def per_row_share(key):
        return [float(np.mean(c)) if c else float("nan") for r in rows for c in r[key]]

    out = {"sequences": len(rows), "seconds": summary(r["seconds"] for r in rows),
           "boundaries": len(flat("boundaries"))}
    for name in ("compose", "no_transition", "stitched"):
        out[f"seam_ratio_{name}"] = summary(flat(f"seam_ratio_{name}"))
        out[f"seam_ratio_local_{name}"] = summary(flat(f"seam_ratio_local_{name}"))
        out[f"seam_spike_vs_source_median_{name}"] = summary(
            flat(f"seam_spike_vs_source_median_{name}"))
    out["seam_ratio_real_action_changes"] = summary(flat("seam_ratio_real_action_changes"))
    out["window_edge_spike_vs_own_median"] = summary(flat("window_edge_spike_vs_own_median"))
    for name in ("compose", "no_transition", "alone", "real"):
        out[f"attribute_accuracy_{name}"] = share(f"attribute_checks_{name}")
    alone = per_row_share("attribute_checks_alone")
    for name in ("compose", "no_transition"):
        mine = per_row_share(f"attribute_checks_{name}")
        out[f"attribute_accuracy_ratio_{name}_vs_alone"] = (
            out[f"attribute_accuracy_{name}"] / out["attribute_accuracy_alone"])
        out[f"rows_at_least_0.8x_alone_{name}"] = float(np.mean(
            [m >= 0.8 * a for m, a in zip(mine, alone, strict=True) if np.isfinite(a)]))
    for name in ("compose", "no_transition", "stitched"):
        out[f"skate_at_seams_{name}"] = summary(flat(f"skate_at_seams_{name}"))
        out[f"skate_away_from_seams_{name}"] = summary(r[f"skate_away_from_seams_{name}"]
                                                       for r in rows)
    out["skate_alone"] = summary(flat("skate_alone"))
    out["skate_real"] = summary(flat("skate_real"))
    out["rows"] = rows
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", default=None,
                        help="flow_recipe's artifact cache (default $MOGEFLOW_CACHE/bench/"
                             "flow_recipe)")
    parser.add_argument("--seed", type=int, default=0, help="draws the chains")
    parser.add_argument("--sequences", type=int, default=SEQUENCES)
    args = parser.parse_args(argv if argv is not None else [])

    import torch

    from bench.flow_recipe import LEVERS
    from mogeflow.baselines.comparison import cached_tokenizer
    from mogeflow.configs import config_to_dict
    from mogeflow.data import load_dataset
    from mogeflow.data.split_cache import cache_root
    from mogeflow.fingerprint import fingerprint_json, short
    from mogeflow.flow.train import FlowTrainConfig
    from mogeflow.pipeline import MoGeFlowPipeline
    from mogeflow.tokenizer.config import train_preset
    from mogeflow.tokenizer.frozen import FrozenTokenizer

    # One thread: on a shared machine two OpenMP threads spin-wait and cost ~10x the CPU.
    torch.set_num_threads(1)
    root = Path(args.root) if args.root else cache_root() / "bench" / "flow_recipe"
    dataset = load_dataset("builtin", size="small")
    config = train_preset("cpu", steps=1000)
    key = short(fingerprint_json({"dataset": dataset.fingerprint,
                                  "config": config_to_dict(config)}))
    if not (root / f"tokenizer-{config.tokenizer.kind}-{key}").is_dir():
        parser.error(f"no cached cpu tokenizer under {root}: run `python -m bench "
                     "flow_recipe` first (this benchmark does not train)")
    tok_dir = cached_tokenizer(dataset, config, root)
    tokenizer = FrozenTokenizer.load(tok_dir)
    flow = FlowTrainConfig.for_preset("cpu", steps=800, **LEVERS["endpoint_code_ce"])
    key = short(fingerprint_json({"tokenizer": tokenizer.fingerprint,
                                  "config": config_to_dict(flow)}))
    prior_dir = root / f"flow-endpoint_code_ce-{key}" / "prior"
    if not (prior_dir / "config.json").is_file():
        parser.error(f"no cached cpu-recipe prior at {prior_dir}: run `python -m bench "
                     "flow_recipe --levers endpoint_code_ce` first")
    pipe = MoGeFlowPipeline.from_pretrained(prior_dir, tokenizer=tokenizer)
    sequences = chains(dataset, np.random.default_rng(args.seed), args.sequences)
    start = time.perf_counter()
    results = evaluate(pipe, dataset, sequences)
    name = "compose" if args.sequences == SEQUENCES else f"compose_{args.sequences}"
    write_result(name, {
        "dataset": dataset.name, "dataset_fingerprint": dataset.fingerprint,
        "tokenizer": {"folder": str(tok_dir), "fingerprint": tokenizer.fingerprint},
        "prior": {"folder": str(prior_dir), "fingerprint": pipe.info.fingerprint,
                  "recipe": "cpu preset, 800 steps, endpoint weighting + code cross-entropy"},
        "settings": SETTINGS, "transition_seconds": TRANSITION_SECONDS,
        "context_seconds": CONTEXT_SECONDS, "chain_seed": args.seed,
        "evaluation_seconds": time.perf_counter() - start, **results,
        "note": "seam_ratio_*: largest joint step within 1 frame of each boundary over the "
                "source's typical step at the same frames (source = the rows generated "
                "alone; typical = median step of the outgoing row's last second and the "
                "incoming row's first second); target <= 1.5. seam_ratio_local_*: the spike over "
                "the same motion's median step within 1 s of the boundary (the spike's steps "
                "excluded); seam_ratio_real_action_changes: that local ratio of real motion "
                "at its own ground-truth action changes. "
                "seam_spike_vs_source_median_*: seams.seam_spike against the stitched source's "
                "median step over the whole sequence (bench/edit.py's definition). "
                "attribute_accuracy_*: share of passed attribute checks of every row (the "
                "composed row's frames; alone: the same prompt and length generated alone). "
                "skate_*: the protocol's foot skating (m/frame, feet in contact below 5 cm) "
                "in +-0.5 s around each boundary / elsewhere / whole alone and real clips.",
    })


if __name__ == "__main__":
    main(sys.argv[1:])
