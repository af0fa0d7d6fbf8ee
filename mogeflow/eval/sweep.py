"""Sampling-settings sweeps: speed and scores of a pipeline over (steps, guidance, terminal).

`motion_statistics` is the evaluator-free default score; any `score(motions) -> dict` (e.g.
one built on the frozen evaluator) can take its place.
"""

from __future__ import annotations

import time

import numpy as np

from mogeflow.motion.motion import Motion
from mogeflow.motion.physics import joint_jumps, mean_root_speed


def motion_statistics(motions: list[Motion]) -> dict[str, float]:
    """Evaluator-free summaries of generated motions: mean root speed (m/s), mean of each
    motion's largest per-frame joint step (m), mean distinct codes per group."""
    return {
        "root_speed": float(np.mean([mean_root_speed(m.joints, skeleton=m.skeleton)
                                     for m in motions])),
        "max_joint_step": float(np.mean([joint_jumps(m.joints, m.skeleton).max_step
                                         for m in motions])),
        "distinct_codes": float(np.mean([np.mean([len(np.unique(m.codes[:, g]))
                                                  for g in range(m.codes.shape[1])])
                                         for m in motions])),
    }


def sampling_sweep(pipe, prompts: list[str], lengths=None, *, steps=(10, 25, 50),
                   guidance=(1.0, 2.0, 4.0, 8.0), terminals=("nearest", "continuous"),
                   solver: str = "euler", seed: int = 0, score=motion_statistics
                   ) -> list[dict]:
    """One row per (steps, guidance, terminal) of `pipe` (a `MoGeFlowPipeline`): the settings,
    ms per motion and `score`'s metrics of the generated motions."""
    rows = []
    for n in steps:
        for s in guidance:
            for mode in terminals:
                start = time.perf_counter()
                motions = pipe(prompts, lengths, steps=n, guidance=s, solver=solver,
                               terminal=mode, seed=seed)
                ms = 1000 * (time.perf_counter() - start) / len(motions)
                rows.append({"steps": n, "guidance": s, "terminal": mode, "solver": solver,
                             "ms_per_motion": ms, **score(motions)})
    return rows
