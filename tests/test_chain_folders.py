"""The notebook chain and its library calls on a user's plain HumanML3D and KIT-ML folders.

The folders (tests/chain_folders.py) are the built-in tiny corpus without its extras (no
attributes/, manifest.json or real subset), the HumanML3D one with the official clip 012314.
The chain tests run last (marker `notebooks`); the library tests before them.
"""

from __future__ import annotations

import json
import math
from dataclasses import astuple, replace
from pathlib import Path

import nbformat
import numpy as np
import pytest
from chain_folders import OFFICIAL_CLIP, write_humanml3d_folder, write_kit_folder
from conftest import fixture_path

from mogeflow.data import load_dataset
from mogeflow.eval.attributes import attribute_accuracy, dataset_attribute_report
from mogeflow.motion.physics import foot_skating, ground_penetration
from mogeflow.pipeline_runner import NOTEBOOKS, PRESETS, run_chain
from mogeflow.tokenizer.config import train_preset

NO_CHECKS = "attribute checks are not available for"


@pytest.fixture(scope="module")
def humanml3d_folder(builtin_tiny, tmp_path_factory):
    fixtures = fixture_path(f"humanml3d_sample/new_joint_vecs/{OFFICIAL_CLIP}.npy").parents[1]
    return write_humanml3d_folder(tmp_path_factory.mktemp("user") / "HumanML3D", builtin_tiny,
                                  fixtures)


@pytest.fixture(scope="module")
def kit_folder(builtin_tiny, tmp_path_factory):
    return write_kit_folder(tmp_path_factory.mktemp("user") / "KIT-ML", builtin_tiny)


def test_the_folders_have_the_plain_layout_and_none_of_the_extras(humanml3d_folder, kit_folder):
    for folder in (humanml3d_folder, kit_folder):
        assert {p.name for p in folder.iterdir()} == {
            "new_joint_vecs", "new_joints", "texts", "Mean.npy", "Std.npy", "train.txt",
            "val.txt", "test.txt", "train_val.txt", "all.txt"}
    ds = load_dataset(humanml3d_folder, progress=False)
    assert ds.splits == ["train", "val", "test"] and ds.real_names == []
    official = [s for s in ds.split("test") if s.clip == OFFICIAL_CLIP]
    assert [s.length for s in official] == [170]
    assert official[0].texts[0] == "a person walks forward and then stops."
    kit = load_dataset(kit_folder, progress=False)
    assert (kit.skeleton.name, kit.feature_dim, kit.skeleton.num_joints) == ("kit", 251, 21)
    assert np.load(kit_folder / "new_joints" / "000000.npy").shape[1:] == (21, 3)


def test_attribute_report_without_ground_truth_measures_physics_of_every_clip(humanml3d_folder):
    ds = load_dataset(humanml3d_folder, progress=False)
    report = dataset_attribute_report(ds, "test")
    whole = [s.clip for s in ds.split("test") if s.start == 0 and s.name == s.clip]
    assert report.checks == [] and report.unchecked == whole and OFFICIAL_CLIP in whole
    assert report.note.startswith(f"{NO_CHECKS} HumanML3D: no clip of its 'test' split")
    assert report.table() == report.note and "\n" not in report.note
    assert report.headline().startswith("no attribute checks; physics: foot_skating_m_per_frame")
    # real motion stands on the floor and barely slides while a foot is planted
    assert 0.0 <= report.physics["foot_skating_m_per_frame"] < 0.01
    assert -0.02 < report.physics["ground_penetration_min_m"] <= 0.01
    assert json.loads(json.dumps(report.to_dict()))["overall"] is None


def test_attribute_accuracy_without_ground_truth_generates_nothing(humanml3d_folder):
    def refuse(captions, lengths, seed):
        raise AssertionError("attribute_accuracy generated motions it could not check")

    ds = load_dataset(humanml3d_folder, progress=False)
    acc = attribute_accuracy(ds, "test", refuse)
    assert acc["checks"] == 0 and math.isnan(acc["mean"]) and math.isnan(acc["half_width"])


def test_builtin_report_still_checks_its_synthetic_clips(builtin_tiny):
    report = dataset_attribute_report(builtin_tiny, "test")
    assert report.note is None and len(report.checks) > 100 and report.overall > 0.9
    assert report.headline().startswith(f"overall {report.overall:.3f} over "
                                        f"{len(report.checks)} checks; physics: ")
    assert report.table().endswith(f"| **overall** | {report.overall:.3f} | "
                                   f"{len(report.checks)} |")
    assert not set(report.unchecked) & set(builtin_tiny.real_names)


