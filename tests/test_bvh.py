"""BVH reader and writer: against an independent reader, on real files, and on broken files."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from bvhio_reference import worst_position_error
from hypothesis import given
from hypothesis import strategies as st

from mogeflow.motion.bvh import BVH, BVHError, read_bvh, save_bvh
from mogeflow.motion.rotations import euler_to_quat, qmul, qrot
from mogeflow.motion.smpl_bvh import (
    SMPL_BVH_JOINTS,
    bvh_to_humanml3d_order,
    smpl_bvh_from_joints,
    write_bvh,
)
from tests.conftest import fixture_path

SMALL_BVH = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Spine
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.05
1 2 3 90 0 0 0 0 0
1 2 3 0 0 0 0 90 0
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "clip.bvh"
    path.write_text(text)
    return path


def test_cmu_01_01_matches_bvhio_on_every_joint_position():
    bvhio = pytest.importorskip("bvhio")
    path = fixture_path("mocap/cmu_bvh/01_01.bvh")
    ours = read_bvh(path)
    assert (ours.num_joints, ours.num_frames) == (31, 2752)
    assert ours.fps == pytest.approx(120.0, rel=1e-4)
    worst = worst_position_error(bvhio, path, ours)
    # bvhio computes in float32 (glm); the body spans ~40 file units, so 1e-4 is float32 noise.
    assert worst < 1e-4


def test_small_file_forward_kinematics_by_hand(tmp_path):
    bvh = read_bvh(_write(tmp_path, SMALL_BVH))
    pos = bvh.global_positions(include_end_sites=True)
    assert pos.shape == (2, 3, 3)
    # Frame 0: Hips rotated 90 degrees about Z sends the +Y end site offset to -X.
    np.testing.assert_allclose(pos[0], [[1, 2, 3], [-9, 2, 3], [-14, 2, 3]], atol=1e-12)
    # Frame 1: the Spine's 90 degrees about X (second channel) tips its +Y end site to +Z.
    np.testing.assert_allclose(pos[1], [[1, 2, 3], [1, 12, 3], [1, 12, 8]], atol=1e-12)
    assert bvh.frame_time == 0.05


def test_written_012314_reads_back_within_a_millimetre(tmp_path):
    joints = np.load(fixture_path("humanml3d_sample/new_joints/012314.npy"))
    path = write_bvh(tmp_path / "012314.bvh", joints, fps=20)
    back = read_bvh(path)
    assert back.num_frames == len(joints) and back.fps == pytest.approx(20.0)
    assert back.joint_names[:4] == ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot"]
    recovered = bvh_to_humanml3d_order(back)
    assert np.abs(recovered - joints).max() < 1e-3


def test_written_bvh_reads_the_same_in_bvhio(tmp_path):
    bvhio = pytest.importorskip("bvhio")
    joints = np.load(fixture_path("humanml3d_sample/new_joints/012314.npy"))
    path = write_bvh(tmp_path / "012314.bvh", joints)
    root = bvhio.readAsHierarchy(str(path))
    by_name = {j.Name: j for j, _, _ in root.layout()}
    hml_order = [by_name[name] for name, _, _, _ in sorted(SMPL_BVH_JOINTS, key=lambda r: r[1])]
    worst = 0.0
    for frame in range(len(joints)):
        root.loadPose(frame)
        ref = np.array([np.array(j.PositionWorld) for j in hml_order])
        worst = max(worst, float(np.abs(ref - joints[frame]).max()))
    assert worst < 1e-3


def test_written_bvh_keeps_the_smpl_template_hierarchy(tmp_path):
    template = read_bvh(fixture_path("momask_example/smpl_template.bvh"))
    joints = np.load(fixture_path("humanml3d_sample/new_joints/012314.npy"))
    ours = read_bvh(write_bvh(tmp_path / "a.bvh", joints))
    assert ours.joint_names == template.joint_names
    np.testing.assert_array_equal(ours.parents, template.parents)
    assert ours.channels == template.channels
    # Rest pose: the template's T-pose directions (bones rescaled to the motion's lengths);
    # only the three-child sets of the pelvis and spine3 turn a little (< 3 degrees here) to
    # fit the motion's own layout.
    cos = np.sum(_unit(ours.offsets[1:]) * _unit(template.offsets[1:]), axis=-1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 5


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_boxing_toes_extra_frame_line_is_read_with_a_warning():
    path = fixture_path("mocap/bvh_edge_cases/Boxing_Toes.bvh")
    with pytest.warns(UserWarning, match="declares 3069 frames but the file holds 3070"):
        bvh = read_bvh(path)
    assert bvh.num_frames == 3070 and bvh.num_joints == 21
    assert bvh.fps == pytest.approx(100.0)
    # The last line really is a frame: its root position continues the previous frames'.
    root = bvh.global_positions()[:, 0]
    step = np.linalg.norm(np.diff(root, axis=0), axis=-1)
    assert step[-1] < 5 * np.median(step) + 1e-3


@pytest.mark.parametrize(("edit", "line", "message"), [
    (lambda t: t.replace("CHANNELS 3 Zrotation", "CHANNELS 4 Zrotation"), 9, "declares 4"),
    (lambda t: t.replace("OFFSET 0 10 0", "OFFSET 0 ten 0"), 8, "non-numeric"),
    (lambda t: t.replace("OFFSET 0 10 0", "OFFSET 0 10"), 8, "needs 3 numbers"),
    (lambda t: t.replace("Yrotation\n\t\tEnd", "Wrotation\n\t\tEnd"), 9, "unknown channel"),
    (lambda t: t.replace("1 2 3 0 0 0 0 90 0", "1 2 3 0 0 0 0 x 0"), 20, "non-numeric"),
    (lambda t: t.replace("1 2 3 0 0 0 0 90 0", "1 2 3 0 0 0 0 90"), 20, "truncated frame"),
    (lambda t: t.replace("1 2 3 0 0 0 0 90 0\n", ""), 19, "truncated file"),
    (lambda t: t.replace("Frames: 2", "Frames: two"), 17, "not an integer"),
    (lambda t: t.replace("Frame Time: 0.05", "Frame Time: 0"), 18, "positive"),
    (lambda t: t.replace("1 2 3 90 0 0 0 0 0", "1 2 3 90 0 nan 0 0 0"), 19, "non-finite"),
    (lambda t: t[: t.index("MOTION")], 15, "file ends early"),
    (lambda t: t[: t.index("\t\tEnd Site")], 9, "file ends early"),
    (lambda t: t.replace("HIERARCHY", "HIERARCHIE"), 1, "starts with HIERARCHY"),
])
def test_malformed_files_raise_bvherror_with_the_line(tmp_path, edit, line, message):
    path = _write(tmp_path, edit(SMALL_BVH))
    with pytest.raises(BVHError, match=message) as info:
        read_bvh(path)
    assert info.value.line == line
    assert f"line {line}" in str(info.value) and str(path) in str(info.value)


def test_truncated_real_file_raises_bvherror(tmp_path):
    text = fixture_path("mocap/cmu_bvh/01_01.bvh").read_text()
    cut = text[: len(text) // 2]
    with pytest.raises(BVHError, match="truncated") as info:
        read_bvh(_write(tmp_path, cut))
    assert info.value.line == cut.count("\n") + 1


def test_writer_rejects_bad_joints(tmp_path):
    with pytest.raises(ValueError, match=r"\(T, 22, 3\)"):
        write_bvh(tmp_path / "a.bvh", np.zeros((10, 21, 3)))
    bad = np.zeros((10, 22, 3))
    bad[3, 4, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        write_bvh(tmp_path / "a.bvh", bad)


ORDERS = ["xyz", "xzy", "yxz", "yzx", "zxy", "zyx"]


@pytest.mark.parametrize("order", ORDERS)
def test_every_rotation_order_reads_as_intrinsic_composition(tmp_path, order):
    rng = np.random.default_rng(ORDERS.index(order))
    angles = rng.uniform(-170, 170, size=(5, 3))
    chans = " ".join(f"{a.upper()}rotation" for a in order)
    text = SMALL_BVH.replace("Zrotation Xrotation Yrotation", chans)
    frames = "\n".join("0 0 0 " + " ".join(f"{a:.9f}" for a in row) + " 0 0 0" for row in angles)
    text = text.replace("Frames: 2", "Frames: 5")
    text = text[: text.index("1 2 3")] + frames + "\n"
    bvh = read_bvh(_write(tmp_path, text))
    q = euler_to_quat(np.radians(angles), order)
    np.testing.assert_allclose(bvh.global_positions()[:, 1], qrot(q, np.array([0.0, 10, 0])),
                               atol=1e-7)


@given(order=st.sampled_from(ORDERS), seed=st.integers(0, 2**31 - 1))
def test_any_rotation_order_round_trips_through_save_and_read(tmp_path_factory, order, seed):
    rng = np.random.default_rng(seed)
    joints = np.load(fixture_path("humanml3d_sample/new_joints/012314.npy"))[::17]
    # A random rigid turn of the whole clip exercises large root angles in every order.
    turn = euler_to_quat(rng.uniform(-np.pi, np.pi, 3), "xyz")
    joints = qrot(turn, joints)
    bvh = smpl_bvh_from_joints(joints, rotation_order=order)
    path = save_bvh(bvh, tmp_path_factory.mktemp("rt") / f"{order}.bvh", precision=9)
    back = read_bvh(path)
    assert back.channels[1] == tuple(f"{a}rotation" for a in order)
    np.testing.assert_allclose(back.local_rotations() * _sign(back, bvh),
                               bvh.local_rotations(), atol=1e-6)
    assert np.abs(bvh_to_humanml3d_order(back) - joints).max() < 1e-5


def _sign(a: BVH, b: BVH) -> np.ndarray:
    """Quaternion signs aligning a's rotations with b's (q and -q are the same rotation)."""
    dot = np.sum(a.local_rotations() * b.local_rotations(), axis=-1, keepdims=True)
    return np.where(dot < 0, -1.0, 1.0)


def test_bvh_value_rejects_inconsistent_parts():
    with pytest.raises(BVHError, match="motion must be"):
        BVH(joint_names=["a"], parents=[-1], offsets=[[0, 0, 0]], channels=[("xrotation",)],
            end_site_parents=[], end_site_offsets=np.zeros((0, 3)), frame_time=0.1,
            motion=np.zeros((3, 2)))


def test_reading_twice_gives_no_warning_for_a_consistent_file(tmp_path):
    path = _write(tmp_path, SMALL_BVH)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_bvh(path)


def test_local_composition_matches_parent_chain(tmp_path):
    bvh = read_bvh(_write(tmp_path, SMALL_BVH))
    world_q, _ = bvh.global_transforms()
    local = bvh.local_rotations()
    np.testing.assert_allclose(world_q[:, 1], qmul(local[:, 0], local[:, 1]), atol=1e-12)
