"""Motion representation: skeletons, rotations, kinematics, HumanML3D features, BVH."""

from mogeflow.motion.features import (
    FeatureSlices,
    canonicalize_joints,
    features_from_joints,
    joints_from_features,
    mirror,
    mirror_joints,
)
from mogeflow.motion.motion import Motion
from mogeflow.motion.skeleton import HUMANML3D, KIT, SKELETONS, Skeleton, get_skeleton

__all__ = [
    "HUMANML3D", "KIT", "SKELETONS", "FeatureSlices", "Motion", "Skeleton", "canonicalize_joints",
    "features_from_joints", "get_skeleton", "joints_from_features", "mirror", "mirror_joints",
]
