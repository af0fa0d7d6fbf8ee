"""Converters on bad input: each bad clip is refused or skipped with a reason, never written.

Table-driven: every bad input goes through its public entry point and the test asserts the
error type and the key words of the message, or the warning and the skip record. The
converter tests mix good and bad clips in one folder, interrupt a write, and re-run into an
existing folder. Rigs the fixtures lack are made from them by `tests.data.make_rigs`.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch

from data_prep import bvh_folder, deepmimic, humanml3d_folder, smpl_joints
from data_prep.humanml3d_folder import (
    EXIT_NONE_CONVERTED,
    EXIT_SKIPPED,
    CaptionSpan,
    ConvertedClip,
    write_humanml3d_folder,
)
from mogeflow.configs import atomic_folder, check_output_folder
from mogeflow.data import DataWarning, load_dataset
from mogeflow.data.captions import read_captions
from mogeflow.data.folder import DatasetFolder
from mogeflow.data.statistics import feature_statistics
from mogeflow.motion.bvh import BVH, read_bvh, save_bvh
from mogeflow.motion.features import features_from_joints
from mogeflow.motion.rigs import BUILTIN_MAPPINGS, plain_joint_names
from mogeflow.motion.smpl_bvh import smpl_bvh_from_joints
from tests.conftest import FIXTURES, fixture_path
from tests.data.make_rigs import write_rigs

CAPTION = "a person walks forward.#a/DET person/NOUN walk/VERB forward/ADV#0.0#0.0\n"


@pytest.fixture(scope="module")
def joints():
    """(80, 22, 3) official HumanML3D joints of clip 012314 (metres, Y up, 20 fps)."""
    path = fixture_path("humanml3d_sample/new_joints/012314.npy")
    return np.load(path)[:80].astype(np.float64)


@pytest.fixture(scope="module")
def rigs(tmp_path_factory):
    fixture_path("mocap/bvh_edge_cases/Boxing_Toes.bvh")
    return write_rigs(tmp_path_factory.mktemp("rigs"), FIXTURES)


def _smpl_bvh(joints, **changes) -> BVH:
    bvh = smpl_bvh_from_joints(joints)
    for name, offset in changes.items():
        bvh.offsets[bvh.joint_index(name)] = offset
    return bvh


# ------------------------------------------------------------- bad clips in mixed folders


def _bvh_zero_thigh(d, joints):
    save_bvh(_smpl_bvh(joints, LeftLeg=(0.0, 0.0, 0.0)), d / "bad.bvh")


def _bvh_unknown_rig(d, joints):
    bvh = smpl_bvh_from_joints(joints)
    bvh.joint_names = [f"bone{i}" for i in range(bvh.num_joints)]
    save_bvh(bvh, d / "bad.bvh")


def _bvh_truncated(d, joints):
    save_bvh(smpl_bvh_from_joints(joints), d / "bad.bvh")
    text = (d / "bad.bvh").read_text().splitlines()
    (d / "bad.bvh").write_text("\n".join(text[:-10]) + "\n")


def _bvh_unreadable(d, joints):
    (d / "bad.bvh").mkdir()  # a folder named like a clip: reading it is an OSError


def _npy(d, name, array):
    np.save(d / name, array)


def _smpl_zeros(d, joints):
    _npy(d, "bad.npy", np.zeros((60, 22, 3)))


def _smpl_nan(d, joints):
    bad = joints.copy()
    bad[7, 3] = np.nan
    _npy(d, "bad.npy", bad)


def _smpl_centimetres(d, joints):
    _npy(d, "bad.npy", joints * 100)


def _smpl_shuffled(d, joints):
    _npy(d, "bad.npy", joints[:, np.random.default_rng(0).permutation(22)])


def _smpl_few_joints(d, joints):
    _npy(d, "bad.npy", joints[:, :19])


def _smpl_truncated_npz(d, joints):
    np.savez(d / "bad.npz", joints=joints, fps=20.0)
    (d / "bad.npz").write_bytes((d / "bad.npz").read_bytes()[:300])


def _dm_not_utf8(d, joints):
    (d / "bad.txt").write_bytes(b'{"Loop": "none", "Frames": [\xff\xfe]}')


def _dm_not_json(d, joints):
    (d / "bad.txt").write_text("Frames: 1 2 3")


def _dm_short_frame(d, joints):
    (d / "bad.txt").write_text(json.dumps({"Loop": "none", "Frames": [[0.1] * 44, [0.1] * 7]}))


BAD_CLIPS = [
    # (converter, writes the bad clip, key words of its skip reason)
    ("bvh", _bvh_zero_thigh, ["zero-length bone", "left_hip -> left_knee"]),
    ("bvh", _bvh_unknown_rig, ["no built-in joint mapping", "bone0", "Closest built-in"]),
    ("bvh", _bvh_truncated, ["truncated"]),
    ("bvh", _bvh_unreadable, ["Is a directory"]),
    ("smpl", _smpl_zeros, ["zero length", "--joint-order"]),
    ("smpl", _smpl_nan, ["NaN", "frames [7]"]),
    ("smpl", _smpl_centimetres, ["tall", "--unit"]),
    ("smpl", _smpl_shuffled, ["--joint-order", "--up", "--unit"]),
    ("smpl", _smpl_few_joints, ["19 joints", "needs >= 22"]),
    ("smpl", _smpl_truncated_npz, ["not a readable .npz array file"]),
    ("deepmimic", _dm_not_utf8, ["not UTF-8", "byte"]),
    ("deepmimic", _dm_not_json, ["not a DeepMimic JSON"]),
    ("deepmimic", _dm_short_frame, ["frame 1 has 7 values"]),
]


def _good_input(kind: str, d, joints) -> list[str]:
    """Write one good clip of the converter's kind into `d`; returns extra CLI arguments."""
    if kind == "bvh":
        save_bvh(smpl_bvh_from_joints(joints), d / "good.bvh")
        return []
    if kind == "smpl":
        np.save(d / "good.npy", joints)
        return ["--fps", "20"]
    walk = fixture_path("mocap/deepmimic/humanoid3d_walk.txt")
    (d / "humanoid3d_walk.txt").write_text(walk.read_text())
    return ["--urdf", str(walk.parent / "humanoid.urdf")]


