"""Attribute checks on constructed motions with known answers (a real pose moved by hand)."""

import json

import numpy as np
import pytest
from conftest import fixture_path

from mogeflow.eval.attributes import attribute_report, check_clip, heading_yaw, travel
from mogeflow.motion import features_from_joints


@pytest.fixture(scope="module")
def pose():
    """(22, 3) a real standing-ish pose facing +Z, pelvis at x = z = 0."""
    joints = np.load(fixture_path("humanml3d_sample/new_joints/012314.npy"))
    p = joints[0].astype(np.float64)
    p[:, [0, 2]] -= p[0, [0, 2]]
    return p


def rotate_y(points, angle):
    c, s = np.cos(angle), np.sin(angle)
    out = points.copy()
    out[..., 0] = c * points[..., 0] + s * points[..., 2]
    out[..., 2] = -s * points[..., 0] + c * points[..., 2]
    return out


def segment(action, params, start, end, **measured):
    seg = {"action": action, "params": params, "start": start, "end": end}
    if measured:
        seg["measured"] = measured
    return seg


def clip(name, frames, *segments):
    return {"name": name, "fps": 20.0, "num_frames": frames, "segments": list(segments)}


def walking(pose, frames, velocity):
    """The pose slid at a constant (vx, vz) m/frame."""
    steps = np.arange(frames)[:, None] * np.array([velocity[0], 0.0, velocity[1]])
    return pose[None] + steps[:, None, :]


def by_attribute(checks):
    return {c.attribute: c for c in checks}


def test_heading_of_the_pose_and_its_rotations(pose):
    turned = np.stack([rotate_y(pose, a) for a in np.linspace(0, np.pi / 2, 30)])
    yaw = heading_yaw(turned)
    assert abs(yaw[0]) < 0.35  # the recorded pose faces roughly +Z
    assert np.degrees(yaw[-1] - yaw[0]) == pytest.approx(90.0, abs=1.0)


def test_travel_direction_distance_and_speed_class(pose):
    yaw0 = heading_yaw(pose[None])[0]
    fwd = np.array([np.sin(yaw0), np.cos(yaw0)])
    motion = walking(pose, 61, fwd * 1.25 / 20)  # 1.25 m/s for 3 s = 3.75 m
    gt = clip("w", 61, segment("walk", {"speed": "normally", "steps": 6}, 0, 61,
                               distance_m=3.75, speed_mps=1.25))
    checks = by_attribute(check_clip(motion, gt))
    assert checks["travel direction"].measured == "forward" and checks["travel direction"].ok
    assert checks["travel distance"].measured == pytest.approx(3.75, abs=0.01)
    assert checks["travel distance"].ok
    assert checks["speed class"].measured == "normally" and checks["speed class"].ok
    # The same ground truth against walking backwards, too slowly:
    back = walking(pose, 61, -fwd * 0.8 / 20)
    checks = by_attribute(check_clip(back, gt))
    assert checks["travel direction"].measured == "backward" and not checks["travel direction"].ok
    assert checks["speed class"].measured == "slowly" and not checks["speed class"].ok
    assert not checks["travel distance"].ok
    left = walking(pose, 61, np.array([fwd[1], -fwd[0]]) * 1.25 / 20)
    assert travel(left, heading_yaw(left), 0, 61)[0] == "left"


def test_turn_direction_and_angle(pose):
    frames = 40
    left = np.stack([rotate_y(pose, a) for a in np.linspace(0, np.radians(90), frames)])
    gt = clip("t", frames, segment("turn", {"side": "left", "angle": 90}, 0, frames))
    assert all(c.ok for c in check_clip(left, gt))
    right = np.stack([rotate_y(pose, -a) for a in np.linspace(0, np.radians(90), frames)])
    checks = by_attribute(check_clip(right, gt))
    assert checks["turn direction"].measured == "right" and not checks["turn direction"].ok
    assert checks["turn angle"].ok  # the angle alone is right
    small = np.stack([rotate_y(pose, a) for a in np.linspace(0, np.radians(30), frames)])
    assert not by_attribute(check_clip(small, gt))["turn angle"].ok


