"""Smoothness measures: facing jitter (raw against ~1 s averaged yaw travel) and joint jerk, on
synthetic walks with known facing, the real fixture clip and the fixture corpus, and their
columns in the protocol."""

import numpy as np
import pytest
import torch
from conftest import fixture_path
from eval_corpus import fixture_corpus as fixture_corpus_fixture
from eval_corpus import one_thread as one_thread_fixture

from mogeflow.eval.evaluator import EvaluatorConfig, TextMotionEvaluator
from mogeflow.eval.protocol import REAL_ROW, evaluate
from mogeflow.eval.smoothness import (
    clip_smoothness,
    code_change_rate,
    facing_yaw,
    joint_jerk,
    smoothed,
    smoothing_window,
    smoothness_ratios,
    smoothness_scores,
)
from mogeflow.eval.words import WordVectors
from mogeflow.motion import features_from_joints
from mogeflow.motion.skeleton import get_skeleton

fixture_corpus = fixture_corpus_fixture
one_thread = one_thread_fixture

FPS, SECONDS = 20, 8


def walk_joints(total_turn_degrees: float, frames: int = FPS * SECONDS + 1) -> np.ndarray:
    """(frames, 22, 3) rest pose walking at 1.2 m/s, turning at a constant rate."""
    sk = get_skeleton("humanml3d")
    rest = np.zeros((22, 3))
    for j, parent in enumerate(sk.parents):
        if parent >= 0:
            rest[j] = rest[parent] + sk.rest_offsets[j]
    rest[:, 1] -= rest[:, 1].min()
    yaw = np.radians(total_turn_degrees) * np.linspace(0, 1, frames)
    heading = np.stack([np.sin(yaw), np.zeros(frames), np.cos(yaw)], -1)
    root = np.concatenate([[np.zeros(3)], np.cumsum(heading[:-1] * 1.2 / FPS, axis=0)])
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x, z = rest[None, :, 0], rest[None, :, 2]
    rotated = np.stack([c * x + s * z, np.broadcast_to(rest[None, :, 1], x.shape).repeat(
        frames, 0), -s * x + c * z], -1)
    return rotated + root[:, None]


def with_facing_noise(features: np.ndarray, degrees: float, seed: int = 0) -> np.ndarray:
    """Add i.i.d. per-frame noise of `degrees` std to the facing angle (through dim 0)."""
    noise = np.radians(degrees) * np.random.default_rng(seed).normal(size=len(features))
    noise[0] = 0.0
    out = features.copy()
    out[:-1, 0] += (noise[1:] - noise[:-1]) / 2   # dim 0 carries half the yaw step
    return out


def test_facing_angle_is_twice_the_integrated_half_angle_channel():
    features = features_from_joints(walk_joints(90.0))
    yaw = np.abs(np.degrees(facing_yaw(features)))
    assert yaw[0] == 0.0
    # The official feature procedure smooths the facing, so the clip ends turn a bit less.
    assert 80.0 < yaw[-1] <= 90.5
    middle = np.diff(yaw)[40:-40]
    np.testing.assert_allclose(middle, 90.0 / (FPS * SECONDS), rtol=0.03)


def test_average_keeps_a_constant_turn_and_removes_noise():
    window = smoothing_window(FPS)
    assert window == 21 and smoothing_window(12.5) == 13
    ramp = np.linspace(0.0, 2.0, 161)
    np.testing.assert_allclose(smoothed(ramp, window), ramp, atol=1e-12)
    noisy = ramp + 0.05 * np.random.default_rng(0).normal(size=ramp.size)
    assert np.abs(smoothed(noisy, window) - ramp).std() < 0.3 * np.abs(noisy - ramp).std()
    with pytest.raises(ValueError, match="odd"):
        smoothed(ramp, 20)


def test_straight_walk_with_facing_noise_travels_far_more_raw_than_smoothed(one_thread):
    clean = features_from_joints(walk_joints(0.0))
    noisy = with_facing_noise(clean, degrees=3.0)
    c, n = clip_smoothness(clean), clip_smoothness(noisy)
    assert c.yaw_travel < 1.0 and c.jitter < 1.0
    assert n.yaw_travel > 300.0                       # ~160 steps of 3 * sqrt(2) degrees
    assert n.yaw_travel_1s < 0.25 * n.yaw_travel
    assert n.jitter > 200.0
    # Against a clean walk that really turns 90 degrees in the same time:
    turning = smoothness_scores([features_from_joints(walk_joints(90.0))])
    ratios = smoothness_ratios(smoothness_scores([noisy]), turning)
    assert ratios["yaw_travel_ratio"] > 3.0 and ratios["jerk_ratio"] > 5.0
    assert np.isnan(smoothness_ratios(turning, smoothness_scores([clean]))["yaw_travel_ratio"])


def test_turning_walk_travels_its_turn_raw_and_smoothed(one_thread):
    turning = features_from_joints(walk_joints(90.0))
    t = clip_smoothness(turning)
    assert 80.0 < t.yaw_travel_1s <= t.yaw_travel < 91.0 and t.jitter < 1.0
    noisy = clip_smoothness(with_facing_noise(turning, degrees=3.0))
    assert noisy.yaw_travel > 3 * t.yaw_travel
    assert abs(noisy.yaw_travel_1s - t.yaw_travel_1s) < 0.5 * t.yaw_travel_1s


