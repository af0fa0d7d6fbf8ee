"""The HumanML3D representation against the official data, and its round trips."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import fixture_path
from hypothesis import given
from hypothesis import strategies as st

from mogeflow.motion import (
    HUMANML3D,
    KIT,
    FeatureSlices,
    Motion,
    canonicalize_joints,
    features_from_joints,
    get_skeleton,
    joints_from_features,
    mirror,
    mirror_joints,
)
from mogeflow.motion import rotations as R
from mogeflow.motion.kinematics import forward_kinematics, inverse_kinematics

GROUPS = ("root", "ric", "rotations", "velocities", "contacts")
# scipy's Gaussian filter reaches 4 sigma = 80 frames; see test_golden_features_interior.
SMOOTHING_RADIUS = 80


@pytest.fixture(scope="module")
def official():
    joints = np.load(fixture_path("humanml3d_sample/new_joints/012314.npy"))
    features = np.load(fixture_path("humanml3d_sample/new_joint_vecs/012314.npy"))
    return joints, features


@pytest.fixture(scope="module")
def ours(official):
    return features_from_joints(official[0])


def random_motion(seed: int, frames: int = 40, skeleton=HUMANML3D) -> np.ndarray:
    """A smooth random motion on the uniform skeleton: (frames, J, 3) joints via FK."""
    rng = np.random.default_rng(seed)
    j = skeleton.num_joints
    t = np.linspace(0, 1, frames)[:, None, None]
    phase, amp = rng.uniform(0, 2 * np.pi, (1, j, 3)), rng.uniform(0, 0.5, (1, j, 3))
    aa = amp * np.sin(2 * np.pi * t + phase)
    aa[:, 0] = 0
    # the body turns by at most 1 rad over the clip: its heading never reaches 180 degrees from
    # frame 0's, where the stored angular velocity wraps (see test_heading_wrap_*)
    aa[:, 0, 1] = rng.uniform(-np.pi, np.pi) + t[:, 0, 0] * rng.uniform(-1.0, 1.0)
    quats = R.axis_angle_to_quat(aa)
    root = np.zeros((frames, 3))
    root[:, 0] = np.cumsum(rng.normal(0, 0.02, frames))
    root[:, 2] = np.cumsum(rng.normal(0.03, 0.02, frames))
    root[:, 1] = 0.9 * skeleton.bone_lengths.max() * 2.2 + 0.02 * np.sin(6 * t[:, 0, 0])
    return forward_kinematics(quats, root, skeleton, official=False)


# --- golden tests against the official HumanML3D processing ---------------------------------

def test_golden_feature_shapes_and_contacts(official, ours):
    joints, features = official
    assert ours.shape == (len(joints) - 1, 263)
    s = FeatureSlices.for_skeleton("humanml3d")
    np.testing.assert_array_equal(ours[:, s.contacts], features[: len(ours), s.contacts])


@pytest.mark.parametrize("group", GROUPS[:4])
def test_golden_features_median(official, ours, group):
    """Medians below 1e-5 in every dim group: the official code itself achieves ~4e-7."""
    s = getattr(FeatureSlices.for_skeleton("humanml3d"), group)
    err = np.abs(ours[:, s] - official[1][: len(ours), s])
    assert np.median(err) < 1e-5


@pytest.mark.parametrize("group", GROUPS[:4])
def test_golden_features_interior(official, ours, group):
    """Exact to 1e-5 everywhere the heading smoother could not see the clip's end.

    The official features (170 frames) were computed from 171 joint frames; new_joints holds
    the 170 recovered ones, so the Gaussian smoothing of the facing direction (sigma 20,
    truncated at 4 sigma = 80 frames) differs within 80 frames of the end. There the 6D
    rotations, which compose the heading with every bone, deviate most (up to 1.4e-2, checked
    below); everything farther from the end matches to 1e-5.
    """
    s = getattr(FeatureSlices.for_skeleton("humanml3d"), group)
    err = np.abs(ours[:-SMOOTHING_RADIUS, s] - official[1][: len(ours) - SMOOTHING_RADIUS, s])
    assert err.max() < 1e-5
    tail_tolerance = {"root": 1e-3, "ric": 1e-2, "rotations": 2e-2, "velocities": 1e-3}[group]
    assert np.abs(ours[:, s] - official[1][: len(ours), s]).max() < tail_tolerance


def test_golden_recovery(official):
    joints, features = official
    recovered = joints_from_features(features.astype(np.float64))
    assert np.abs(recovered - joints).max() <= 1e-5


def test_golden_recovery_torch_batched(official):
    joints, features = official
    batch = torch.from_numpy(np.stack([features, features])).double()
    recovered = joints_from_features(batch, lengths=torch.tensor([170, 100]))
    assert recovered.shape == (2, 170, 22, 3)
    assert (recovered[0] - torch.from_numpy(joints).double()).abs().max() <= 1e-5
    assert recovered[1, 100:].abs().max() == 0
    assert (recovered[1, :100] - recovered[0, :100]).abs().max() == 0


def test_unofficial_ik_changes_heading_dependent_dims(official, ours):
    fixed = features_from_joints(official[0], official_ik=False)
    s = FeatureSlices.for_skeleton("humanml3d")
    assert np.abs(fixed[:, s.rotations] - ours[:, s.rotations]).max() > 0.1
    np.testing.assert_array_equal(fixed[:, s.contacts], ours[:, s.contacts])
    # Either way the features describe the same motion.
    np.testing.assert_allclose(joints_from_features(fixed.astype(np.float64)),
                               canonicalize_joints(official[0])[:-1], atol=1e-5)


def test_momask_example_is_a_plausible_body():
    features = np.load(fixture_path("momask_example/000612.npy"))
    joints = joints_from_features(features)
    bones = HUMANML3D.bone_lengths_of(joints)
    assert (bones.max(0) - bones.min(0)).max() < 1e-3
    feet = list(HUMANML3D.left_foot + HUMANML3D.right_foot)
    assert abs(joints[:, feet, 1].min()) < 0.02


# --- round trips and properties --------------------------------------------------------------

@given(st.integers(0, 10_000))
def test_recovery_of_features_is_canonical_joints(seed):
    """Exact with the correct IK: the heading of these motions stays within 180 degrees."""
    joints = random_motion(seed)
    features = features_from_joints(joints, official_ik=False)
    recovered = joints_from_features(features.astype(np.float64))
    np.testing.assert_allclose(recovered, canonicalize_joints(joints, official_ik=False)[:-1],
                               atol=2e-5)


def heading_wraps(joints: np.ndarray, official_ik: bool) -> np.ndarray:
    """Frames k whose turn from heading k to k+1, as the features compute it, has a negative
    real part: there the stored angular velocity features[k, 0] takes arcsin's other branch."""
    positions = canonicalize_joints(joints, official_ik=official_ik)
    heading = inverse_kinematics(positions, HUMANML3D, smooth_forward=True,
                                 official=official_ik)[:, 0]
    return np.flatnonzero(R.qmul(heading[1:], R.qinv(heading[:-1]))[:, 0] < 0)


