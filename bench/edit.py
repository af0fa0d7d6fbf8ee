"""Motion editing on built-in test clips that layer an arm action over a leg action.

Per clip: regenerate the arm groups with a caption naming a NEW arm action (legs kept) and
measure (a) kept groups' codes (exact) and the legs' decoded joint trajectories against the
source's decoding, (b) the attribute checks of the new arm action, (c) the seam spike of a
temporal arm edit; beside it, the whole motion regenerated from the same combined caption.

Artifacts (a briefly trained tokenizer and prior on the built-in `small` corpus) are cached
in runs/bench_edit/ and reused. Run: `nice -n 10 python -m bench edit`. Or edit with a prior
trained elsewhere (its folder names its tokenizer), written to edit_NAME.json:

    python bench/edit.py --prior runs/bench_quality/cpu/flow-partvq-.../prior --name cpu_prior \
        [--tokenizer runs/bench_tokenizer/partvq/tokenizer]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import write_result
from data_prep.builtin.phrases import clip_captions
from data_prep.builtin.program import LAYERS, sample_params
from mogeflow.configs import config_to_dict
from mogeflow.data import load_dataset
from mogeflow.eval.attributes import check_clip
from mogeflow.eval.seams import seam_spike
from mogeflow.flow.code_captions import code_caption_sets
from mogeflow.flow.model import preset_config
from mogeflow.flow.train import FlowTrainConfig, train_flow
from mogeflow.motion.motion import Motion
from mogeflow.motion.physics import bone_length_drift
from mogeflow.pipeline import MoGeFlowPipeline, source_codes
from mogeflow.tokenizer.config import train_preset
from mogeflow.tokenizer.frozen import FrozenTokenizer
from mogeflow.tokenizer.train import train_tokenizer

RUNS = Path(__file__).resolve().parents[1] / "runs" / "bench_edit"
TOKENIZER_STEPS = 800
PRIOR_STEPS = 4000
SETTINGS = dict(steps=32, guidance=4.0, solver="euler", terminal="nearest")
ARM_CHECKS = ("wave hand", "raise arms hand", "punch hand", "clap", "throw hand")


def prior_config() -> FlowTrainConfig:
    """A prior between the `tiny` and `cpu` presets, trainable in minutes on a shared CPU."""
    return FlowTrainConfig.for_preset(
        "tiny", field_config=preset_config("cpu", hidden=96, depth=3, heads=4),
        steps=PRIOR_STEPS, batch_size=32, lr=1e-3, warmup_steps=100, ema_decay=0.995,
        val_every=1000, checkpoint_every=500)


def artifacts(dataset) -> tuple[Path, Path, dict]:
    """(tokenizer folder, prior folder, seconds spent): trained once, then reused."""
    spent = {}
    tok_dir = RUNS / "tokenizer" / "tokenizer"
    if not (tok_dir / "fingerprint.json").is_file():
        start = time.perf_counter()
        config = train_preset("cpu", steps=TOKENIZER_STEPS, val_every=400, checkpoint_every=200)
        train_tokenizer(dataset, config, RUNS / "tokenizer")
        spent["tokenizer_seconds"] = time.perf_counter() - start
    tokenizer = FrozenTokenizer.load(tok_dir)
    prior_run = RUNS / f"prior_{PRIOR_STEPS}"
    prior_dir = prior_run / "prior"
    if not (prior_dir / "model.safetensors").is_file():
        start = time.perf_counter()
        sets = code_caption_sets(tokenizer, dataset, RUNS / "codes")
        train_flow(tokenizer, *sets, prior_config(), prior_run, tokenizer_dir=tok_dir)
        spent["prior_seconds"] = time.perf_counter() - start
    return tok_dir, prior_dir, spent


def layered_clips(dataset) -> list[tuple]:
    """(whole-clip test sample, attributes, index of its first segment with an arm layer)."""
    out = []
    for s in dataset.split("test"):
        if s.start != 0 or s.name != s.clip:
            continue
        attrs = dataset.attributes(s.clip)
        if attrs is None or attrs.get("real"):
            continue
        layered = [i for i, seg in enumerate(attrs["segments"]) if seg.get("upper")]
        if layered and s.length >= 40:
            out.append((s, attrs, layered[0]))
    return out


def new_arm_action(attrs: dict, index: int, seed: int) -> tuple[dict, str]:
    """The clip's ground truth with the layered arm action replaced by the next of LAYERS,
    and a corpus-style caption of the whole new clip."""
    rng = np.random.default_rng(seed)
    old = attrs["segments"][index]["upper"]["action"]
    action = LAYERS[(LAYERS.index(old) + 1) % len(LAYERS)]
    segments = [dict(seg) for seg in attrs["segments"]]
    segments[index]["upper"] = {"action": action, "params": sample_params(action, rng)}
    caption = clip_captions(segments, rng, count=1)[0][0]
    return {**attrs, "segments": segments}, caption


def leg_difference_mm(a: Motion, b: Motion, joints: list[int]) -> dict:
    """Mean / max over frames and leg joints of |a - b| (mm), global and pelvis-relative."""
    n = min(a.num_frames, b.num_frames)
    ja, jb = a.joints[:n].astype(np.float64), b.joints[:n].astype(np.float64)
    glob = np.linalg.norm(ja[:, joints] - jb[:, joints], axis=-1) * 1000
    rel = np.linalg.norm((ja[:, joints] - ja[:, :1]) - (jb[:, joints] - jb[:, :1]), axis=-1) * 1000
    return {"global_mean": float(glob.mean()), "global_max": float(glob.max()),
            "relative_mean": float(rel.mean()), "relative_max": float(rel.max())}


def arm_leg_checks(motion: Motion, attrs: dict, index: int) -> tuple[list[bool], list[bool]]:
    """Pass/fail of the layered segment's arm checks and of its other (leg) checks."""
    checks = [c for c in check_clip(motion.joints, attrs) if c.segment == index]
    return ([c.ok for c in checks if c.attribute in ARM_CHECKS],
            [c.ok for c in checks if c.attribute not in ARM_CHECKS])