MAINS = {"bvh": bvh_folder.main, "smpl": smpl_joints.main, "deepmimic": deepmimic.main}


@pytest.mark.parametrize("kind, write_bad, words", BAD_CLIPS,
                         ids=[f"{k}-{f.__name__.lstrip('_')}" for k, f, _ in BAD_CLIPS])
def test_a_bad_clip_is_skipped_named_and_recorded(tmp_path, joints, capsys, kind, write_bad,
                                                  words):
    in_dir, out = tmp_path / "in", tmp_path / "out"
    in_dir.mkdir()
    extra = _good_input(kind, in_dir, joints)
    write_bad(in_dir, joints)
    with pytest.warns(UserWarning) as caught:
        status = MAINS[kind]([str(in_dir), str(out), "--split", "train", *extra])
    assert status == 0
    warned = "\n".join(str(w.message) for w in caught)
    bad_file = next(str(p) for p in in_dir.iterdir() if p.stem == "bad")
    assert "skipped 1 of 2" in warned and bad_file in warned
    record = json.loads((out / "conversion.json").read_text())
    assert [s["file"] for s in record["skipped"]] == [bad_file]
    for word in words:
        assert word in record["skipped"][0]["reason"], record["skipped"][0]["reason"]
    (name,) = record["clips"]
    assert "bad" not in name
    features = np.load(out / "new_joint_vecs" / f"{name}.npy")
    mean, std = feature_statistics(features)
    assert np.isfinite(features).all()
    np.testing.assert_allclose(np.load(out / "Mean.npy"), mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.load(out / "Std.npy"), std, rtol=1e-5, atol=1e-6)
    summary = capsys.readouterr().out
    assert f"converted 1 clips into {out}, skipped 1" in summary