def test_real_motion_travels_about_the_same_raw_and_smoothed():
    """Official clip 012314 (a real capture, 256 degrees of turning, one sharp turn): the
    average removes under 5% of its travel."""
    real = clip_smoothness(np.load(fixture_path("humanml3d_sample/new_joint_vecs/012314.npy")))
    assert real.yaw_travel > 200.0
    assert 0.0 <= real.jitter < 0.05 * real.yaw_travel


def test_fixture_corpus_has_little_jitter(fixture_corpus):
    """Over the corpus the average removes under 10% of the travel. (Single crops can lose
    more: each crop is processed on its own, and one that starts inside the clip's sharp turn
    gets a jump in its first frames from the official facing normalisation.)"""
    motions = [s.features for s in fixture_corpus.split("test")]
    real = smoothness_scores(motions)
    assert real["yaw_travel"] > 10.0 and 0.0 < real["jitter"] < 0.1 * real["yaw_travel"]
    shaky = smoothness_scores([with_facing_noise(m, 3.0, seed=i) for i, m in enumerate(motions)])
    assert shaky["jitter"] > 0.5 * shaky["yaw_travel"]


def test_jerk_of_polynomial_trajectories():
    t = np.arange(40) / FPS
    a = np.random.default_rng(0).normal(size=(22, 3))
    b = np.random.default_rng(1).normal(size=(22, 3))
    cubic = a[None] * t[:, None, None] ** 3 + b[None] * t[:, None, None] ** 2
    jerk = joint_jerk(cubic, FPS)
    assert jerk.shape == (37, 22)
    np.testing.assert_allclose(jerk, np.broadcast_to(6 * np.linalg.norm(a, axis=-1), jerk.shape),
                               rtol=1e-6)
    np.testing.assert_allclose(joint_jerk(2 * cubic, FPS), 2 * jerk, rtol=1e-9)
    np.testing.assert_allclose(joint_jerk(1000 * cubic, FPS, unit_scale=0.001), jerk, rtol=1e-9)
    quadratic = b[None] * t[:, None, None] ** 2
    assert joint_jerk(quadratic, FPS).max() < 1e-6
    with pytest.raises(ValueError, match="at least 4 frames"):
        joint_jerk(cubic[:3], FPS)


def test_code_change_rate_counts_changes_per_group_over_all_sequences():
    held = np.array([[3, 7], [3, 7], [3, 8], [3, 8]])   # group 1 changes once in 3 steps
    flicker = np.array([[1, 5], [2, 5], [1, 5]])        # group 0 changes at both steps
    rate = code_change_rate([held, flicker, np.array([[9, 9]])])  # one frame: no step to count
    np.testing.assert_allclose(rate, [2 / 5, 1 / 5])
    with pytest.raises(ValueError, match="two or more frames"):
        code_change_rate([np.array([[0, 0]])])


def test_jerk_from_features_of_a_steady_walk_is_near_zero():
    c = clip_smoothness(features_from_joints(walk_joints(0.0)))
    assert c.jerk < 0.5
    shaky = clip_smoothness(with_facing_noise(features_from_joints(walk_joints(0.0)), 3.0))
    assert shaky.jerk > 10.0


def test_protocol_reports_smoothness_against_real_motion(fixture_corpus, one_thread):
    torch.manual_seed(0)
    config = EvaluatorConfig(movement_hidden=16, movement_latent=16, text_hidden=16,
                             motion_hidden=16, embed_dim=16)
    evaluator = TextMotionEvaluator(config, WordVectors.glove_6b_50d(), fixture_corpus.mean,
                                    fixture_corpus.std,
                                    dataset_fingerprint=fixture_corpus.fingerprint).freeze()
    from mogeflow.eval.protocol import Reconstruction
    gens = {"identity": Reconstruction(lambda motions: motions),
            "shaky": Reconstruction(lambda motions: [with_facing_noise(m, 3.0, seed=i)
                                                     for i, m in enumerate(motions)])}
    result = evaluate(gens, fixture_corpus, repeats=2, evaluator=evaluator, mm_prompts=0,
                      progress=False)
    s = result.summary()
    assert "yaw_travel_ratio" not in s[REAL_ROW]
    assert s["identity"]["yaw_travel_ratio"].mean == pytest.approx(1.0)
    assert s["identity"]["jitter"].mean == pytest.approx(s[REAL_ROW]["jitter"].mean)
    assert s["shaky"]["yaw_travel_ratio"].mean > 2.0
    assert s["shaky"]["jerk_ratio"].mean > 1.5
    assert s["shaky"]["jitter"].mean > 10 * s[REAL_ROW]["jitter"].mean
    header = result.table().splitlines()[0]
    assert header.endswith("| yaw_travel_ratio | jitter | jerk_ratio |")
    assert result.protocol["smoothness"]["window_frames"] == 21