def test_kit_physics_are_in_metres(kit_folder):
    ds = load_dataset(kit_folder, progress=False)
    report = dataset_attribute_report(ds, "test")
    assert report.note.startswith(f"{NO_CHECKS} KIT-ML")
    # millimetre joints read as metres would give slides and depths 1000 times larger
    assert 0.0 < report.physics["foot_skating_m_per_frame"] < 0.05
    assert abs(report.physics["ground_penetration_min_m"]) < 0.05
    joints = np.load(kit_folder / "new_joints" / "000001.npy").astype(np.float64)
    metres = replace(ds.skeleton, unit_scale=1.0,
                     contact_threshold=ds.skeleton.contact_threshold * 1e-6)
    assert astuple(foot_skating(joints, "kit", max_height=0.05)) == pytest.approx(
        astuple(foot_skating(joints / 1000.0, metres, max_height=0.05)))
    assert astuple(ground_penetration(joints, "kit")) == pytest.approx(
        astuple(ground_penetration(joints / 1000.0, metres)))


def test_tokenizer_preset_takes_the_dataset_skeleton():
    config = train_preset("tiny", skeleton="kit")
    assert (config.tokenizer.skeleton, config.tokenizer.feature_dim) == ("kit", 251)
    assert train_preset("tiny").tokenizer.feature_dim == 263


def _errors(executed: str) -> list:
    nb = nbformat.read(executed, as_version=4)
    return [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
            if o.get("output_type") == "error"]


def _texts(executed: str) -> str:
    nb = nbformat.read(executed, as_version=4)
    parts = []
    for cell in nb.cells:
        for o in cell.get("outputs", []):
            parts.append(o.get("text", "") + o.get("data", {}).get("text/markdown", ""))
    return "\n".join(parts)


@pytest.mark.notebooks
def test_tiny_chain_runs_on_a_plain_humanml3d_folder(humanml3d_folder, tmp_path):
    result = run_chain("tiny", tmp_path / "run", dataset=str(humanml3d_folder), progress=False,
                       log=lambda _: None)
    assert result.ok and [n.name for n in result.notebooks] == list(NOTEBOOKS)
    for run in result.notebooks:
        assert not _errors(run.executed), run.name
    data = json.loads((tmp_path / "run" / "00_data" / "data.json").read_text())
    assert data["splits"]["test"]["clips"] == 45  # 44 built-in clips and 012314
    evaluation = _texts(result.notebooks[NOTEBOOKS.index("06_evaluation")].executed)
    assert evaluation.count(NO_CHECKS) == 1  # one line, not one per row
    rows = json.loads((tmp_path / "run" / "06_evaluation" / "attributes.json").read_text())
    assert set(rows) == {"real motion", "MoGeFlow", "tokenizer reconstruction"}
    for row in rows.values():
        assert row["overall"] is None and OFFICIAL_CLIP in row["unchecked_clips"]
        assert all(math.isfinite(v) for v in row["physics"].values())
    quality = json.loads((tmp_path / "run" / "07_ablations" / "quality.json").read_text())
    notes = quality["splits"]["test"]["notes"]
    assert sum(NO_CHECKS in n for n in notes) == 1 and "real" not in quality["splits"]
    assert sum("has no real subset" in n for n in notes) == 1


@pytest.mark.notebooks
def test_tiny_chain_runs_on_a_kit_ml_folder(kit_folder, tmp_path):
    result = run_chain(PRESETS["tiny"], tmp_path / "run", dataset=str(kit_folder),
                       progress=False, log=lambda _: None)
    assert result.ok and [n.name for n in result.notebooks] == list(NOTEBOOKS)
    for run in result.notebooks:
        assert not _errors(run.executed), run.name
    tokenizer = json.loads(Path(tmp_path / "run" / "01_tokenizer_freezing" / "tokenizer" /
                                "config.json").read_text())["config"]
    assert (tokenizer["skeleton"], tokenizer["feature_dim"]) == ("kit", 251)
    sample = np.load(tmp_path / "run" / "04_sampling" / "sample_00.npz")
    assert sample["joints"].shape[1:] == (21, 3)
    exports = sorted(p.name for p in (tmp_path / "run" / "05_skeleton_visualization").glob(
        "generated.*"))
    assert exports == ["generated.mp4", "generated.npy"]
    # KIT-ML keeps clips from 24 frames (12.5 fps): the prior predicts and generates them
    prior = json.loads((tmp_path / "run" / "03_flow_training" / "prior" / "config.json"
                        ).read_text())
    assert prior["min_frames"] == 24
    shortest = min(len(np.load(f)) for f in (kit_folder / "new_joint_vecs").glob("*.npy"))
    assert shortest < 40