def test_summary_line_and_exit_status(tmp_path, joints, capsys):
    in_dir = tmp_path / "in"
    in_dir.mkdir()
    np.save(in_dir / "good.npy", joints)
    np.save(in_dir / "bad.npy", np.zeros((40, 22, 3)))
    args = [str(in_dir), "--fps", "20"]
    with pytest.warns(UserWarning, match="bad.npy"):
        assert smpl_joints.main([args[0], str(tmp_path / "a"), *args[1:]]) == 0
    assert "converted 1 clips" in capsys.readouterr().out
    with pytest.warns(UserWarning, match="bad.npy"):
        status = smpl_joints.main([args[0], str(tmp_path / "b"), *args[1:], "--strict"])
    assert status == EXIT_SKIPPED and not (tmp_path / "b").exists()
    assert "--strict: 1 clips were skipped" in capsys.readouterr().err
    (in_dir / "good.npy").unlink()
    with pytest.warns(UserWarning, match="bad.npy"):
        status = smpl_joints.main([args[0], str(tmp_path / "c"), *args[1:]])
    assert status == EXIT_NONE_CONVERTED and not (tmp_path / "c").exists()
    err = capsys.readouterr().err
    assert "converted 0 clips, skipped 1" in err and "zero length" in err


@pytest.mark.parametrize("bad_joints, words", [
    (lambda j: np.zeros_like(j), ["degenerate", "bone pelvis -> left_hip has zero length"]),
    (lambda j: np.concatenate([j[:, :4], j[:, 1:2], j[:, 5:]], axis=1),
     ["degenerate", "bone left_hip -> left_knee has zero length"]),
    (lambda j: j[:1], ["1 frames", "at least 2"]),
    (lambda j: np.where(np.arange(len(j))[:, None, None] == 3, np.inf, j), ["joints are NaN/inf",
                                                                            "[3]"]),
], ids=["all-zero", "zero-thigh", "one-frame", "inf-frame"])
def test_writer_never_writes_a_non_finite_clip(tmp_path, joints, bad_joints, words):
    clips = [ConvertedClip("good", joints, [CaptionSpan("a person walks.")], "good.npy"),
             ConvertedClip("bad", bad_joints(joints), [CaptionSpan("a person walks.")],
                           "bad.npy")]
    with pytest.warns(UserWarning, match="skipped 1 of 2 clips") as caught:
        written = write_humanml3d_folder(clips, tmp_path / "out", split="train")
    assert written.clips == ["good"] and not (tmp_path / "out/new_joint_vecs/bad.npy").exists()
    (skip,) = written.skipped
    assert skip["file"] == "bad.npy" and skip["clip"] == "bad"
    for word in words:
        assert word in skip["reason"] and word in str(caught[0].message)
    record = json.loads((tmp_path / "out" / "conversion.json").read_text())
    assert record["skipped"] == written.skipped
    for file in ("Mean.npy", "Std.npy"):
        assert np.isfinite(np.load(tmp_path / "out" / file)).all()
    np.testing.assert_allclose(np.load(tmp_path / "out" / "Mean.npy"),
                               feature_statistics(features_from_joints(joints))[0], atol=1e-5)


# ------------------------------------------------------------------------- atomic outputs


def _write(out, joints, **kw):
    clip = ConvertedClip("walk", joints, [CaptionSpan("a person walks.")], "walk.npy")
    return write_humanml3d_folder([clip], out, split="train", **kw)


def test_an_interrupted_write_leaves_the_destination_untouched(tmp_path, joints, monkeypatch):
    out = tmp_path / "out"
    _write(out, joints)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    calls = []
    real_save = np.save

    def failing_save(path, array, *args, **kwargs):
        calls.append(path)
        if len(calls) == 2:
            raise OSError("disk full")
        return real_save(path, array, *args, **kwargs)

    monkeypatch.setattr(humanml3d_folder.np, "save", failing_save)
    for target in (out, tmp_path / "fresh"):
        calls.clear()
        with pytest.raises(OSError, match="disk full"):
            _write(target, joints, overwrite=True)
    monkeypatch.undo()
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert not (tmp_path / "fresh").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporary left


