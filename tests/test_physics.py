"""Physical checks: they pass on plausible motion and fail on each kind of bad motion."""

from __future__ import annotations

import numpy as np
import pytest

from data_prep.builtin.motions import ClipBuilder, Style
from mogeflow.motion import HUMANML3D, physics


@pytest.fixture(scope="module")
def walk() -> np.ndarray:
    rng = np.random.default_rng(3)
    builder = ClipBuilder(rng, Style.sample(rng))
    builder.locomote("walk", speed=1.3, step_time=0.54, steps=5)
    joints, _ = builder.finish()
    return joints


def test_plausible_walk_passes_every_check(walk):
    assert physics.bone_length_drift(walk).max_rel < 1e-6
    assert abs(physics.ground_penetration(walk).min_height) < 0.02
    skate = physics.foot_skating(walk)
    assert skate.mean_slide < 0.005 and skate.contact_fraction > 0.4
    assert physics.bend_directions(walk).wrong_frames == 0.0
    assert physics.joint_jumps(walk).max_step < 0.4
    assert 0.8 < physics.root_speed(walk).max() < 1.8


def test_bone_drift_detects_a_stretching_bone(walk):
    bad = walk.copy()
    bad[:, 18] += np.linspace(0, 0.05, len(bad))[:, None] * np.array([0.0, -1.0, 0.0])
    drift = physics.bone_length_drift(bad)
    assert drift.max_rel > 0.1 and drift.worst_bone in (18, 20)


def test_ground_penetration_detects_a_sinking_body(walk):
    bad = walk - np.array([0.0, 0.05, 0.0])
    result = physics.ground_penetration(bad)
    assert result.min_height < -0.02 and result.frames_below > 0.5


def test_foot_skating_detects_a_sliding_planted_foot(walk):
    bad = walk.copy()
    slide = np.arange(len(bad))[:, None] * 0.02  # 2 cm per frame, still "in contact"
    for joint in HUMANML3D.left_foot:
        bad[:, joint, 0] += slide[:, 0]
    assert physics.foot_skating(bad).mean_slide > 0.01
    assert physics.foot_skating(walk).mean_slide < 0.005


def test_foot_skating_takes_feature_contacts_per_frame_or_per_step(walk):
    contacts = np.ones((len(walk), 4))
    a = physics.foot_skating(walk, contacts=contacts)
    b = physics.foot_skating(walk, contacts=contacts[:-1])
    assert a == b and a.contact_fraction == 1.0
    with pytest.raises(ValueError, match="contacts must have shape"):
        physics.foot_skating(walk, contacts=np.ones((3, 4)))


def test_backward_knee_is_detected(walk):
    bad = walk.copy()
    hip, knee, ankle = bad[:, 1], bad[:, 4], bad[:, 7]
    axis = (ankle - hip) / np.linalg.norm(ankle - hip, axis=-1, keepdims=True)
    foot = hip + ((knee - hip) * axis).sum(-1, keepdims=True) * axis
    bad[:, 4] = 2 * foot - knee  # reflect the knee through the hip-ankle line
    check = physics.bend_directions(bad)
    assert check.knee_min < physics.KNEE_MIN_SCORE and check.wrong_frames > 0.3


def test_elbow_folding_backward_is_detected(walk):
    bad = walk.copy()
    forward = np.array([0.0, 0.0, 1.0])
    facing = physics._unit(np.cross(physics.UP, bad[0, 17] - bad[0, 16]))
    assert facing @ forward > 0.9
    # Upper arm hanging, forearm bent straight back behind the body.
    bad[:, 18] = bad[:, 16] + np.array([0.0, -0.26, 0.0])
    bad[:, 20] = bad[:, 18] + np.array([0.0, -0.05, -0.26])
    check = physics.bend_directions(bad)
    assert check.elbow_min < physics.ELBOW_MIN_SCORE and check.wrong_frames == 1.0


def test_root_speed_of_a_constant_translation():
    joints = np.zeros((21, 22, 3))
    joints[:, :, 2] = np.arange(21)[:, None] * 0.07  # 7 cm per frame at 20 fps
    np.testing.assert_allclose(physics.root_speed(joints), 1.4)
    assert physics.mean_root_speed(joints, 5, 15) == pytest.approx(1.4)


def test_joint_jump_finds_a_teleporting_wrist(walk):
    bad = walk.copy()
    bad[20, 21] += np.array([0.5, 0.0, 0.0])
    jump = physics.joint_jumps(bad)
    assert jump.joint == 21 and jump.frame in (19, 20) and jump.max_step > 0.5


def test_bad_shapes_raise_clear_errors():
    with pytest.raises(ValueError, match=r"\(T, 22, 3\)"):
        physics.bone_length_drift(np.zeros((10, 21, 3)))
    with pytest.raises(ValueError, match="at least 2 frames"):
        physics.root_speed(np.zeros((1, 22, 3)))
    with pytest.raises(ValueError, match="HumanML3D joint layout"):
        physics.bend_directions(np.zeros((4, 21, 3)), "kit")
