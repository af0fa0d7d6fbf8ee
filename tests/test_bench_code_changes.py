"""bench/code_changes.py: the jerk it reads at a latent boundary is the one centred there."""

import sys
from pathlib import Path

import numpy as np
from conftest import fixture_path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.code_changes import boundary_jerk, pooled_interval  # noqa: E402
from mogeflow.eval.smoothness import frame_jerk  # noqa: E402
from mogeflow.motion import features_from_joints  # noqa: E402
from mogeflow.motion.features import joints_from_features  # noqa: E402
from mogeflow.motion.skeleton import get_skeleton  # noqa: E402


def test_a_jump_at_a_latent_boundary_is_read_there_and_counted_with_its_changes():
    skeleton = get_skeleton("humanml3d")
    real = np.load(fixture_path("humanml3d_sample/new_joint_vecs/012314.npy"))[:80]
    joints = joints_from_features(real, skeleton)
    joints[40:] += np.array([0.0, 0.0, 0.3])  # the whole body steps 30 cm between frames 39 and 40
    features = features_from_joints(joints, skeleton)
    codes = np.zeros((len(features) // 4, 6), np.int64)
    codes[10:, :2] = 1                          # two groups change at boundary 10 (frame 40)
    changes, jerk = boundary_jerk(frame_jerk(features, skeleton), codes, 4)
    assert changes.tolist() == [0] * 9 + [2] + [0] * (len(changes) - 10)
    assert np.argmax(jerk) == 9
    assert jerk[9] > 10 * np.median(jerk)


def test_pooled_interval_is_the_pooled_ratio_and_a_paired_reference_cancels():
    rng = np.random.default_rng(0)
    num, den = rng.uniform(1, 5, 200), rng.uniform(1, 2, 200)
    value, half = pooled_interval(num, den)
    assert value == num.sum() / den.sum()
    assert 0 < half < 0.1 * value
    same, none = pooled_interval(num, den, reference=(num, den))
    assert same == 1.0 and none == 0.0
    double, _ = pooled_interval(2 * num, den, reference=(num, den))
    np.testing.assert_allclose(double, 2.0)


def test_too_few_samples_stop_before_any_loading(monkeypatch):
    import pytest

    import mogeflow.data
    from bench.code_changes import main

    def no_loading(*args, **kwargs):
        raise AssertionError("the corpus was loaded before the arguments were checked")

    monkeypatch.setattr(mogeflow.data, "load_dataset", no_loading)
    with pytest.raises(SystemExit, match="--samples must be at least 2, got 1"):
        main(["--tokenizer", "t", "--flow", "f", "--masked", "m", "--samples", "1"])