def test_rerun_into_an_existing_folder_is_refused_unless_overwrite(tmp_path, joints, capsys):
    in_dir, out = tmp_path / "in", tmp_path / "out"
    in_dir.mkdir()
    save_bvh(smpl_bvh_from_joints(joints), in_dir / "walk.bvh")
    assert bvh_folder.main([str(in_dir), str(out)]) == 0
    (out / "new_joint_vecs" / "orphan.npy").write_bytes(b"left from another run")
    with pytest.raises(SystemExit) as exit_info:
        bvh_folder.main([str(in_dir), str(out)])
    assert exit_info.value.code == 2
    assert "not empty" in capsys.readouterr().err
    with pytest.raises(FileExistsError, match="--overwrite"):
        _write(out, joints)
    assert bvh_folder.main([str(in_dir), str(out), "--overwrite"]) == 0
    assert sorted(p.name for p in (out / "new_joint_vecs").iterdir()) == ["walk.npy"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "out"]


@pytest.mark.parametrize("make, words", [
    (lambda p: p.write_text("x"), ["not a folder"]),
    (lambda p: (p.mkdir(), (p / "f").write_text("x")), ["not empty", "--overwrite"]),
])
def test_output_folder_checks(tmp_path, make, words):
    path = tmp_path / "out"
    make(path)
    with pytest.raises(FileExistsError) as err:
        check_output_folder(path)
    for word in words:
        assert word in str(err.value)


def test_atomic_folder_replaces_the_whole_folder(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with atomic_folder(out, overwrite=True) as tmp:
        (tmp / "new.txt").write_text("new")
        assert (out / "old.txt").exists()  # the old folder stays until the new one is done
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_load_dataset_warns_when_the_folder_disagrees_with_conversion_json(tmp_path, joints):
    out = tmp_path / "out"
    clips = [ConvertedClip(n, joints[:60 + 5 * i], [CaptionSpan("a person walks.")], n)
             for i, n in enumerate(("a", "b", "c"))]
    write_humanml3d_folder(clips, out, split="train")
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataWarning)
        DatasetFolder(out)  # a folder as written: no warning
    np.save(out / "new_joint_vecs" / "b.npy", np.load(out / "new_joint_vecs" / "b.npy")[:30])
    np.save(out / "new_joint_vecs" / "orphan.npy", np.load(out / "new_joint_vecs" / "a.npy"))
    (out / "new_joint_vecs" / "c.npy").unlink()
    with pytest.warns(DataWarning, match="conversion.json disagrees") as caught:
        load_dataset(out, use_cache=False, progress=False)
    message = str(caught[0].message)
    assert "new_joint_vecs/b.npy: 30 frames, conversion.json says 64" in message
    assert "new_joint_vecs/orphan.npy: not listed in conversion.json" in message
    assert "new_joint_vecs/c.npy: listed in conversion.json, missing" in message


# ------------------------------------------------------------------------------- captions


def test_caption_spans_outside_the_clip_and_empty_files_are_reported(tmp_path, joints):
    out = tmp_path / "out"
    write_humanml3d_folder([ConvertedClip("a", joints[:60], [CaptionSpan("x walks.")], "a"),
                            ConvertedClip("b", joints[:60], [CaptionSpan("x walks.")], "b")],
                           out, split="train")
    (out / "texts" / "a.txt").write_text(CAPTION + "a person jumps.#a/DET person/NOUN "
                                         "jump/VERB#4.0#5.0\n")
    (out / "texts" / "b.txt").write_text("\n")
    with pytest.warns(DataWarning) as caught:
        ds = load_dataset(out, use_cache=False, progress=False)
        problems = {p.item: p.reason for p in ds.skipped("train")}
    assert problems["a.txt:2"] == ("caption span 4..5 s lies outside the clip (59 frames = "
                                   "2.95 s)")
    assert problems["b.txt"] == "caption file is empty"
    warned = "\n".join(str(w.message) for w in caught)
    assert "a.txt:2" in warned and "b.txt" in warned
    assert [c.text for c in ds.clips("train").captions[0]] == ["a person walks forward."]
    captions, found = read_captions(out / "texts" / "a.txt")  # without the clip: kept
    assert len(captions) == 2 and not found


