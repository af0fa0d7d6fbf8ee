"""HumanML3D motions written onto a user's BVH rig (Blender, Unity, Unreal characters).

`retarget_to_rig` keeps the template's hierarchy, joint names, offsets, rest pose (T-pose,
A-pose, bent elbows, anything) and each joint's channels, and solves the rotations:

- the joints the mapping names ("driven" joints; `mogeflow.motion.rigs`, the importer's table)
  turn so that the template's bones point where the motion's bones point. The points that
  move with a driven joint are the mapped points below it up to the next driven joints (those
  joints, an End Site, a derived toe, an [A, B, w] point), reached through undriven joints in
  their rest pose (links, below, then correct what this leaves);
- the bone aims at its farthest midline point (pelvis: spine; chest: neck), else its farthest
  point, by the shortest-arc swing in the parent's frame, then a twist about it: the widest
  left/right pair it carries (hips, collars or shoulders) onto the motion's, or else the rest
  bend plane (this bone and the next one, e.g. upper arm and forearm) onto the motion's,
  faded out where either chain is nearly straight (so T-pose limbs get no twist). Where a rig
  puts its other points (its hip joints below the pelvis, a collar point on a clavicle) is
  its own design: they follow their joint and are not aimed by it;
- a joint the mapping does not name but that lies on the chain from a driven joint to the
  next one ("link": a clavicle between chest and upper arm, an extra spine or neck joint, a
  hip joint under the pelvis) turns so that the next driven joint goes where the motion puts
  it: the driven joint above plus the motion's vector between the two, scaled by the rig's
  rest length over the motion's mean length (a left/right pair shares one scale, so that it
  keeps the motion's proportions). Of the links on one chain the deepest with a lever (the
  next driven joint not on it) and three rotation channels aims there by the shortest arc;
  the others keep their rest rotation, as does a link where the chain branches (its driven
  joint above aims and twists what it carries). Without links, the shoulders and hips of
  such rigs would move rigidly with the chest and pelvis;
- every other joint (leaves, joints off the chains, e.g. fingers) keeps its rest rotation
  (zero channels); position channels hold the OFFSETs, except on the joint that carries the
  root trajectory.

The root trajectory is the motion's pelvis scaled by the template's leg length over the
motion's (hip to knee to ankle), so the character's steps fit its legs, and lifted so that the
lowest mapped foot point over the clip touches the floor (up-axis coordinate 0). The up axis
(Y or Z) is detected from the template's rest pose unless given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mogeflow.motion.bvh import BVH, read_bvh, save_bvh
from mogeflow.motion.rigs import (
    DERIVED_TOE,
    END_SITE,
    HUMANML3D_KEYS,
    JointMapping,
    RigJoints,
    check_bones,
    detect_mapping,
    detect_up_axis,
    from_y_up,
    load_mapping,
    mapped_positions,
    mapping_from_dict,
    missing_joints,
    rest_positions,
    rest_transforms,
)
from mogeflow.motion.rotations import (
    axis_angle_to_quat,
    qbetween,
    qinv,
    qmul,
    qrot,
    quat_to_euler,
)

MappingLike = JointMapping | dict | str | Path | None

REMEDY = ("Pass mapping= (a dict or a JSON file in the format of `python -m "
          "data_prep.bvh_folder --help`; `mogeflow sample --rig-mapping FILE`) naming the "
          "rig's joints")
# Bend planes count fully from this bend angle on, and fade out towards a straight chain.
_FULL_BEND = math.sin(math.radians(20.0))
FOOT_KEYS = (7, 8, 10, 11)  # ankles and feet (toes) in HumanML3D order
LEG_BONES = ((1, 4), (4, 7), (2, 5), (5, 8))  # hip -> knee -> ankle, left and right


@dataclass(frozen=True)
class RigRetarget:
    """A motion on a template rig, and what was used to put it there.

    Attributes:
        bvh: the template's hierarchy and channels with the solved (T, C) motion.
        mapping: the joint mapping's name.
        up: the template's up axis, "y" or "z".
        scale: template units per metre of the motion's root trajectory (leg ratio).
        bones: (key, key) HumanML3D joint index pairs the rotations aim: each driven
            joint's key to the point its bone aims at, and the (right, left) pairs that set
            twists.
    """

    bvh: BVH
    mapping: str
    up: str
    scale: float
    bones: tuple[tuple[int, int], ...]


def resolve_mapping(bvh: BVH, mapping: MappingLike, source: str) -> JointMapping:
    """The joint mapping for a template: detected from its joint names when None, else a
    `JointMapping`, a dict in the mapping-file format, or a JSON mapping file; refused unless
    the template has every joint it names.

    Raises:
        ValueError: no built-in mapping fits, or the mapping names joints the template lacks
            (the message lists the HumanML3D joints that have no source and the template's
            own joint names).
    """
    if mapping is None:
        resolved = detect_mapping(bvh, source, remedy=REMEDY)
    elif isinstance(mapping, JointMapping):
        resolved = mapping
    elif isinstance(mapping, dict):
        resolved = mapping_from_dict(mapping, "mapping")
    elif isinstance(mapping, (str, Path)):
        resolved = load_mapping(mapping)
    else:
        raise ValueError(f"mapping must be None, a JointMapping, a dict or a JSON file path, "
                         f"got {type(mapping).__name__}")
    missing = missing_joints(RigJoints(bvh, source), resolved)
    if missing:
        listed = ", ".join(f"{key} <- {src!r}" for key, src in missing.items())
        raise ValueError(
            f"{source}: the rig cannot carry the motion: joint mapping {resolved.name!r} needs "
            f"joints it lacks for {len(missing)} of the 22 HumanML3D joints ({listed}). Its "
            f"{bvh.num_joints} joints: {bvh.joint_names}. {REMEDY}")
    return resolved


def _depths(parents: np.ndarray) -> np.ndarray:
    depth = np.zeros(len(parents), dtype=np.int64)
    for j, p in enumerate(parents):
        depth[j] = depth[p] + 1 if p >= 0 else 0
    return depth


def _nearest_driven(joint: int, parents: np.ndarray, driven: dict[int, int]) -> int | None:
    """`joint` itself when driven, else its nearest driven ancestor (None above them all)."""
    while joint >= 0 and joint not in driven:
        joint = int(parents[joint])
    return joint if joint >= 0 else None


def _links(bvh: BVH, driven: dict[int, int], pelvis: int, rest: np.ndarray,
           leg: float) -> dict[int, tuple[int, int]]:
    """The undriven joints that turn (module docstring), from the (J, 3) rest positions and
    the leg length: joint -> (the driven joint above, the next driven joint below, which it
    aims at)."""
    parents = bvh.parents
    chains: dict[int, tuple[int, list[int]]] = {}  # driven below -> (driven above, links)
    for below in sorted(driven):
        chain, j = [], int(parents[below])
        while j >= 0 and j not in driven:
            chain.append(j)  # deepest first
            j = int(parents[j])
        if below != pelvis and chain and j >= 0:
            chains[below] = (j, chain)
    branches: dict[int, int] = {}
    for _, chain in chains.values():
        for j in chain:
            branches[j] = branches.get(j, 0) + 1
    links = {}
    for below, (above, chain) in chains.items():
        for j in chain:
            rotations = [c for c in bvh.channels[j] if c.endswith("rotation")]
            if branches[j] == 1 and len(rotations) == 3 and \
                    np.linalg.norm(rest[below] - rest[j]) > 1e-6 * leg:
                links[j] = (above, below)
                break
    return links


@dataclass(frozen=True)
class _Plan:
    """What a template gives before any motion: driven joints, their points, rest vectors."""

    driven: dict[int, int]  # template joint -> HumanML3D key of its position
    carried: dict[int, list[int]]  # driven joint -> keys of the points that move with it
    links: dict[int, tuple[int, int]]  # aimed undriven joint -> (driven above, driven below)
    rest_keys: np.ndarray  # (22, 3) mapped rest pose, template units
    rest_joints: np.ndarray  # (J, 3) template rest positions
    pelvis: int
    carrier: int  # the joint whose position channels hold the root trajectory
    up: str
    leg: float  # rest hip-knee-ankle length, template units


def _plan(bvh: BVH, mapping: JointMapping, source: str, up: str | None) -> _Plan:
    rig = RigJoints(bvh, source)
    up = up or mapping.up
    if up not in (None, "y", "z"):
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    rest_keys = rest_positions(rig, mapping, up)
    up = up or detect_up_axis(rest_keys)
    check_bones(rest_keys, mapping, source)
    driven: dict[int, int] = {}
    for key, label in enumerate(HUMANML3D_KEYS):
        src = mapping.joints[label]
        if isinstance(src, str) and not src.endswith((END_SITE, DERIVED_TOE)):
            joint = rig.index(src, mapping)
            if joint in driven:
                raise ValueError(f"{source}: joint mapping {mapping.name!r} maps both "
                                 f"{HUMANML3D_KEYS[driven[joint]]} and {label} to joint "
                                 f"{bvh.joint_names[joint]!r}; each needs its own joint")
            driven[joint] = key
    pelvis_source = mapping.joints["pelvis"]
    if not (isinstance(pelvis_source, str) and rig.find(pelvis_source) in driven):
        raise ValueError(f"{source}: joint mapping {mapping.name!r} maps the pelvis to "
                         f"{pelvis_source!r}; retargeting needs it on one joint of the rig")
    pelvis = rig.index(pelvis_source, mapping)
    parents, depth = bvh.parents, _depths(bvh.parents)
    carried: dict[int, list[int]] = {j: [] for j in driven}
    for key, label in enumerate(HUMANML3D_KEYS):
        if key == driven[pelvis]:
            continue
        src = mapping.joints[label]
        if not isinstance(src, str):
            # A point between two joints moves with the deeper of the joints that move them.
            ends = [(src[0], 1.0 - src[2]), (src[1], src[2])]
            owners = [_nearest_driven(int(parents[rig.index(n, mapping)]), parents, driven)
                      for n, weight in ends if weight != 0.0]
            owner = max(owners, key=lambda o: -1 if o is None else depth[o])
        elif src.endswith((END_SITE, DERIVED_TOE)):
            joint = rig.index(src.removesuffix(END_SITE).removesuffix(DERIVED_TOE), mapping)
            owner = _nearest_driven(joint, parents, driven)
        else:
            owner = _nearest_driven(int(parents[rig.index(src, mapping)]), parents, driven)
        if owner is None:
            raise ValueError(f"{source}: {label} ({src!r}) is not below the pelvis joint "
                             f"{bvh.joint_names[pelvis]!r}; retargeting needs the pelvis to be "
                             "the topmost mapped joint")
        carried[owner].append(key)
    for joint, keys in carried.items():
        rotations = [c for c in bvh.channels[joint] if c.endswith("rotation")]
        if keys and len(rotations) < 3:
            raise ValueError(f"{source}: joint {bvh.joint_names[joint]!r} has to turn "
                             f"(it carries {[HUMANML3D_KEYS[k] for k in keys]}) but has only "
                             f"the rotation channels {rotations}; it needs X, Y and Z rotation")
    rest_joints, leg = rest_transforms(bvh)[1][0], _leg_length(rest_keys)
    links = _links(bvh, driven, pelvis, rest_joints, leg)
    path, j = [], pelvis
    while j >= 0:
        path.append(j)
        j = int(parents[j])
    carrier = next((j for j in reversed(path) if {"xposition", "yposition", "zposition"} <=
                    set(bvh.channels[j])), None)
    if carrier is None:
        raise ValueError(f"{source}: no joint from the root to the pelvis joint "
                         f"{bvh.joint_names[pelvis]!r} has X, Y and Z position channels to "
                         "carry the root trajectory")
    return _Plan(driven=driven, carried=carried, links=links, rest_keys=rest_keys,
                 rest_joints=rest_joints, pelvis=pelvis, carrier=carrier, up=up, leg=leg)


def check_template(template: BVH | str | Path, mapping: MappingLike = None,
                   up: str | None = None) -> JointMapping:
    """What `retarget_to_rig` refuses about a template, checked before any motion exists
    (the command line runs it before loading a model). Returns the mapping it would use.

    Raises:
        FileNotFoundError: no template file. BVHError: a malformed one. ValueError: the
            mapping problems of `retarget_to_rig`.
    """
    source = "template" if isinstance(template, BVH) else str(template)
    if not isinstance(template, BVH) and not Path(template).is_file():
        raise FileNotFoundError(f"no rig template BVH at {template}")
    bvh = template if isinstance(template, BVH) else read_bvh(template)
    resolved = resolve_mapping(bvh, mapping, source)
    _plan(bvh, resolved, source, up)
    return resolved


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _aim(rest: np.ndarray, target: np.ndarray, rest_ref: np.ndarray | None,
         target_ref: np.ndarray | None) -> np.ndarray:
    """(3,), (T, 3) [, (3,), (T, 3)] -> (T, 4): the shortest-arc swing taking `rest` onto
    `target`, then the twist about `target` that turns the part of `rest_ref` across the bone
    onto that part of `target_ref`. The twist fades to none as either reference lines up with
    its bone (a straight limb has no bend plane), in full from `_FULL_BEND` on."""
    swing = qbetween(np.broadcast_to(rest, target.shape), target)
    if rest_ref is None:
        return swing
    axis = _unit(target)
    turned = qrot(swing, np.broadcast_to(_unit(rest_ref), target.shape))
    turned_across = turned - np.sum(turned * axis, -1, keepdims=True) * axis
    ref = _unit(target_ref)
    ref_across = ref - np.sum(ref * axis, -1, keepdims=True) * axis
    angle = np.arctan2(np.sum(axis * np.cross(turned_across, ref_across), axis=-1),
                       np.sum(turned_across * ref_across, axis=-1))
    weight = np.clip(np.linalg.norm(turned_across, axis=-1) / _FULL_BEND, 0, 1) * \
        np.clip(np.linalg.norm(ref_across, axis=-1) / _FULL_BEND, 0, 1)
    return qmul(axis_angle_to_quat(axis * (weight * angle)[:, None]), swing)


def _aimed_keys(plan: _Plan, joint: int) -> tuple[int, tuple[int, int] | None]:
    """The point a driven joint's bone aims at, and the (right, left) pair across it.

    The bone aims at the farthest midline point it carries (pelvis: the spine; chest: the
    neck), else at its farthest point; the widest left/right pair among its points (hips,
    collars or shoulders) sets the twist, unless the rig puts the two on one spot. The other
    points only follow the joint: where a rig puts its hip joints relative to the pelvis, or
    a collar point on a clavicle, is its own design."""
    keys = plan.carried[joint]
    names = [HUMANML3D_KEYS[k] for k in keys]
    pairs = [(HUMANML3D_KEYS.index("right_" + n[5:]), k) for n, k in zip(names, keys,
             strict=True) if n.startswith("left_") and "right_" + n[5:] in names]
    width = [np.linalg.norm(plan.rest_keys[left] - plan.rest_keys[right])
             for right, left in pairs]
    pair = pairs[int(np.argmax(width))] if pairs and max(width) > 0.05 * plan.leg else None
    midline = [k for n, k in zip(names, keys, strict=True)
               if not n.startswith(("left_", "right_"))] or keys
    reach = np.linalg.norm(plan.rest_keys[midline] - plan.rest_joints[joint], axis=-1)
    return midline[int(np.argmax(reach))], pair


def _driven_rotation(plan: _Plan, joint: int, motion: np.ndarray,
                     to_parent: np.ndarray) -> np.ndarray:
    """(T, 4) rotation of a driven joint that carries points, in its parent, given the
    (T, 4) inverse of its parent's world rotation (module docstring)."""
    key_joint = {key: j for j, key in plan.driven.items()}
    main, pair = _aimed_keys(plan, joint)
    rest = plan.rest_keys[main] - plan.rest_joints[joint]
    target = qrot(to_parent, motion[:, main] - motion[:, plan.driven[joint]])
    if pair is not None:
        ref = pair
    else:
        nxt = key_joint.get(main)
        ref = (main, plan.carried[nxt][0]) if nxt is not None and \
            len(plan.carried[nxt]) == 1 else None
    if ref is None:
        return _aim(rest, target, None, None)
    return _aim(rest, target, plan.rest_keys[ref[1]] - plan.rest_keys[ref[0]],
                qrot(to_parent, motion[:, ref[1]] - motion[:, ref[0]]))


