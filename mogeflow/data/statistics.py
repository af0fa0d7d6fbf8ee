"""Mean/Std of a dataset's features, computed the way HumanML3D's statistics are.

The mean is per dim; the std is averaged within each feature group (root angular velocity,
root x/z velocity, root height, ric positions, rotations, velocities, contacts), so no single
near-constant dim gets a tiny std that would blow it up after normalisation.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from mogeflow.data.folder import DatasetFolder
from mogeflow.data.split_cache import load_split_table
from mogeflow.motion.features import FeatureSlices
from mogeflow.motion.skeleton import Skeleton, get_skeleton


def feature_statistics(features: np.ndarray, skeleton: str | Skeleton = "humanml3d"
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(N, D) frames -> (mean (D,), group-averaged std (D,)), float32."""
    skeleton = get_skeleton(skeleton)
    features = np.asarray(features, dtype=np.float64)
    if features.ndim != 2 or features.shape[1] != skeleton.feature_dim or len(features) < 2:
        raise ValueError(f"need (N >= 2, {skeleton.feature_dim}) frames for skeleton "
                         f"{skeleton.name!r}, got {features.shape}")
    mean = features.mean(axis=0)
    per_dim = features.std(axis=0)
    s = FeatureSlices.for_skeleton(skeleton)
    std = np.empty_like(per_dim)
    groups = [slice(0, 1), slice(1, 3), slice(3, 4), s.ric, s.rotations, s.velocities,
              s.contacts]
    for g in groups:
        std[g] = per_dim[g].mean()
    constant = [f"{g.start}:{g.stop}" for g in groups if std[g.start] == 0]
    if constant:
        warnings.warn(f"feature groups {constant} are constant over the data; their std is set "
                      "to 1 so they pass through normalisation unscaled", stacklevel=2)
        std[std == 0] = 1.0
    return mean.astype(np.float32), std.astype(np.float32)


def write_statistics(path: str | Path, split: str = "train",
                     skeleton: str | Skeleton | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Compute Mean.npy / Std.npy of a HumanML3D-layout folder from one split and write them."""
    folder = DatasetFolder(path, skeleton=skeleton)
    table = load_split_table(folder, split)
    if len(table) == 0:
        raise ValueError(f"split {split!r} of {folder.path} has no readable clips to compute "
                         "statistics from")
    mean, std = feature_statistics(table.features, folder.skeleton)
    np.save(folder.path / "Mean.npy", mean)
    np.save(folder.path / "Std.npy", std)
    return mean, std
