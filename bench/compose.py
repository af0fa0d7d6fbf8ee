"""Composition of long motions from timelines of built-in test captions (`pipe.compose`).

Held-out sequences: 32 chains of 3-4 whole test-split clips of the small built-in corpus (no
real mocap; 32 chains use most of its 188 such clips), about 30 s each, fixed seeds; each row
of a timeline is one clip's first caption for that clip's duration. Per sequence:

- `compose`: `pipe.compose(timeline)` (context 2 s, transition 2 s, blended prompts at
  guidance 1 over the transitions, planted feet held over the transitions);
- the variants of `VARIANTS`, one factor changed at a time against `before` (guidance 2
  over the transitions, no foot lock): the foot lock, transition guidance 0 / 1 / 1.5, no
  transition pass, transition 1 s / 3 s, context 1 s / 4 s;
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

Verdicts. Each target measure (median seam ratio <= 1.5, attribute accuracy >= 0.8x alone,
skating added at the seams <= 0: the mean over sequences of seam skating minus the same
sequence's skating away from seams) comes with a 95% percentile interval from resampling the
sequences with replacement (2000 resamples, seed 0; a sequence's seams stay together): "met"
or "not met" only when the whole interval lies on one side of the target, else "undecided".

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
SEQUENCES, TARGET_SECONDS, MIN_CLIP_FRAMES = 32, 30.0, 120
BOOTSTRAP = 2000        # resamples of the sequences for the 95% intervals
# pipe.compose settings compared, one factor at a time against `before` (the method before
# the foot lock and the transition guidance); MAIN is the method as shipped
MAIN = "compose"
_BEFORE = dict(transition_seconds=TRANSITION_SECONDS, context_seconds=CONTEXT_SECONDS,
               foot_lock=False, transition_guidance=None)
VARIANTS = {
    MAIN: dict(transition_seconds=TRANSITION_SECONDS, context_seconds=CONTEXT_SECONDS),
    "before": _BEFORE,
    "foot_lock": _BEFORE | dict(foot_lock=True),
    "transition_guidance_0": _BEFORE | dict(transition_guidance=0.0),
    "transition_guidance_1": _BEFORE | dict(transition_guidance=1.0),
    "transition_guidance_1.5": _BEFORE | dict(transition_guidance=1.5),
    "no_transition": _BEFORE | dict(transition_seconds=0.0),
    "transition_1s": _BEFORE | dict(transition_seconds=1.0),
    "transition_3s": _BEFORE | dict(transition_seconds=3.0),
    "context_1s": _BEFORE | dict(context_seconds=1.0),
    "context_4s": _BEFORE | dict(context_seconds=4.0),
}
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


def variant_rows(pipe, timeline, seed: int, kwargs: dict, bounds, typical, chain
                 ) -> dict:
    """One compose variant of a sequence: its seam, attribute and skating measures."""
    m = pipe.compose(timeline, seed=seed, **SETTINGS, **kwargs)
    info = m.meta["compose"]
    if info["boundaries"] != bounds:
        raise RuntimeError(f"variant {kwargs} moved the boundaries {bounds} -> "
                           f"{info['boundaries']}")
    frames = [seg["frames"] for seg in info["segments"]]
    row = seam_measures(m.joints, bounds, typical)
    row["attribute_checks"] = [accuracy(m.joints[a:b], attrs)
                               for (a, b), (_, attrs) in zip(frames, chain, strict=True)]
    return row | {"motion": m}


def seam_measures(joints: np.ndarray, bounds: list[int], typical: list[float]) -> dict:
    """Seam ratios and foot skating at / away from the seams of one motion's joints."""
    near = np.zeros(len(joints), dtype=bool)
    for b in bounds:
        near[max(0, b - SKATE_HALF_WINDOW):b + SKATE_HALF_WINDOW] = True
    return {
        "seam_ratio": [spike(joints, b) / t for b, t in zip(bounds, typical, strict=True)],
        "seam_ratio_local": [spike(joints, b) / local_step(joints, b) for b in bounds],
        "skate_at_seams": [skating(joints[max(0, b - SKATE_HALF_WINDOW):b + SKATE_HALF_WINDOW])
                           for b in bounds],
        "skate_away_from_seams": float(np.nanmean([skating(joints[a:b])
                                                    for a, b in _runs(~near)]))}