def _local_rotations(plan: _Plan, bvh: BVH, motion: np.ndarray) -> dict[int, np.ndarray]:
    """(T, 22, 3) motion in template axes -> driven joint or link -> (T, 4) rotation in its
    parent."""
    t = len(motion)
    identity = np.broadcast_to([1.0, 0.0, 0.0, 0.0], (t, 4))
    world: dict[int, np.ndarray] = {}  # file order: parents first
    at: dict[int, np.ndarray] = {}  # (T, 3) positions, template units, origin at the root
    local: dict[int, np.ndarray] = {}
    # Each link's target is scaled by its rest length over the motion's mean length; a
    # left/right pair shares one scale, so that the pair keeps the motion's proportions.
    groups: dict[tuple[int, str], list[int]] = {}
    for above, below in plan.links.values():
        side = HUMANML3D_KEYS[plan.driven[below]].removeprefix("left_").removeprefix("right_")
        groups.setdefault((above, side), []).append(below)
    link_scale = {}
    for (above, _), ends in groups.items():
        rest_length = sum(np.linalg.norm(plan.rest_joints[b] - plan.rest_joints[above])
                          for b in ends)
        motion_length = sum(np.linalg.norm(motion[:, plan.driven[b]] -
                                           motion[:, plan.driven[above]], axis=-1).mean()
                            for b in ends)
        for b in ends:
            link_scale[b] = rest_length / max(motion_length, 1e-12)
    posed = set()  # the solved joints and their ancestors; the rest stay still
    for joint in [*plan.driven, *plan.links]:
        while joint >= 0 and joint not in posed:
            posed.add(joint)
            joint = int(bvh.parents[joint])
    for joint in sorted(posed):
        parent = int(bvh.parents[joint])
        parent_world = world[parent] if parent >= 0 else identity
        at[joint] = (at[parent] if parent >= 0 else 0.0) + qrot(
            parent_world, np.broadcast_to(bvh.offsets[joint], (t, 3)))
        to_parent = qinv(parent_world)
        rotation = identity
        if joint in plan.links:
            above, below = plan.links[joint]
            lever = plan.rest_joints[below] - plan.rest_joints[joint]
            target = at[above] + link_scale[below] * (motion[:, plan.driven[below]] -
                                                      motion[:, plan.driven[above]])
            rotation = _aim(lever, qrot(to_parent, target - at[joint]), None, None)
        elif joint in plan.driven and plan.carried[joint]:
            rotation = _driven_rotation(plan, joint, motion, to_parent)
        if joint in plan.links or joint in plan.driven:
            local[joint] = rotation
        world[joint] = qmul(parent_world, rotation)
    return local


