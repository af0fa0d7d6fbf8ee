"""Joint-group discovery, hand-given and paper partitions, plots."""

from __future__ import annotations

import json

import numpy as np
import pytest
from tokenizer_data import real_clips

from mogeflow.motion.skeleton import HUMANML3D
from mogeflow.tokenizer.partition import (
    Partition,
    discover_partition,
    joint_dims,
    lagged_similarity,
    limb_chains,
    paper_partition,
    resolve_partition,
)
from mogeflow.tokenizer.plots import save_partition_plots


@pytest.fixture(scope="module")
def clips():
    return real_clips()


def test_discovery_is_deterministic_and_valid(clips):
    a = discover_partition(clips, seed=3)
    b = discover_partition(list(clips), seed=3)
    assert a.to_dict() == b.to_dict()
    assert a.num_groups == 6 and a.method == "data"
    dims = sorted(d for g in a.dims for d in g)
    assert dims == list(range(HUMANML3D.feature_dim)), "dims must be disjoint and complete"
    sim = np.asarray(a.similarity)
    assert sim.shape == (22, 22) and np.allclose(sim, sim.T) and np.allclose(np.diag(sim), 1)


@pytest.mark.parametrize("p", [2, 4, 6, 9])
def test_exactly_p_groups_with_whole_limbs(clips, p):
    part = discover_partition(clips, num_groups=p)
    assert part.num_groups == p
    labels = part.group_of_joint()
    for limb in limb_chains("humanml3d"):
        assert len(set(labels[limb])) == 1, f"limb {limb} split across groups"


def test_foot_contacts_go_with_the_feet():
    sl = 259
    assert sl in joint_dims([7]) and sl + 1 in joint_dims([10])
    assert sl + 2 in joint_dims([8]) and sl + 3 in joint_dims([11])
    assert joint_dims([0]) == [0, 1, 2, 3, 193, 194, 195]


def test_overlap_adds_parent_dims(clips):
    plain = discover_partition(clips)
    over = discover_partition(clips, overlap=True)
    assert plain.joints == over.joints
    for g, joints in enumerate(over.joints):
        parents = {HUMANML3D.parents[j] for j in joints} - set(joints) - {-1}
        assert set(over.dims[g]) == set(plain.dims[g]) | set(joint_dims(sorted(parents)))
    assert sum(len(d) for d in over.dims) > HUMANML3D.feature_dim


def test_lagged_similarity_finds_shifted_copy():
    rng = np.random.default_rng(0)
    x = rng.standard_normal(300)
    series = np.stack([x, np.roll(x, 3), rng.standard_normal(300)], axis=1)
    sim = lagged_similarity([series], max_lag=4)
    assert sim[0, 1] > 0.95 and sim[0, 2] < 0.3
    assert lagged_similarity([series], max_lag=2)[0, 1] < 0.3


def test_paper_partition_groups():
    part = paper_partition()
    assert part.names == ["root+spine1", "spine2+collars+arms", "right_leg", "spine3+neck",
                          "left_leg", "head"]
    assert part.joints[2] == [2, 5, 8, 11]
    part.validate()
    with pytest.raises(ValueError, match="defined for humanml3d"):
        paper_partition("kit")


def test_hand_partition_json(tmp_path):
    spec = {"skeleton": "humanml3d",
            "joints": [["pelvis", "spine1", "spine2", "spine3", "neck", "head"],
                       [1, 4, 7, 10], [2, 5, 8, 11], [13, 16, 18, 20], [14, 17, 19, 21]]}
    path = tmp_path / "hand.json"
    path.write_text(json.dumps(spec))
    part = resolve_partition(path)
    assert part.names[1] == "left_leg" and part.joints[0] == [0, 3, 6, 9, 12, 15]
    saved = part.save(tmp_path / "out")
    assert Partition.load(saved).to_dict() == part.to_dict()
    spec["joints"][1] = [1, 4, 7, 10, 2]
    path.write_text(json.dumps(spec))
    with pytest.raises(ValueError, match=r"duplicated \[2\]"):
        resolve_partition(path)
    with pytest.raises(ValueError, match="unknown partition"):
        resolve_partition("nonsense")


def test_plots_written(clips, tmp_path):
    paths = save_partition_plots(discover_partition(clips), tmp_path)
    assert {p.name for p in paths} == {"partition_skeleton.png", "partition_similarity.png"}
    assert all(p.stat().st_size > 1000 for p in paths)
