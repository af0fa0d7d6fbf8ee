"""Joint groups of the part-wise tokenizer: discovered from data, given by hand, or the paper's.

A `Partition` splits the skeleton's joints into P groups and assigns each group its feature
dims (the union of its joints' dims; foot contacts go with the foot joints). The tokenizer has
one encoder and one codebook per group.

Data-derived discovery (`discover_partition`), deterministic given the data and the seed:

1. Per-joint activation per frame: the L2 norm of the joint's standardised features, i.e. its
   position relative to its parent, its 6D rotation and its local velocity (the root: its 4
   root dims and its velocity). Each component is standardised over the data first so that no
   unit dominates (raw 6D rotations have constant norm, raw offsets constant length).
2. Each clip's activation series is z-scored per joint.
3. Similarity of joints i, j = the largest |correlation| of z_i(t) and z_j(t + lag) over lags
   -max_lag..max_lag, pooled over clips. Distance = 1 - similarity.
4. Average-linkage hierarchical clustering, cut into P clusters.
5. Kinematic-chain correction: each limb chain (a chain no other chain hangs from) takes its
   members' majority label; then groups are merged (most similar pair first) or split (the
   largest group, by average linkage over its units, a limb chain being one unit) until
   exactly P remain.
6. Optional overlap: each group also reads the dims of the parents of its top joints.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform

from mogeflow.motion.features import FeatureSlices
from mogeflow.motion.skeleton import Skeleton, get_skeleton

PARTITION_FILE = "partition.json"


@dataclass
class Partition:
    """P joint groups and the feature dims each group's encoder reads.

    Attributes:
        skeleton: skeleton name ("humanml3d", "kit").
        names: (P,) group names.
        joints: (P,) lists of joint indices.
        dims: (P,) sorted lists of feature dims (disjoint and covering all dims unless
            overlap was used).
        method: "data", "hand" or "paper".
        settings: how the partition was made (lags, seed, overlap, ...).
        similarity: (J, J) joint similarity the discovery used, or None.
        linkage: (J-1, 4) scipy linkage matrix of the discovery, or None.
    """

    skeleton: str
    names: list[str]
    joints: list[list[int]]
    dims: list[list[int]]
    method: str = "hand"
    settings: dict = field(default_factory=dict)
    similarity: list[list[float]] | None = None
    linkage: list[list[float]] | None = None

    @property
    def num_groups(self) -> int:
        return len(self.joints)

    def group_of_joint(self) -> np.ndarray:
        """(J,) group index of every joint."""
        labels = np.full(get_skeleton(self.skeleton).num_joints, -1)
        for g, members in enumerate(self.joints):
            labels[members] = g
        return labels

    def to_dict(self) -> dict:
        skel = get_skeleton(self.skeleton)
        return {
            "skeleton": self.skeleton, "method": self.method, "names": self.names,
            "joints": self.joints,
            "joint_names": [[skel.joint_names[j] for j in g] for g in self.joints],
            "dims": self.dims, "settings": self.settings,
            "similarity": self.similarity, "linkage": self.linkage,
        }

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "partition") -> Partition:
        missing = [k for k in ("skeleton", "joints") if k not in data]
        if missing:
            raise ValueError(f"{source}: missing keys {missing}; a partition needs 'skeleton' "
                             f"and 'joints' (lists of joint indices or names)")
        skel = get_skeleton(data["skeleton"])
        joints = [[skel.joint_index(j) if isinstance(j, str) else int(j) for j in g]
                  for g in data["joints"]]
        names = data.get("names") or [group_name(g, skel) for g in joints]
        dims = data.get("dims") or [joint_dims(g, skel) for g in joints]
        part = cls(skeleton=skel.name, names=list(names), joints=joints,
                   dims=[sorted(int(d) for d in g) for g in dims],
                   method=data.get("method", "hand"), settings=data.get("settings", {}),
                   similarity=data.get("similarity"), linkage=data.get("linkage"))
        part.validate(source=source)
        return part

    def save(self, path: str | Path) -> Path:
        """Write partition.json (into `path` if it is a folder)."""
        path = Path(path)
        if path.suffix != ".json":
            path = path / PARTITION_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Partition:
        """Read a partition JSON (a file, or a folder holding partition.json)."""
        path = Path(path)
        if path.is_dir():
            path = path / PARTITION_FILE
        if not path.is_file():
            raise FileNotFoundError(f"partition file {path} does not exist")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"partition file {path} is not valid JSON: {e}") from None
        return cls.from_dict(data, source=str(path))

    def validate(self, *, source: str = "partition") -> None:
        """Every joint in exactly one group; dims inside the feature vector, covering it."""
        skel = get_skeleton(self.skeleton)
        if len(self.names) != len(self.joints) or len(self.dims) != len(self.joints):
            raise ValueError(f"{source}: {len(self.joints)} groups but {len(self.names)} names "
                             f"and {len(self.dims)} dim lists")
        if any(len(g) == 0 for g in self.joints) or any(len(d) == 0 for d in self.dims):
            raise ValueError(f"{source}: every group needs at least one joint and one dim")
        flat = sorted(j for g in self.joints for j in g)
        if flat != list(range(skel.num_joints)):
            dup = sorted({j for j in flat if flat.count(j) > 1})
            miss = sorted(set(range(skel.num_joints)) - set(flat))
            raise ValueError(f"{source}: each of the {skel.num_joints} joints must be in exactly "
                             f"one group; duplicated {dup}, missing {miss}")
        covered = {d for g in self.dims for d in g}
        bad = sorted(d for d in covered if not 0 <= d < skel.feature_dim)
        if bad:
            raise ValueError(f"{source}: dims {bad[:5]} outside 0..{skel.feature_dim - 1}")
        if len(covered) != skel.feature_dim:
            raise ValueError(f"{source}: dims must cover all {skel.feature_dim} features; "
                             f"missing {sorted(set(range(skel.feature_dim)) - covered)[:8]}...")


def joint_dims(joints: Sequence[int], skeleton: str | Skeleton = "humanml3d") -> list[int]:
    """Feature dims of a set of joints: ric, 6D rotation, velocity; root dims; foot contacts."""
    skel = get_skeleton(skeleton)
    sl = FeatureSlices.for_skeleton(skel)
    contact_joints = (*skel.left_foot, *skel.right_foot)
    dims: list[int] = []
    for j in joints:
        if j == 0:
            dims += range(sl.root.start, sl.root.stop)
        else:
            dims += range(sl.ric.start + 3 * (j - 1), sl.ric.start + 3 * j)
            dims += range(sl.rotations.start + 6 * (j - 1), sl.rotations.start + 6 * j)
        dims += range(sl.velocities.start + 3 * j, sl.velocities.start + 3 * j + 3)
        if j in contact_joints:
            dims.append(sl.contacts.start + contact_joints.index(j))
    return sorted(dims)


def limb_chains(skeleton: str | Skeleton) -> list[list[int]]:
    """Members (without the joint they hang from) of every chain no other chain hangs from."""
    skel = get_skeleton(skeleton)
    limbs = []
    for chain in skel.chains:
        members = list(chain[1:])
        if not any(other[0] in members for other in skel.chains if other is not chain):
            limbs.append(members)
    return limbs


def group_name(joints: Sequence[int], skeleton: str | Skeleton = "humanml3d") -> str:
    """A readable name: whole limbs by side and kind ("left_leg"), other joints by name."""
    skel = get_skeleton(skeleton)
    rest = set(joints)
    parts = []
    for limb in limb_chains(skel):
        if set(limb) <= rest:
            first = skel.joint_names[limb[0]]
            side = first.split("_")[0] if first.startswith(("left", "right")) else first
            kind = "leg" if skel.parents[limb[0]] == 0 else "arm"
            parts.append(f"{side}_{kind}")
            rest -= set(limb)
    parts = [skel.joint_names[j] for j in sorted(rest)] + parts
    return "+".join(parts)


def paper_partition(skeleton: str | Skeleton = "humanml3d") -> Partition:
    """The reference HumanML3D groups: root+spine1; spine2+collars+arms; right leg;
    spine3+neck; left leg; head."""
    skel = get_skeleton(skeleton)
    if skel.name != "humanml3d":
        raise ValueError(f"the paper's groups are defined for humanml3d, not {skel.name!r}; "
                         f"use discover_partition for this skeleton")
    joints = [[0, 3], [6, 13, 14, 16, 17, 18, 19, 20, 21], [2, 5, 8, 11], [9, 12],
              [1, 4, 7, 10], [15]]
    names = ["root+spine1", "spine2+collars+arms", "right_leg", "spine3+neck", "left_leg",
             "head"]
    return Partition(skeleton=skel.name, names=names, joints=joints,
                     dims=[joint_dims(g, skel) for g in joints], method="paper")


def joint_activations(features: np.ndarray, skeleton: Skeleton, mean: np.ndarray,
                      std: np.ndarray, rel_mean: np.ndarray, rel_std: np.ndarray) -> np.ndarray:
    """(T, D) raw features -> (T, J) activation: norm of each joint's standardised features."""
    sl = FeatureSlices.for_skeleton(skeleton)
    z = (features - mean) / std
    rel = (_parent_relative(features, skeleton) - rel_mean) / rel_std
    t, nj = features.shape[0], skeleton.num_joints
    act = np.empty((t, nj))
    vel = z[:, sl.velocities].reshape(t, nj, 3)
    rot = z[:, sl.rotations].reshape(t, nj - 1, 6)
    act[:, 0] = np.sqrt((z[:, sl.root] ** 2).sum(-1) + (vel[:, 0] ** 2).sum(-1))
    act[:, 1:] = np.sqrt((rel ** 2).sum(-1) + (rot ** 2).sum(-1) + (vel[:, 1:] ** 2).sum(-1))
    return act


