"""Benchmark: time to generate the built-in corpus, and its physical statistics.

    python bench/corpus.py [--size small] [--workers 2]   -> bench/results/corpus.json

Target (issue 3): `small` in under 2 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from data_prep.builtin import build_corpus
from data_prep.builtin.corpus import make_clip
from mogeflow.motion import physics


def physical_stats(folder: Path) -> dict:
    """Worst and typical values of the physical checks over the synthetic clips."""
    real = set((folder / "real.txt").read_text().split())
    rows = []
    for path in sorted((folder / "new_joints").glob("*.npy")):
        if path.stem in real:
            continue
        joints = np.load(path)
        features = np.load(folder / "new_joint_vecs" / path.name)
        rows.append((physics.bone_length_drift(joints).max_rel,
                     physics.ground_penetration(joints).min_height,
                     physics.foot_skating(joints, contacts=features[:, -4:]).mean_slide,
                     physics.bend_directions(joints).wrong_frames,
                     physics.joint_jumps(joints).max_step))
    a = np.array(rows)
    return {"clips": len(rows), "bone_drift_rel_max": float(a[:, 0].max()),
            "min_height_min_m": float(a[:, 1].min()),
            "foot_slide_mean_m_per_frame": {"mean": float(a[:, 2].mean()),
                                            "max": float(a[:, 2].max())},
            "wrong_bend_frames_max": float(a[:, 3].max()),
            "joint_step_max_m": {"median": float(np.median(a[:, 4])), "max": float(a[:, 4].max())}}


def cpu_per_clip(samples: int = 60) -> float:
    """CPU seconds to make one base clip and its mirror (process time, so other jobs on the
    machine barely affect it)."""
    start = time.process_time()
    for index in range(samples):
        make_clip(index, 0)
    return (time.process_time() - start) / samples


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--size", default="small")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "corpus.json"))
    args = parser.parse_args()
    per_clip = cpu_per_clip()
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        with warnings.catch_warnings(record=True):
            folder = build_corpus(Path(tmp) / "corpus", size=args.size, seed=0,
                                  workers=args.workers)
        seconds = time.perf_counter() - start
        manifest = json.loads((folder / "manifest.json").read_text())
        stats = physical_stats(folder)
    result = {"size": args.size, "workers": args.workers, "seconds": round(seconds, 1),
              "cpu_seconds_per_base_clip": round(per_clip, 4),
              "idle_cores_estimate_seconds": round(
                  per_clip * manifest["counts"]["synthetic"] / 2 / args.workers, 1),
              "target_seconds": 120, "counts": manifest["counts"],
              "real_subset": manifest["real_subset"], "physics": stats,
              "machine": platform.platform(),
              "note": "2 CPU cores shared with other jobs: wall time depends on their load; "
                      "idle_cores_estimate_seconds = CPU per clip x clips / workers "
                      "(generation only, without file writing)"}
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
