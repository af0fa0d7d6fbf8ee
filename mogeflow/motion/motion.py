"""`Motion`: the value every generator, loader and converter hands back."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mogeflow.motion.bvh_retarget import write_bvh_on_rig
from mogeflow.motion.checks import check_motion_array
from mogeflow.motion.features import features_from_joints, joints_from_features
from mogeflow.motion.skeleton import get_skeleton
from mogeflow.motion.smpl_bvh import write_bvh


def _label(meta: dict, text: str | None) -> str:
    """The clip, file or prompt a motion is, for error messages."""
    for key in ("source", "clip", "name"):
        if meta.get(key):
            return f"Motion {meta[key]}"
    return f"Motion for {text!r}" if text else "Motion"


@dataclass
class Motion:
    """One motion clip.

    Attributes:
        joints: (T, J, 3) global joint positions, Y up, in the dataset's unit.
        features: (T, D) HumanML3D-style features (unnormalised), or None.
        fps: frames per second.
        skeleton: skeleton name ("humanml3d", "kit").
        text: the caption or prompt, if any.
        codes: (T/4, P) tokenizer codes, if the motion came from a tokenizer.
        meta: free-form JSON-serialisable extras (source file, seed, ...).
    """

    joints: np.ndarray
    features: np.ndarray | None = None
    fps: float = 20.0
    skeleton: str = "humanml3d"
    text: str | None = None
    codes: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        skel = get_skeleton(self.skeleton)
        self.skeleton = skel.name
        self._check_arrays()
        if self.fps <= 0:
            raise ValueError(f"Motion.fps must be positive, got {self.fps}")

    def _check_arrays(self) -> None:
        """Shapes, at least one frame, finite values: at construction and before writing."""
        skel = get_skeleton(self.skeleton)
        hint = "a Motion holds only finite values: fix or drop those frames"
        clip = _label(self.meta, self.text)
        self.joints = np.asarray(check_motion_array(
            self.joints, name="joints", trailing=(skel.num_joints, 3), clip=clip, hint=hint))
        if self.features is not None:
            self.features = np.asarray(check_motion_array(
                self.features, name="features", trailing=(skel.feature_dim,), clip=clip,
                hint=hint))

    @classmethod
    def from_features(cls, features: np.ndarray, **kwargs) -> Motion:
        """Build from (T, D) features; joints are recovered from them."""
        skeleton = get_skeleton(kwargs.get("skeleton", "humanml3d"))
        clip = _label(kwargs.get("meta") or {}, kwargs.get("text"))
        features = np.asarray(check_motion_array(
            features, name="features", trailing=(skeleton.feature_dim,), clip=clip,
            hint="they cannot describe a motion: regenerate or reconvert them"),
            dtype=np.float32)
        joints = joints_from_features(features.astype(np.float64), skeleton,
                                      clip=clip).astype(np.float32)
        return cls(joints=joints, features=features, **kwargs)

    @classmethod
    def from_joints(cls, joints: np.ndarray, **kwargs) -> Motion:
        """Build from (T, J, 3) joints; features are computed by the HumanML3D procedure."""
        skeleton = kwargs.get("skeleton", "humanml3d")
        features = features_from_joints(joints, skeleton,
                                        clip=_label(kwargs.get("meta") or {}, kwargs.get("text")))
        return cls(joints=np.asarray(joints, dtype=np.float32), features=features, **kwargs)

    @property
    def num_frames(self) -> int:
        return int(self.joints.shape[0])

    @property
    def duration(self) -> float:
        """Seconds."""
        return self.num_frames / self.fps

    def save(self, path: str | Path) -> Path:
        """Write an .npz holding every field; `Motion.load` reads it back."""
        path = Path(path)
        self._check_arrays()
        arrays = {"joints": self.joints}
        if self.features is not None:
            arrays["features"] = self.features
        if self.codes is not None:
            arrays["codes"] = self.codes
        header = {"fps": self.fps, "skeleton": self.skeleton, "text": self.text,
                  "meta": self.meta}
        np.savez(path, header=np.array(json.dumps(header)), **arrays)
        return path if path.suffix == ".npz" else path.with_suffix(path.suffix + ".npz")

    @classmethod
    def load(cls, path: str | Path) -> Motion:
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no motion file at {path}")
        with np.load(path, allow_pickle=False) as data:
            if "header" not in data or "joints" not in data:
                raise ValueError(f"{path} is not a mogeflow Motion file (needs 'header' and "
                                 f"'joints', has {sorted(data.files)})")
            header = json.loads(str(data["header"]))
            try:
                return cls(joints=data["joints"],
                           features=data["features"] if "features" in data else None,
                           codes=data["codes"] if "codes" in data else None,
                           fps=header["fps"], skeleton=header["skeleton"], text=header["text"],
                           meta=header.get("meta", {}))
            except ValueError as err:
                raise ValueError(f"{path}: {err}") from None

    def to_npy(self, path: str | Path) -> Path:
        """Write the (T, J, 3) joints as .npy, the layout of MoMask's generation output."""
        path = Path(path)
        self._check_arrays()
        np.save(path, self.joints.astype(np.float32))
        return path

    def to_bvh(self, path: str | Path, rig: str | Path | None = None, mapping=None) -> Path:
        """Write a BVH for Blender, Unity or Unreal (HumanML3D skeleton).

        Args:
            path: the .bvh file to write.
            rig: None: the 22-joint SMPL hierarchy with the motion's own bone lengths
                (`mogeflow.motion.smpl_bvh`); a template BVH: the motion on that character's
                skeleton, its hierarchy, offsets, rest pose and channel order kept, the root
                trajectory scaled to its legs (`mogeflow.motion.bvh_retarget`).
            mapping: for `rig`: None (detect the rig convention from its joint names: CMU,
                HumanIK, Mixamo, SMPL, Biovision), a dict or a JSON file in the format of
                the BVH importer's mappings (`mogeflow.motion.rigs.MAPPING_HELP`).
        """
        self._check_arrays()
        if self.skeleton != "humanml3d":
            raise ValueError(f"BVH export needs the humanml3d (SMPL 22-joint) skeleton, this "
                             f"motion uses {self.skeleton!r}")
        if rig is None:
            if mapping is not None:
                raise ValueError("to_bvh: a mapping is for a rig template; pass rig= too")
            return write_bvh(path, self.joints, fps=self.fps)
        return write_bvh_on_rig(path, self.joints, rig, mapping=mapping, fps=self.fps)

    # The renderers live in mogeflow.viz, which imports this module; import them on use.
    def to_mp4(self, path: str | Path, **kwargs) -> Path:
        """Render an MP4 with the default renderer (see `mogeflow.viz.renderer.to_mp4`)."""
        from mogeflow.viz.renderer import to_mp4

        return to_mp4(self, path, **kwargs)

    def to_gif(self, path: str | Path, **kwargs) -> Path:
        """Render a looping GIF with the default renderer (see `mogeflow.viz.renderer.to_gif`)."""
        from mogeflow.viz.renderer import to_gif

        return to_gif(self, path, **kwargs)