def test_jump_count_and_kicking_foot(pose):
    t = np.arange(80)
    lift = 0.25 * np.clip(np.sin(2 * np.pi * t / 40), 0, None)  # two bumps of 0.25 m
    jumping = pose[None].repeat(80, 0)
    jumping[..., 1] += lift[:, None]
    for reps, ok in ((2, True), (3, False)):
        checks = check_clip(jumping, clip("j", 80, segment("jump", {"reps": reps}, 0, 80)))
        assert by_attribute(checks)["jumps"].measured == 2
        assert by_attribute(checks)["jumps"].ok is ok
    kicking = pose[None].repeat(60, 0)
    kick = 0.6 * np.clip(np.sin(np.pi * (t[:60] - 10) / 30), 0, None) * (t[:60] >= 10)
    kicking[:, [8, 11], 1] += kick[:, None]  # right ankle and toe
    kicking[:, [8, 11], 2] += kick[:, None]
    checks = by_attribute(check_clip(kicking, clip("k", 60, segment(
        "kick", {"side": "right", "reps": 1}, 0, 60))))
    assert checks["kick foot"].measured == "right" and checks["kick foot"].ok
    assert checks["kick repetitions"].measured == 1 and checks["kick repetitions"].ok
    wrong = by_attribute(check_clip(kicking, clip("k", 60, segment(
        "kick", {"side": "left", "reps": 1}, 0, 60))))
    assert not wrong["kick foot"].ok


def test_report_scores_features_and_skips_real_clips(pose):
    yaw0 = heading_yaw(pose[None])[0]
    fwd = np.array([np.sin(yaw0), np.cos(yaw0)])
    motion = walking(pose, 62, fwd * 1.25 / 20)
    features = features_from_joints(motion)  # (61, 263): the report recovers joints itself
    gt = clip("w", 61, segment("walk", {"speed": "normally", "steps": 6}, 0, 61,
                               distance_m=3.75, speed_mps=1.25))
    real = {"name": "real_x", "real": True, "fps": 20.0, "num_frames": 61,
            "segments": [{"action": "dance", "params": {}, "start": 0, "end": 61}]}
    report = attribute_report([features, motion[:61]], [gt, real])
    assert report.overall == 1.0 and report.unchecked == ["real_x"]
    assert set(report.per_attribute()) == {"travel direction", "travel distance", "speed class"}
    assert report.physics["ground_penetration_min_m"] == pytest.approx(
        min(motion[..., 1].min(), 0.0), abs=0.02)
    assert "| **overall** | 1.000 | 3 |" in report.table()
    with pytest.raises(ValueError, match="2 motions but 1"):
        attribute_report([motion, motion], [gt])
    with pytest.raises(ValueError, match=r"\(T, 22, 3\)"):
        check_clip(motion[:, :5], gt)


def test_dataset_report_on_real_and_reconstructed_clips(tmp_path, pose):
    from mogeflow.data import MotionDataset
    from mogeflow.eval.attributes import dataset_attribute_report
    from mogeflow.eval.protocol import Reconstruction

    yaw0 = heading_yaw(pose[None])[0]
    fwd = np.array([np.sin(yaw0), np.cos(yaw0)])
    for sub in ("new_joint_vecs", "texts", "attributes"):
        (tmp_path / sub).mkdir()
    for i, speed in enumerate((0.9, 1.25, 1.6)):
        feats = features_from_joints(walking(pose, 62, fwd * speed / 20))
        np.save(tmp_path / "new_joint_vecs" / f"c{i}.npy", feats)
        (tmp_path / "texts" / f"c{i}.txt").write_text(
            "a person walks forward#a/DET person/NOUN walk/VERB forward/ADV#0.0#0.0\n")
        word = ("slowly", "normally", "quickly")[i]
        (tmp_path / "attributes" / f"c{i}.json").write_text(json.dumps(clip(
            f"c{i}", 61, segment("walk", {"speed": word, "steps": 6}, 0, 61,
                                 distance_m=speed * 3, speed_mps=speed))))
    (tmp_path / "test.txt").write_text("c0\nc1\nc2\n")
    np.save(tmp_path / "Mean.npy", np.zeros(263, np.float32))
    np.save(tmp_path / "Std.npy", np.ones(263, np.float32))
    ds = MotionDataset(tmp_path, use_cache=False, progress=False)
    real = dataset_attribute_report(ds, "test")
    assert real.overall == 1.0 and real.counts()["speed class"] == 3
    def in_place(motions):  # a "reconstruction" that loses the root's travel
        out = [m.copy() for m in motions]
        for m in out:
            m[:, 1:3] = 0.0
        return out

    frozen = dataset_attribute_report(ds, "test", generate_fn=Reconstruction(in_place))
    assert frozen.per_attribute()["travel direction"] == 0.0
    assert frozen.per_attribute()["speed class"] == pytest.approx(1 / 3)  # "slowly" survives


def test_physics_summary_of_no_clips_says_so():
    from mogeflow.eval.attributes import physics_summary

    with pytest.raises(ValueError, match="at least one joint clip, got none"):
        physics_summary([])