def test_heading_wrap_is_the_official_ik_recovery_error():
    """The official IK's quirk, stated: which motions recovery gets wrong, where and by how much.

    Over 250 fixed random motions: those whose official heading never wraps recover exactly;
    the others recover exactly up to the wrap frame k and are off from frame k+1 on, and
    flipping the sign of features[k, 0] at the wrap frames makes them exact again (so the
    whole error is the wrong branch of the stored angular velocity, a yaw error of 4 times
    |features[k, 0]|). With the correct IK none of these motions wraps.
    """
    affected = 0
    for seed in range(250):
        joints = random_motion(seed)
        canonical = canonicalize_joints(joints)[:-1]
        features = features_from_joints(joints).astype(np.float64)
        error = np.abs(joints_from_features(features) - canonical).max(axis=(1, 2))
        wraps = heading_wraps(joints, official_ik=True)
        assert len(heading_wraps(joints, official_ik=False)) == 0, seed
        # the last feature frame's angular velocity is not used by the recovery
        wraps = wraps[wraps < len(features) - 1]
        if len(wraps) == 0:
            assert error.max() < 2e-5, seed
            continue
        affected += 1
        k = wraps[0]
        assert error[:k + 1].max() < 2e-5 and error[k + 1:].max() > 1e-3, seed
        corrected = features.copy()
        corrected[wraps, 0] *= -1
        np.testing.assert_allclose(joints_from_features(corrected), canonical, atol=2e-5)
    assert affected >= 5  # 7 of these 250 motions; 26 of seeds 0..999


def test_heading_wrap_of_a_full_turn_happens_with_either_ik():
    """The wrap belongs to the feature format: a body turning on the spot through 360
    degrees wraps once, halfway, with the correct IK too, and recovers exactly after the
    same sign flip."""
    frames = 80
    aa = np.zeros((frames, 22, 3))
    aa[:, 0, 1] = np.linspace(0, 2 * np.pi, frames)
    root = np.zeros((frames, 3))
    root[:, 1], root[:, 2] = 0.95, np.linspace(0, 1, frames)
    joints = forward_kinematics(R.axis_angle_to_quat(aa), root, HUMANML3D, official=False)
    for official_ik in (True, False):
        features = features_from_joints(joints, official_ik=official_ik).astype(np.float64)
        canonical = canonicalize_joints(joints, official_ik=official_ik)[:-1]
        wraps = heading_wraps(joints, official_ik)
        assert len(wraps) == 1 and abs(wraps[0] - frames / 2) <= 2
        assert np.abs(joints_from_features(features) - canonical).max() > 0.05
        features[wraps, 0] *= -1
        np.testing.assert_allclose(joints_from_features(features), canonical, atol=2e-5)


