"""The foot-contact clean-up (`mogeflow.motion.foot_lock`) on a real HumanML3D clip whose root
is made to drift, so its planted feet slide."""

import numpy as np
import pytest
from conftest import fixture_path

from mogeflow.motion.features import FeatureSlices, joints_from_features
from mogeflow.motion.foot_lock import lock_planted_feet
from mogeflow.motion.physics import foot_skating
from mogeflow.motion.skeleton import HUMANML3D

FEET = [*HUMANML3D.left_foot, *HUMANML3D.right_foot]


@pytest.fixture(scope="module")
def drifting():
    features = np.load(fixture_path("humanml3d_sample/new_joint_vecs/012314.npy"))
    out = features.copy()
    out[:, 1:3] += [0.01, 0.005]  # metres per frame in the heading frame: feet slide
    return features, out


def _joints(features):
    return joints_from_features(features.astype(np.float64))


def test_a_single_planted_foot_stays_where_it_is(drifting):
    _, features = drifting
    steps = np.ones(len(features) - 1, dtype=bool)
    locked = lock_planted_feet(features, steps)
    before, after = _joints(features), _joints(locked)
    planted = (features[:-1, 259:263] > 0.5) & (before[:-1, FEET, 1] <= 0.05)
    single = planted.sum(1) == 1
    assert single.sum() > 10
    slide = np.linalg.norm(np.diff(after[:, FEET], axis=0)[..., [0, 2]], axis=-1)
    assert slide[single][planted[single]].max() < 1e-5
    # the protocol's skating falls below the undrifted clip's own
    skate = [foot_skating(j, max_height=0.05).mean_slide for j in
             (_joints(drifting[0]), before, after)]
    assert skate[2] < skate[0] < skate[1]
    # the pose and the contact flags are untouched; only the root moves (horizontally)
    s = FeatureSlices.for_skeleton(HUMANML3D)
    for part in (s.ric, s.rotations, s.contacts, slice(0, 1), slice(3, 4)):
        np.testing.assert_array_equal(locked[:, part], features[:, part])
    np.testing.assert_allclose(after[..., 1], before[..., 1], atol=1e-6)


def test_only_the_given_steps_change(drifting):
    _, features = drifting
    steps = np.zeros(len(features), dtype=bool)
    steps[60:100] = True
    locked = lock_planted_feet(features, steps)
    changed = np.flatnonzero((locked != features).any(1))
    assert changed.size and changed.min() >= 60 and changed.max() < 100
    # the local velocity dims follow the root: all joints shift by the same world offset
    s = FeatureSlices.for_skeleton(HUMANML3D)
    shift = (locked[:, s.velocities] - features[:, s.velocities]).reshape(len(features), -1, 3)
    np.testing.assert_allclose(shift, np.broadcast_to(shift[:, :1], shift.shape), atol=1e-6)
    np.testing.assert_array_equal(lock_planted_feet(features, np.zeros(len(features), bool)),
                                  features)


@pytest.mark.parametrize("features, steps, match", [
    (np.zeros((10, 12), np.float32), np.ones(9, bool), r"features must be \(T >= 2, 263\)"),
    (np.zeros((10, 263), np.float32), np.ones(5, bool), r"steps must be \(9,\) or \(10,\)"),
])
def test_bad_inputs_are_named(features, steps, match):
    with pytest.raises(ValueError, match=match):
        lock_planted_feet(features, steps)