def test_csv_rows_no_clip_uses_are_warned_and_recorded(tmp_path, joints):
    in_dir, out = tmp_path / "in", tmp_path / "out"
    in_dir.mkdir()
    np.save(in_dir / "walk.npy", joints)
    csv = tmp_path / "captions.csv"
    csv.write_text("name,caption,start,end\nwalk,a person walks.,0,0\n"
                   "wlak,a person walks fast.,0,0\nwalk,a person jumps.,5.0,6.0\n")
    with pytest.warns(UserWarning, match="2 caption rows are not used") as caught:
        assert smpl_joints.main([str(in_dir), str(out), "--fps", "20", "--captions",
                                 str(csv)]) == 0
    warned = str(caught[0].message)
    assert f"{csv}, row 3: names 'wlak', which is no converted file" in warned
    assert (f"{csv}, row 4: span 5..6 s lies outside clip 'walk' (80 frames = 4.00 s)"
            in warned)
    record = json.loads((out / "conversion.json").read_text())["caption_problems"]
    assert sorted(p["caption"] for p in record) == [f"{csv}, row 3", f"{csv}, row 4"]


# ------------------------------------------------------------------------------ real rigs


@pytest.mark.parametrize("rig, mapping", [
    ("biovision_19_toe_end_sites", "biovision (toes from End Sites)"),
    ("biovision_19_bare_ankles", "biovision (toes from derived toes)"),
    ("mixamo_55", "mixamo"),
    ("humanik_character1", "humanik"),
])
def test_real_rig_layouts_convert(rigs, joints, rig, mapping):
    result = bvh_folder.convert_bvh(rigs[rig])
    assert result.mapping == mapping
    if rig.startswith("biovision"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            full = bvh_folder.convert_bvh(fixture_path("mocap/bvh_edge_cases/Boxing_Toes.bvh"))
        reference = full.joints[:len(result.joints)]
        # An End Site at the removed toe joint's offset is the toe; a derived toe is a guess
        # from the shin (2 cm from the real toe on this rig).
        tolerance = 1e-4 if "end_sites" in rig else 0.03
        np.testing.assert_allclose(result.joints[:, [10, 11]], reference[:, [10, 11]],
                                   atol=tolerance)
        np.testing.assert_allclose(result.joints[:, :10], reference[:, :10], atol=1e-4)
    else:
        # HumanIK places spine2 between Spine1 and Spine2, a quarter of SMPL's spine1-spine3.
        error = np.abs(result.joints - joints).max(axis=(0, 2))
        assert np.delete(error, 6).max() < 1e-3 and error[6] < (0.02 if "humanik" in rig
                                                                 else 1e-3)


def test_namespace_prefixes_are_stripped():
    assert plain_joint_names(["mixamorig:Hips", "mixamorig:Spine"]) == \
        ["Hips", "Spine"]
    assert plain_joint_names(["Character1_Hips", "Character1_LeftUpLeg"]) == \
        ["Hips", "LeftUpLeg"]
    assert plain_joint_names(["rig|Hips", "Hips_end"]) == ["Hips", "Hips_end"]


def _mapping_file(tmp_path, **changes):
    joints = dict(BUILTIN_MAPPINGS["biovision"])
    joints.update(changes)
    path = tmp_path / "map.json"
    path.write_text(json.dumps({"joints": joints}))
    return path


def test_mapping_files_name_end_sites_and_derived_toes(tmp_path, rigs):
    path = _mapping_file(tmp_path, left_foot="LeftAnkle/End Site",
                         right_foot="RightAnkle/derived toe")
    result = bvh_folder.convert_bvh(rigs["biovision_19_toe_end_sites"],
                                    bvh_folder.load_mapping(path))
    auto = bvh_folder.convert_bvh(rigs["biovision_19_toe_end_sites"])
    np.testing.assert_allclose(result.joints[:, :11], auto.joints[:, :11], atol=1e-9)
    assert np.abs(result.joints[:, 11] - auto.joints[:, 11]).max() < 0.03


@pytest.mark.parametrize("changes, rig, error, words", [
    ({"left_foot": "LeftAnkle", "right_foot": "RightAnkle/derived toe"},
     "biovision_19_bare_ankles", ValueError,
     ["zero-length bone left_ankle -> left_foot", "'LeftAnkle/End Site'", "derived toe"]),
    ({"left_foot": "LeftAnkle/End Site", "right_foot": "RightAnkle/derived toe"},
     "biovision_19_bare_ankles", ValueError,
     ["End Site of 'LeftAnkle'", "has none"]),
    ({"head": "Neck/derived toe"}, None, ValueError, ["derived toe is only for left_foot"]),
    ({"left_foot": "LeftToes"}, "biovision_19_bare_ankles", ValueError,
     ["names joint 'LeftToes'", "its joints: ['Hips'"]),
    ({"left_foot": ["LeftAnkle"]}, None, ValueError, ["[name_a, name_b, weight]"]),
], ids=["foot-is-ankle", "no-end-site", "toe-not-a-foot", "missing-joint", "bad-value"])
def test_bad_mappings(tmp_path, rigs, changes, rig, error, words):
    path = _mapping_file(tmp_path, **changes)
    with pytest.raises(error) as err:
        bvh_folder.convert_bvh(rigs[rig], bvh_folder.load_mapping(path)) if rig else \
            bvh_folder.load_mapping(path)
    for word in words:
        assert word in str(err.value), str(err.value)


def test_mapping_failure_lists_the_joints_and_the_closest_mapping(rigs):
    bvh = read_bvh(rigs["mixamo_55"])
    bvh.joint_names = [n.replace("LeftForeArm", "LeftElbowJoint") for n in bvh.joint_names]
    bvh.joint_names = [n.replace("LeftToeBase", "LToe") for n in bvh.joint_names]
    with pytest.raises(ValueError) as err:
        bvh_folder.detect_mapping(bvh, "rig.bvh")
    message = str(err.value)
    assert "rig.bvh: no built-in joint mapping fits" in message
    assert "'mixamorig:LeftElbowJoint'" in message  # the file's own joint names
    assert "Closest built-in mapping: 'mixamo', which lacks ['LeftForeArm', 'LeftToeBase']" \
        in message


def test_help_documents_the_mapping_format(capsys):
    with pytest.raises(SystemExit):
        bvh_folder.main(["--help"])
    text = capsys.readouterr().out
    for words in ('{"joints": {"pelvis": "Hips"', '"LeftAnkle/End Site"', "derived toe",
                  '"unit": "cm"', "mixamorig:Hips -> Hips", "cmu, humanik, mixamo, smpl"):
        assert words in text


def test_save_bvh_writes_motion_in_hierarchy_order(tmp_path, rigs):
    # Joints appended after the whole tree (Mixamo's fingers) are written depth-first;
    # their motion columns must follow them.
    bvh = read_bvh(rigs["mixamo_55"])
    again = read_bvh(save_bvh(bvh, tmp_path / "again.bvh"))
    np.testing.assert_allclose(again.global_positions(), bvh.global_positions(), atol=1e-5)


# ----------------------------------------------------------------------------- smpl_joints


def _reference(in_dir, out, args):
    assert smpl_joints.main([str(in_dir), str(out), "--split", "train", *args]) == 0
    return np.load(out / "new_joint_vecs" / f"{next(in_dir.iterdir()).stem}.npy")


def test_smpl_joint_orders_keys_and_torch_files(tmp_path, joints):
    expected = features_from_joints(joints)
    cases = {}
    smplh = np.concatenate([joints, np.full((len(joints), 30, 3), 0.5)], axis=1)
    cases["order-smplh52"] = ("clip.npy", smplh, ["--joint-order", "smplh52"])
    perm = np.random.default_rng(1).permutation(22)
    order = tmp_path / "order.json"
    order.write_text(json.dumps(np.argsort(perm).tolist()))
    cases["order-file"] = ("clip.npy", joints[:, perm], ["--joint-order", str(order)])
    cases["pt-dict-key"] = ("clip.pt", {"poses": torch.tensor(smplh), "fps": 20.0},
                            ["--key", "poses", "--joint-order", "smplh52"])
    cases["pth-flat-slice"] = ("clip.pth", torch.tensor(smplh.reshape(len(joints), -1)),
                               ["--key", "[0:66]"])
    cases["npz-entry-slice"] = ("clip.npz", {"body": smplh}, ["--key", "body[0:22]"])
    cases["centimetres"] = ("clip.npy", joints * 100, ["--unit", "cm"])
    for name, (file, data, args) in cases.items():
        in_dir = tmp_path / name
        in_dir.mkdir()
        if file.endswith(".npy"):
            np.save(in_dir / file, data)
        elif file.endswith(".npz"):
            np.savez(in_dir / file, **data)
        else:
            torch.save(data, in_dir / file)
        fps = [] if file.endswith(".pt") else ["--fps", "20"]
        got = _reference(in_dir, tmp_path / f"{name}-out", args + fps)
        np.testing.assert_allclose(got, expected, atol=2e-3, err_msg=name)


@pytest.mark.parametrize("call, words", [
    (lambda d: smpl_joints.joint_indices("smplh52", 24, "x.npy"), ["24 joints", "needs 52"]),
    (lambda d: smpl_joints.joint_indices(str(d / "missing.json"), 24, "x.npy"),
     ["not one of", "smplh52"]),
    (lambda d: smpl_joints.parse_key("joints[0:22"), ["--key must be ENTRY"]),
    (lambda d: smpl_joints.load_joint_file(_saved(d, "x.npz", joints=np.zeros((5, 22, 3))),
                                           20, key="poses"), ["no entry 'poses'", "joints"]),
    (lambda d: smpl_joints.load_joint_file(_saved(d, "x.pt", "not a tensor file"), 20),
     ["not a tensor file", "weights_only"]),
    (lambda d: smpl_joints.load_joint_file(_saved(d, "x.npy", np.zeros((5, 22, 3))), 20,
                                           key="joints"), ["holds one array"]),
    (lambda d: smpl_joints.load_joint_file(_saved(d, "x.npy", np.zeros((5, 22, 2))), 20),
     ["(T, J, 3)"]),
], ids=["count", "order-file", "key-syntax", "npz-entry", "pt-garbage", "npy-entry", "shape"])
def test_bad_joint_files(tmp_path, call, words):
    with pytest.raises(ValueError) as err:
        call(tmp_path)
    for word in words:
        assert word in str(err.value), str(err.value)


def _saved(d, name, data=None, **arrays):
    path = d / name
    if name.endswith(".npz"):
        np.savez(path, **arrays)
    elif name.endswith(".npy"):
        np.save(path, data)
    else:
        path.write_text(data)
    return path


def test_plausibility_refuses_a_floating_short_body(joints):
    # The joints 0..21 of a capture in another order: pelvis and spine stay, legs come from
    # the arms; the body is short and its "feet" never reach the floor.
    wrong = joints.copy()
    wrong[:, [4, 5, 7, 8, 10, 11]] = joints[:, [16, 17, 18, 19, 20, 21]]
    with pytest.raises(ValueError, match="--joint-order") as err:
        smpl_joints.check_plausible(wrong, "capture.npy")
    assert "capture.npy" in str(err.value)
    smpl_joints.check_plausible(joints, "012314.npy")


def test_overwrite_never_replaces_the_inputs(tmp_path, joints, capsys):
    in_dir = tmp_path / "in"
    in_dir.mkdir()
    np.save(in_dir / "walk.npy", joints)
    for out in (in_dir, tmp_path):
        with pytest.raises(SystemExit):
            smpl_joints.main([str(in_dir), str(out), "--fps", "20", "--overwrite"])
        assert "writing it would replace" in capsys.readouterr().err
    assert (in_dir / "walk.npy").exists()