def evaluate(pipe, dataset, sequences: list[list], variants: dict[str, dict]) -> dict:
    from mogeflow.eval.seams import seam_spike
    from mogeflow.flow.compose import plan_timeline
    from mogeflow.motion.motion import Motion

    fps = dataset.fps
    rows = []
    for k, chain in enumerate(sequences):
        timeline = [(s.captions[0].text, s.length / fps) for s, _ in chain]
        info = plan_timeline(timeline, fps,
                             transition_seconds=variants[MAIN]["transition_seconds"],
                             context_seconds=variants[MAIN]["context_seconds"]).to_dict()
        frames = [seg["frames"] for seg in info["segments"]]
        bounds = info["boundaries"]
        num_frames = frames[-1][1]
        alone = [pipe([text], [b - a], seed=k, **SETTINGS)[0]
                 for (text, _), (a, b) in zip(timeline, frames, strict=True)]
        stitched = Motion.from_features(np.concatenate([m.features for m in alone]),
                                        fps=fps)
        real = [dataset.motion(s) for s, _ in chain]
        typical = [typical_step(alone[i].joints, alone[i + 1].joints)
                   for i in range(len(alone) - 1)]
        row = {"sequence": k, "clips": [s.name for s, _ in chain],
               "timeline": [[t, round(sec, 2)] for t, sec in timeline],
               "frames": num_frames, "seconds": num_frames / fps,
               "boundaries": bounds, "transitions": info["transitions"],
               "typical_step_m": typical, "variants": {}}
        for name, kwargs in variants.items():
            v = variant_rows(pipe, timeline, k, kwargs, bounds, typical, chain)
            m = v.pop("motion")
            v["seam_spike_vs_source_median"] = seam_spike(stitched, m, bounds).tolist()
            if name == MAIN:
                # every held/generated seam inside the composition (window edges)
                edges = sorted({e for w in m.meta["compose"]["windows"]
                                for e in w["generated"] if 0 < e < m.num_frames})
                row["window_edge_spike_vs_own_median"] = seam_spike(m, m, edges).tolist()
            row["variants"][name] = v
        stitched_row = seam_measures(stitched.joints, bounds, typical)
        stitched_row["seam_spike_vs_source_median"] = seam_spike(stitched, stitched,
                                                                 bounds).tolist()
        row["stitched"] = stitched_row
        # real motion at its own action changes (ground-truth segment starts inside a clip)
        real_ratios = []
        for m, (_, attrs) in zip(real, chain, strict=True):
            for seg in attrs["segments"][1:]:
                b = int(seg["start"])
                if TYPICAL_WINDOW < b < m.num_frames - TYPICAL_WINDOW - 1:
                    real_ratios.append(spike(m.joints, b) / local_step(m.joints, b))
        row["seam_ratio_real_action_changes"] = real_ratios
        row["attribute_checks_alone"] = [accuracy(m.joints, attrs) for m, (_, attrs) in
                                         zip(alone, chain, strict=True)]
        row["attribute_checks_real"] = [accuracy(m.joints, attrs) for m, (_, attrs) in
                                        zip(real, chain, strict=True)]
        row["skate_alone"] = [skating(m.joints) for m in alone]
        row["skate_real"] = [skating(m.joints) for m in real]
        rows.append(row)
        print(f"{k + 1}/{len(sequences)}: {num_frames / fps:.1f} s, seam ratio "
              + ", ".join(f"{n} {np.round(v['seam_ratio'], 2).tolist()}"
                          for n, v in row["variants"].items()), flush=True)
    return aggregate(rows, list(variants))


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


def _share(rows_checks: list[list[list[bool]]]) -> float:
    flags = [ok for checks in rows_checks for row in checks for ok in row]
    return float(np.mean(flags)) if flags else float("nan")


def statistics(rows: list[dict], name: str) -> dict:
    """The verdict measures of variant `name` over `rows` (one number each)."""
    def flat(key):
        return [x for r in rows for x in r["variants"][name][key]]

    at = [float(np.mean(r["variants"][name]["skate_at_seams"])) for r in rows]
    away = [r["variants"][name]["skate_away_from_seams"] for r in rows]
    return {
        "seam_ratio_median": float(np.median(flat("seam_ratio"))),
        "seam_ratio_local_median": float(np.median(flat("seam_ratio_local"))),
        "attribute_accuracy_ratio_vs_alone": (
            _share([r["variants"][name]["attribute_checks"] for r in rows])
            / _share([r["attribute_checks_alone"] for r in rows])),
        "skate_at_seams_mean": float(np.mean(at)),
        "skate_away_from_seams_mean": float(np.mean(away)),
        "skate_added_at_seams": float(np.mean(np.subtract(at, away)))}


# target side of each verdict measure: (bound, True when the measure must stay at or below it)
TARGETS = {"seam_ratio_median": (1.5, True), "attribute_accuracy_ratio_vs_alone": (0.8, False),
           "skate_added_at_seams": (0.0, True)}