def summary(values: list[float]) -> dict:
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return {"n": 0}
    return {"median": float(np.median(v)), "mean": float(v.mean()), "max": float(v.max()),
            "n": int(v.size)}


def share(flags: list[bool]) -> float:
    return float(np.mean(flags)) if flags else float("nan")


def evaluate(pipe: MoGeFlowPipeline, dataset, clips: list[tuple]) -> dict:
    tok = pipe.tokenizer
    names = tok.group_names
    arms = [g for g in names if "arm" in g]
    legs = [g for g in names if "leg" in g]
    leg_joints = sorted(j for g in legs for j in tok.partition.joints[names.index(g)])
    arm_index = [names.index(g) for g in arms]
    kept_index = [i for i in range(len(names)) if i not in arm_index]
    rows = []
    for i, (sample, attrs, index) in enumerate(clips):
        source = dataset.motion(sample)
        codes = source_codes(pipe, source)
        recon = Motion.from_features(tok.decode(torch.from_numpy(codes)[None])[0].numpy())
        new_attrs, caption = new_arm_action(attrs, index, seed=i)
        seg = attrs["segments"][index]
        span = (min(seg["start"], recon.num_frames - 4), min(seg["end"], recon.num_frames))
        edited = pipe.edit(source, caption, frames=span, groups=arms, seed=i, **SETTINGS)
        spliced = pipe.edit(source, caption, frames=span, groups=arms, seed=i, splice=True,
                            **SETTINGS)
        inpainted = pipe.edit(source, caption, frames=span, seed=i, **SETTINGS)
        whole, = pipe([caption], [recon.num_frames], seed=i, **SETTINGS)
        info = edited.meta["edit"]
        keep = np.ones_like(codes, dtype=bool)
        keep[info["latent"][0]:info["latent"][1], arm_index] = False
        row = {"clip": sample.name, "caption": caption, "span": list(span),
               "old_arm": seg["upper"]["action"],
               "new_arm": new_attrs["segments"][index]["upper"]["action"],
               "kept_codes_equal": bool((edited.codes[keep] == codes[keep]).all()),
               "whole_non_arm_codes_equal": float(
                   (whole.codes[:, kept_index] == codes[:, kept_index]).mean()),
               "boundaries": info["boundaries"]}
        for name, m in (("edit", edited), ("edit_spliced", spliced), ("whole", whole),
                        ("source", recon)):
            row[f"{name}_new_arm_checks"], row[f"{name}_leg_checks"] = arm_leg_checks(
                m, new_attrs, index)
            row[f"{name}_old_arm_checks"] = arm_leg_checks(m, attrs, index)[0]
            row[f"{name}_legs_mm_vs_reconstruction"] = leg_difference_mm(m, recon, leg_joints)
            row[f"{name}_legs_mm_vs_source"] = leg_difference_mm(m, source, leg_joints)
            row[f"{name}_bone_drift_mm"] = 1000 * bone_length_drift(m.joints).max_abs
        bounds = info["boundaries"]
        row["seam_spike_edit"] = seam_spike(recon, edited, bounds).tolist()
        row["seam_spike_edit_spliced"] = seam_spike(source, spliced, bounds).tolist()
        row["seam_spike_inpaint_all_groups"] = seam_spike(recon, inpainted, bounds).tolist()
        row["seam_spike_source_itself"] = seam_spike(recon, recon, bounds).tolist()
        rows.append(row)
        print(f"{i + 1}/{len(clips)} {sample.name}: {row['old_arm']} -> {row['new_arm']} "
              f"arm checks edit {row['edit_new_arm_checks']} whole {row['whole_new_arm_checks']}"
              f" legs {row['edit_legs_mm_vs_reconstruction']['global_mean']:.1f} mm "
              f"seams {row['seam_spike_edit']}", flush=True)

    def flat(key):
        return [v for r in rows for v in r[key]]

    def field(key, f):
        return [r[key][f] for r in rows]

    results = {"groups": names, "edited_groups": arms, "leg_groups": legs,
               "leg_joints": leg_joints, "settings": SETTINGS, "clips": len(rows)}
    results["kept_codes_exact_all_clips"] = all(r["kept_codes_equal"] for r in rows)
    results["whole_share_of_non_arm_codes_equal"] = float(
        np.mean([r["whole_non_arm_codes_equal"] for r in rows]))
    for name in ("edit", "edit_spliced", "whole", "source"):
        results[name] = {
            "new_arm_check_pass_rate": share(flat(f"{name}_new_arm_checks")),
            "old_arm_check_pass_rate": share(flat(f"{name}_old_arm_checks")),
            "leg_check_pass_rate": share(flat(f"{name}_leg_checks")),
            "legs_mm_vs_reconstruction": {f: summary(field(
                f"{name}_legs_mm_vs_reconstruction", f)) for f in
                ("global_mean", "global_max", "relative_mean", "relative_max")},
            "legs_mm_vs_source": {f: summary(field(f"{name}_legs_mm_vs_source", f)) for f in
                                  ("global_mean", "global_max", "relative_mean")},
            "bone_length_drift_mm": summary([r[f"{name}_bone_drift_mm"] for r in rows]),
        }
    for key in ("seam_spike_edit", "seam_spike_edit_spliced", "seam_spike_inpaint_all_groups",
                "seam_spike_source_itself"):
        results[key] = summary(flat(key))
    results["rows"] = rows
    return results


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python bench/edit.py")
    parser.add_argument("--prior", help="a prior or pipeline folder to edit with (default: "
                                        "train or reuse the bench's own in runs/bench_edit/)")
    parser.add_argument("--tokenizer", help="the prior's tokenizer folder, for a prior folder "
                                            "that records none")
    parser.add_argument("--name", help="results file bench/results/edit_NAME.json (with --prior)")
    args = parser.parse_args(argv if argv is not None else [])
    if bool(args.prior) != bool(args.name):
        parser.error("--prior and --name go together (the bench's own prior writes edit.json)")
    # One thread: on a shared machine two OpenMP threads spin-wait and cost ~10x the CPU.
    torch.set_num_threads(1)
    dataset = load_dataset("builtin", size="small")
    if args.prior:
        pipe = MoGeFlowPipeline.from_pretrained(args.prior, tokenizer_dir=args.tokenizer)
        spent = {}
        train = pipe.info.train
        prior = {"steps": train.get("steps"), "preset": train.get("preset"),
                 "field": config_to_dict(pipe.info.field), "folder": str(args.prior)}
        tokenizer = {"folder": str(args.tokenizer or pipe.info.tokenizer_dir)}
    else:
        tok_dir, prior_dir, spent = artifacts(dataset)
        pipe = MoGeFlowPipeline.from_pretrained(prior_dir, tokenizer_dir=tok_dir)
        prior = {"steps": PRIOR_STEPS, "field": "cpu preset at hidden 96, depth 3"}
        tokenizer = {"preset": "cpu", "steps": TOKENIZER_STEPS}
    clips = layered_clips(dataset)
    start = time.perf_counter()
    results = evaluate(pipe, dataset, clips)
    write_result(f"edit_{args.name}" if args.name else "edit", {
        "dataset": dataset.name, "dataset_fingerprint": dataset.fingerprint,
        "tokenizer": {**tokenizer, "fingerprint": pipe.tokenizer.fingerprint},
        "prior": {**prior, "fingerprint": pipe.info.fingerprint},
        "artifact_seconds": spent, "evaluation_seconds": time.perf_counter() - start,
        **results,
        "note": "arm groups regenerated over the layered segment's span (legs, pelvis and "
                "spine kept everywhere, arms kept outside the span) with a caption naming a "
                "new arm action. 'edit': the edited codes decoded as they are; "
                "'edit_spliced': the same edit with splice=True (kept groups' feature dims "
                "taken from the source after decoding); 'whole': the whole motion "
                "regenerated from the same caption; 'source': the tokenizer's reconstruction "
                "of the source (its new-arm pass rate is the chance level: the old arms "
                "passing the new checks). Legs in mm against the reconstruction (decoded "
                "source codes) and against the source; global = world positions, relative = "
                "pelvis-relative. Seam spike: largest joint step within 1 frame of each span "
                "boundary over the source's median step ('source_itself': the "
                "reconstruction's own ratio at the same frames). The tokenizer and prior "
                "are the ones named above, trained briefly on CPU: numbers as measured.",
    })


if __name__ == "__main__":
    main(sys.argv[1:])