def _parent_relative(features: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """(T, D) -> (T, J-1, 3) position of joints 1.. relative to their parents (heading frame)."""
    sl = FeatureSlices.for_skeleton(skeleton)
    t = features.shape[0]
    pos = np.zeros((t, skeleton.num_joints, 3))
    pos[:, 0, 1] = features[:, 3]
    pos[:, 1:] = features[:, sl.ric].reshape(t, -1, 3)
    parents = np.asarray(skeleton.parents[1:])
    return pos[:, 1:] - pos[:, parents]


def lagged_similarity(series: Sequence[np.ndarray], max_lag: int = 4) -> np.ndarray:
    """(J, J) max over lags of |corr(z_i(t), z_j(t + lag))|, pooled over clips.

    `series`: per-clip (T, J) activations; each clip is z-scored per joint first.
    """
    nj = series[0].shape[1]
    best = np.zeros((nj, nj))
    z = []
    for s in series:
        sd = s.std(0)
        z.append((s - s.mean(0)) / np.where(sd > 1e-8, sd, 1.0))
    for lag in range(0, max_lag + 1):
        num = np.zeros((nj, nj))
        count = 0
        for s in z:
            if s.shape[0] <= lag:
                continue
            a, b = s[:s.shape[0] - lag], s[lag:]
            num += a.T @ b
            count += a.shape[0]
        if count == 0:
            continue
        corr = np.abs(num / count)
        # corr(i, j, +lag) is corr(j, i, -lag): one pass covers both signs of the lag.
        best = np.maximum(best, np.maximum(corr, corr.T))
    np.fill_diagonal(best, 1.0)
    return np.clip(best, 0.0, 1.0)


def discover_partition(features: Sequence[np.ndarray], skeleton: str | Skeleton = "humanml3d",
                       *, num_groups: int = 6, max_lag: int = 4, overlap: bool = False,
                       max_clips: int | None = 2000, seed: int = 0) -> Partition:
    """Data-derived joint groups (module docstring, steps 1-6).

    Args:
        features: raw (unnormalised) feature clips, each (T_i, D).
        num_groups: P, the number of groups returned.
        max_lag: lags -max_lag..max_lag frames enter the similarity.
        overlap: also give each group the dims of its top joints' parents.
        max_clips: at most this many clips (chosen with `seed`) enter the statistics.
    """
    skel = get_skeleton(skeleton)
    clips = [np.asarray(f, dtype=np.float64) for f in features]
    if not clips:
        raise ValueError("discover_partition needs at least one feature clip")
    bad = [i for i, f in enumerate(clips) if f.ndim != 2 or f.shape[1] != skel.feature_dim]
    if bad:
        raise ValueError(f"feature clips {bad[:5]} are not (T, {skel.feature_dim}) for skeleton "
                         f"{skel.name!r}")
    if not 1 <= num_groups <= skel.num_joints:
        raise ValueError(f"num_groups must be in 1..{skel.num_joints}, got {num_groups}")
    rng = np.random.default_rng(seed)
    if max_clips is not None and len(clips) > max_clips:
        clips = [clips[i] for i in sorted(rng.choice(len(clips), max_clips, replace=False))]
    frames = np.concatenate(clips)
    mean, std = frames.mean(0), np.maximum(frames.std(0), 1e-6)
    rel = _parent_relative(frames, skel)
    rel_mean, rel_std = rel.mean(0), np.maximum(rel.std(0), 1e-6)
    series = [joint_activations(c, skel, mean, std, rel_mean, rel_std) for c in clips]
    sim = lagged_similarity(series, max_lag)
    dist = 1.0 - sim
    np.fill_diagonal(dist, 0.0)
    tree = linkage(squareform(dist, checks=False), method="average")
    labels = fcluster(tree, t=num_groups, criterion="maxclust") - 1
    groups = _chain_correct(labels, skel, dist, num_groups)
    groups.sort(key=lambda g: min(g))
    dims = [joint_dims(g, skel) for g in groups]
    if overlap:
        dims = _with_overlap(groups, dims, skel)
    settings = {"num_groups": num_groups, "max_lag": max_lag, "overlap": overlap,
                "max_clips": max_clips, "seed": seed, "clips": len(clips),
                "frames": int(frames.shape[0]), "linkage": "average",
                "activation": "norm of standardised parent-relative position, 6D rotation, "
                              "velocity; root dims + velocity for the root"}
    part = Partition(skeleton=skel.name, names=[group_name(g, skel) for g in groups],
                     joints=groups, dims=dims, method="data", settings=settings,
                     similarity=np.round(sim, 6).tolist(), linkage=tree.tolist())
    part.validate(source="discover_partition")
    return part


def _chain_correct(labels: np.ndarray, skel: Skeleton, dist: np.ndarray,
                   num_groups: int) -> list[list[int]]:
    """Limb chains take their majority label; then merge/split to exactly `num_groups`."""
    labels = labels.copy()
    limbs = limb_chains(skel)
    for limb in limbs:
        values, counts = np.unique(labels[limb], return_counts=True)
        labels[limb] = values[np.argmax(counts)]  # ties: the smallest label, deterministic
    groups = [sorted(np.flatnonzero(labels == v).tolist()) for v in np.unique(labels)]

    def units_of(group):
        """A limb chain is one unit (never split); other joints are single units."""
        units, rest = [], set(group)
        for limb in limbs:
            if set(limb) <= rest:
                units.append(limb)
                rest -= set(limb)
        return units + [[j] for j in sorted(rest)]

    def mean_dist(a, b):
        return float(dist[np.ix_(a, b)].mean())

    while len(groups) > num_groups:
        pairs = [(mean_dist(a, b), i, j) for i, a in enumerate(groups)
                 for j, b in enumerate(groups) if i < j]
        _, i, j = min(pairs)
        groups[i] = sorted(groups[i] + groups[j])
        del groups[j]
    while len(groups) < num_groups:
        splittable = [(len(g), -min(g), i) for i, g in enumerate(groups) if len(units_of(g)) > 1]
        if not splittable:
            raise ValueError(f"cannot split the skeleton into {num_groups} groups without "
                             f"breaking a limb chain; ask for fewer groups")
        _, _, i = max(splittable)
        units = units_of(groups[i])
        ud = np.array([[mean_dist(a, b) for b in units] for a in units])
        np.fill_diagonal(ud, 0.0)
        sub = fcluster(linkage(squareform(ud, checks=False), method="average"), t=2,
                       criterion="maxclust")
        halves = [sorted(j for u, s in zip(units, sub, strict=True) if s == k for j in u)
                  for k in (1, 2)]
        groups[i:i + 1] = halves
    return groups


def _with_overlap(groups: list[list[int]], dims: list[list[int]],
                  skel: Skeleton) -> list[list[int]]:
    """Each group also reads the dims of the parent of every joint whose parent lies outside."""
    out = []
    for g, d in zip(groups, dims, strict=True):
        extra = {skel.parents[j] for j in g if skel.parents[j] >= 0 and skel.parents[j] not in g}
        out.append(sorted(set(d) | set(joint_dims(sorted(extra), skel))))
    return out


def resolve_partition(spec: str | Path | Partition, features: Sequence[np.ndarray] | None = None,
                      skeleton: str | Skeleton = "humanml3d", **discover_kwargs) -> Partition:
    """A partition from a spec: a `Partition`, "paper", "data" (discover from `features`),
    or the path of a hand-written partition JSON."""
    if isinstance(spec, Partition):
        return spec
    if spec == "paper":
        return paper_partition(skeleton)
    if spec == "data":
        if features is None:
            raise ValueError("partition 'data' needs feature clips to discover groups from")
        return discover_partition(features, skeleton, **discover_kwargs)
    path = Path(spec)
    if not path.exists():
        raise ValueError(f"unknown partition {str(spec)!r}: use 'data', 'paper' or the path of "
                         f"a partition JSON")
    return Partition.load(path)