def bootstrap(rows: list[dict], name: str, resamples: int = BOOTSTRAP, seed: int = 0) -> dict:
    """Each measure of `statistics` with a 95% percentile interval over sequences resampled
    with replacement (a sequence's seams stay together) and a verdict against its target:
    met / not met when the whole interval lies on one side, else undecided."""
    rng = np.random.default_rng(seed)
    point = statistics(rows, name)
    draws = [statistics([rows[i] for i in rng.integers(0, len(rows), len(rows))], name)
             for _ in range(resamples)]
    out = {}
    for key, value in point.items():
        lo, hi = np.percentile([d[key] for d in draws], [2.5, 97.5])
        entry = {"value": value, "ci95": [float(lo), float(hi)]}
        if key in TARGETS:
            bound, at_most = TARGETS[key]
            inside = (hi <= bound, lo >= bound) if at_most else (lo >= bound, hi <= bound)
            entry["target"] = f"{'<=' if at_most else '>='} {bound:g}"
            entry["verdict"] = "met" if inside[0] else "not met" if inside[1] else \
                "undecided (the interval spans the target)"
        out[key] = entry
    return out


def aggregate(rows: list[dict], variants: list[str]) -> dict:
    def flat(key):
        return [v for r in rows for v in r[key]]

    out = {"sequences": len(rows), "seconds": summary(r["seconds"] for r in rows),
           "boundaries": len(flat("boundaries")), "bootstrap_resamples": BOOTSTRAP,
           "verdict": bootstrap(rows, MAIN),
           "variants": {name: bootstrap(rows, name) for name in variants}}
    for name in variants:
        for key in ("seam_ratio", "seam_ratio_local", "seam_spike_vs_source_median",
                    "skate_at_seams"):
            out["variants"][name][key] = summary(v for r in rows
                                                 for v in r["variants"][name][key])
    for key in ("seam_ratio", "seam_ratio_local", "seam_spike_vs_source_median",
                "skate_at_seams"):
        out[f"stitched_{key}"] = summary(v for r in rows for v in r["stitched"][key])
    out["stitched_skate_away_from_seams"] = summary(r["stitched"]["skate_away_from_seams"]
                                                    for r in rows)
    out["seam_ratio_real_action_changes"] = summary(flat("seam_ratio_real_action_changes"))
    out["window_edge_spike_vs_own_median"] = summary(flat("window_edge_spike_vs_own_median"))
    out["attribute_accuracy_alone"] = _share([r["attribute_checks_alone"] for r in rows])
    out["attribute_accuracy_real"] = _share([r["attribute_checks_real"] for r in rows])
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
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS),
                        help=f"compose settings to measure ({MAIN!r} is always measured)")
    args = parser.parse_args(argv if argv is not None else [])
    variants = {name: VARIANTS[name] for name in dict.fromkeys([MAIN, *args.variants])}

    import torch

    from bench.flow_recipe import lever_config
    from mogeflow.baselines.comparison import cached_tokenizer
    from mogeflow.configs import config_to_dict
    from mogeflow.data import load_dataset
    from mogeflow.data.split_cache import cache_root
    from mogeflow.fingerprint import fingerprint_json, short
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
    flow = lever_config("endpoint_code_ce", 800)
    key = short(fingerprint_json({"tokenizer": tokenizer.fingerprint,
                                  "config": config_to_dict(flow)}))
    prior_dir = root / f"flow-endpoint_code_ce-{key}" / "prior"
    if not (prior_dir / "config.json").is_file():
        parser.error(f"no cached cpu-recipe prior at {prior_dir}: run `python -m bench "
                     "flow_recipe --levers endpoint_code_ce` first")
    pipe = MoGeFlowPipeline.from_pretrained(prior_dir, tokenizer=tokenizer)
    sequences = chains(dataset, np.random.default_rng(args.seed), args.sequences)
    start = time.perf_counter()
    results = evaluate(pipe, dataset, sequences, variants)
    name = "compose" if args.sequences == SEQUENCES else f"compose_{args.sequences}"
    write_result(name, {
        "dataset": dataset.name, "dataset_fingerprint": dataset.fingerprint,
        "tokenizer": {"folder": str(tok_dir), "fingerprint": tokenizer.fingerprint},
        "prior": {"folder": str(prior_dir), "fingerprint": pipe.info.fingerprint,
                  "recipe": "cpu preset, 800 steps, endpoint weighting + code cross-entropy"},
        "settings": SETTINGS, "variant_settings": variants, "chain_seed": args.seed,
        "evaluation_seconds": time.perf_counter() - start, **results,
        "tried_outside_variants": "a smoothstep blend schedule over the transition instead "
                                  "of the linear one (Window.blend_weight patched, guidance 2 "
                                  "over the transition, foot lock on, these 32 sequences): "
                                  "seam ratio 1.88 [1.60, 2.36], local 1.33 [1.13, 1.50], "
                                  "skating added -0.0030: no better than linear (1.76), "
                                  "not shipped",
        "note": "verdict / variants.*: each target measure with a 95% interval over "
                "sequences resampled with replacement and met / not met / undecided (the "
                "interval spans the target); skate_added_at_seams = mean over sequences of "
                "(mean skating within 0.5 s of its seams - its skating away from them). "
                "seam_ratio_*: largest joint step within 1 frame of each boundary over the "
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