@given(st.integers(0, 10_000))
def test_mirror_twice_is_identity(seed):
    features = features_from_joints(random_motion(seed))
    np.testing.assert_array_equal(mirror(mirror(features)), features)
    joints = random_motion(seed)
    np.testing.assert_array_equal(mirror_joints(mirror_joints(joints)), joints)


@given(st.integers(0, 10_000))
def test_mirror_of_features_equals_features_of_mirror(seed):
    joints = random_motion(seed)
    direct = features_from_joints(mirror_joints(joints), retarget=False)
    swapped = mirror(features_from_joints(joints, retarget=False))
    np.testing.assert_allclose(swapped, direct, atol=1e-4)


def test_mirror_torch_matches_numpy(official):
    features = official[1]
    np.testing.assert_allclose(mirror(torch.from_numpy(features)).numpy(), mirror(features))


@given(st.integers(0, 10_000))
def test_kinematics_torch_and_numpy_agree(seed):
    joints = random_motion(seed)
    q_np = inverse_kinematics(joints, HUMANML3D)
    q_t = inverse_kinematics(torch.from_numpy(joints), HUMANML3D)
    np.testing.assert_allclose(q_t.numpy(), q_np, atol=1e-12)
    fk_np = forward_kinematics(q_np, joints[:, 0], HUMANML3D)
    fk_t = forward_kinematics(q_t, torch.from_numpy(joints[:, 0]), HUMANML3D)
    np.testing.assert_allclose(fk_t.numpy(), fk_np, atol=1e-12)
    # IK then FK on the uniform skeleton gives the joints back.
    np.testing.assert_allclose(fk_np, joints, atol=1e-9)


def test_recovery_is_differentiable(official):
    features = torch.from_numpy(official[1][:40]).double().requires_grad_(True)
    joints_from_features(features).square().sum().backward()
    assert torch.isfinite(features.grad).all() and features.grad[:, 4:67].abs().sum() > 0


def test_kit_features_round_trip():
    joints = random_motion(3, skeleton=KIT) * 1000
    features = features_from_joints(joints, "kit")
    assert features.shape == (39, 251)
    recovered = joints_from_features(features.astype(np.float64), "kit")
    np.testing.assert_allclose(recovered, canonicalize_joints(joints, "kit")[:-1], atol=1e-2)


def test_motion_save_load_round_trip(tmp_path, official):
    motion = Motion.from_features(official[1], text="a person walks", meta={"clip": "012314"})
    path = motion.save(tmp_path / "m.npz")
    loaded = Motion.load(path)
    np.testing.assert_array_equal(loaded.features, motion.features)
    np.testing.assert_array_equal(loaded.joints, motion.joints)
    assert (loaded.text, loaded.meta, loaded.fps) == ("a person walks", {"clip": "012314"}, 20.0)
    motion.to_npy(tmp_path / "j.npy")
    assert np.load(tmp_path / "j.npy").shape == (170, 22, 3)


# --- bad input ------------------------------------------------------------------------------

@pytest.mark.parametrize("shape", [(10, 21, 3), (10, 22), (10, 22, 2)])
def test_features_reject_wrong_shapes(shape):
    with pytest.raises(ValueError, match=r"shape \(T, 22, 3\)"):
        features_from_joints(np.zeros(shape))


def test_features_reject_nan_and_short_clips():
    joints = random_motion(0)
    joints[5, 3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN or inf at frame 5 "):
        features_from_joints(joints)
    with pytest.raises(ValueError, match="has 1 frame; at least 2 are needed"):
        features_from_joints(random_motion(0)[:1])


def test_unknown_skeleton_and_wrong_feature_width():
    with pytest.raises(ValueError, match="unknown skeleton 'smplx'"):
        get_skeleton("smplx")
    with pytest.raises(ValueError, match=r"\(\.\.\., T, 263\)"):
        joints_from_features(np.zeros((10, 251)))
    with pytest.raises(ValueError, match=r"lengths must have shape \(B,\)"):
        joints_from_features(torch.zeros(2, 10, 263), lengths=torch.tensor([3]))
    with pytest.raises(ValueError, match=r"Motion: joints must have shape \(T, 22, 3\)"):
        Motion(joints=np.zeros((5, 21, 3)))


def test_motion_exports_to_bvh_and_gif(tmp_path, official):
    from mogeflow.motion.bvh import read_bvh
    from mogeflow.motion.smpl_bvh import bvh_to_humanml3d_order

    motion = Motion(joints=official[0][:24])
    back = bvh_to_humanml3d_order(read_bvh(motion.to_bvh(tmp_path / "m.bvh")))
    assert np.abs(back - official[0][:24]).max() < 1e-3
    import imageio.v3 as iio

    from mogeflow.viz import get_renderer

    gif = motion.to_gif(tmp_path / "m.gif", renderer=get_renderer("matplotlib"), step=2)
    assert iio.imread(gif, index=None).shape[0] == 12