def _leg_length(points: np.ndarray) -> float:
    """Mean hip-knee-ankle length of (..., 22, 3) points over both legs (and frames)."""
    bones = [np.linalg.norm(points[..., b, :] - points[..., a, :], axis=-1) for a, b in LEG_BONES]
    return float((bones[0] + bones[1] + bones[2] + bones[3]).mean() / 2)


def retarget_to_rig(joints: np.ndarray, template: BVH | str | Path, mapping: MappingLike = None,
                    fps: float = 20.0, up: str | None = None) -> RigRetarget:
    """HumanML3D joint positions -> a `BVH` on the template's rig (see the module docstring).

    Args:
        joints: (T, 22, 3) positions in metres, Y up (HumanML3D order).
        template: the rig, a BVH file or a `BVH` value; its motion section is ignored.
        mapping: None (detect from the joint names), a `JointMapping`, a dict in the mapping
            file format or a JSON mapping file (`mogeflow.motion.rigs.MAPPING_HELP`).
        fps: frame rate written.
        up: the template's up axis, "y" or "z"; default the mapping's, else detected.

    Returns:
        `RigRetarget` with the BVH, the mapping used, the up axis, the root scale and the
        HumanML3D bones the rotations aim.

    Raises:
        ValueError: bad joints or fps; no mapping fits or the template lacks mapped joints
            (listing the HumanML3D joints without source and the template's joints); a joint
            that must turn without three rotation channels; no position channels to carry the
            root; a zero-length mapped bone.
    """
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (22, 3) or len(joints) < 1:
        raise ValueError(f"joints must be (T >= 1, 22, 3) HumanML3D positions, got "
                         f"{joints.shape}")
    if not np.isfinite(joints).all():
        raise ValueError("joints contain NaN or inf")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    source = "template" if isinstance(template, BVH) else str(template)
    bvh = template if isinstance(template, BVH) else read_bvh(template)
    resolved = resolve_mapping(bvh, mapping, source)
    plan = _plan(bvh, resolved, source, up)
    motion = from_y_up(joints, plan.up)
    scale = plan.leg / _leg_length(motion)
    local = _local_rotations(plan, bvh, motion)

    t = len(joints)
    columns, start = [], 0
    for chans in bvh.channels:
        columns.append({c: start + i for i, c in enumerate(chans)})
        start += len(chans)
    values = np.zeros((t, start))
    for j, cols in enumerate(columns):
        for i, axis in enumerate("xyz"):
            if f"{axis}position" in cols:
                values[:, cols[f"{axis}position"]] = bvh.offsets[j, i]
    for j, rotation in local.items():
        order = "".join(c[0] for c in bvh.channels[j] if c.endswith("rotation"))
        angles = np.unwrap(quat_to_euler(rotation, order), axis=0)
        for i, axis in enumerate(order):
            values[:, columns[j][f"{axis}rotation"]] = np.degrees(angles[:, i])
    # The path above the pelvis keeps its rest pose, so the pelvis sits at its rest position
    # moved by what the carrier's position channels add to the carrier's OFFSET.
    carrier = plan.carrier
    pelvis_at = scale * motion[:, 0] - plan.rest_joints[plan.pelvis] + bvh.offsets[carrier]
    for i, axis in enumerate("xyz"):
        values[:, columns[carrier][f"{axis}position"]] = pelvis_at[:, i]
    out = BVH(joint_names=list(bvh.joint_names), parents=bvh.parents, offsets=bvh.offsets,
              channels=bvh.channels, end_site_parents=bvh.end_site_parents,
              end_site_offsets=bvh.end_site_offsets, frame_time=1.0 / fps, motion=values)
    if not np.isfinite(values).all():
        bad = sorted({bvh.joint_names[j] for j, cols in enumerate(columns)
                      for c in cols.values() if not np.isfinite(values[:, c]).all()})
        raise ValueError(f"{source}: the solved channels of {bad} are not finite; the motion "
                         "has a zero-length bone there")
    up_index = "xyz".index(plan.up)
    feet = mapped_positions(*out.global_transforms(), RigJoints(out, source), resolved,
                            plan.up)[:, FOOT_KEYS, up_index]
    out.motion[:, columns[carrier][f"{plan.up}position"]] -= feet.min()
    bones = []
    for joint in sorted(plan.driven):
        if plan.carried[joint]:
            main, pair = _aimed_keys(plan, joint)
            bones += [(plan.driven[joint], main)] + ([pair] if pair else [])
    return RigRetarget(bvh=out, mapping=resolved.name, up=plan.up, scale=scale, bones=tuple(bones))


def write_bvh_on_rig(path: str | Path, joints: np.ndarray, template: BVH | str | Path,
                     mapping: MappingLike = None, fps: float = 20.0,
                     up: str | None = None) -> Path:
    """Write (T, 22, 3) HumanML3D joints (metres, Y up) as a BVH on the template's rig
    (`retarget_to_rig`). Returns the path written."""
    return save_bvh(retarget_to_rig(joints, template, mapping, fps, up).bvh, path)
