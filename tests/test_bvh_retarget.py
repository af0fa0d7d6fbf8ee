"""BVH export onto a user's rig: a real clip written onto character templates whose bone
lengths, rest pose, up axis, units, naming and channel order differ from the motion's, then
read back through the BVH importer with the same mapping."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from bvhio_reference import worst_position_error

from data_prep.bvh_folder import convert_bvh
from mogeflow import cli
from mogeflow.motion import Motion
from mogeflow.motion.bvh import BVH, read_bvh, save_bvh
from mogeflow.motion.bvh_retarget import retarget_to_rig
from mogeflow.motion.features import joints_from_features
from mogeflow.motion.rigs import BUILTIN_MAPPINGS, detect_mapping, mapping_from_dict
from mogeflow.motion.rotations import quat_to_axis_angle
from tests.conftest import FIXTURES, fixture_path
from tests.data.make_rigs import split_joint, write_templates

LEGS = ((1, 4), (4, 7), (2, 5), (5, 8))
FEET = [7, 8, 10, 11]
LIMBS = {(1, 4), (4, 7), (2, 5), (5, 8), (16, 18), (18, 20), (17, 19), (19, 21)}


@pytest.fixture(scope="module")
def templates(tmp_path_factory) -> dict[str, Path]:
    fixture_path("momask_example/smpl_template.bvh")
    made = write_templates(tmp_path_factory.mktemp("templates"), FIXTURES)
    return {**made, "smpl_momask": fixture_path("momask_example/smpl_template.bvh")}


@pytest.fixture(scope="module")
def walk() -> np.ndarray:
    return np.load(fixture_path("humanml3d_sample/new_joints/012314.npy")).astype(np.float64)


def _leg(points: np.ndarray) -> float:
    return float(sum(np.linalg.norm(points[:, b] - points[:, a], axis=-1).mean()
                     for a, b in LEGS) / 2)


def _angles(a: np.ndarray, b: np.ndarray, bones) -> np.ndarray:
    """(B, T) degrees between the bones of two (T, 22, 3) motions."""
    out = []
    for i, j in bones:
        u, v = a[:, j] - a[:, i], b[:, j] - b[:, i]
        cos = np.sum(u * v, -1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.array(out)


def _read_back(path: Path, template: Path) -> np.ndarray:
    """(T, 22, 3) in template units, Y up, by the importer with the template's own mapping."""
    return convert_bvh(path, detect_mapping(read_bvh(template)), unit=1.0).joints


@pytest.mark.parametrize("name", ["mixamo_apose_cm", "humanik_zup", "smpl_momask"])
def test_round_trip_keeps_bone_directions_feet_and_the_scaled_root(templates, walk, tmp_path,
                                                                     name):
    path = Motion(joints=walk, fps=20.0).to_bvh(tmp_path / "walk.bvh", rig=templates[name])
    back = _read_back(path, templates[name])
    assert back.shape == walk.shape
    bones = retarget_to_rig(walk, templates[name]).bones
    assert LIMBS <= set(bones)  # every limb bone is measured, not only the easy ones
    error = _angles(walk, back, bones)
    assert np.median(error) < 2.0 and error.max() < 10.0, (np.median(error), error.max())
    # Feet: the lowest foot point touches the floor and follows the motion's, in leg lengths.
    leg, motion_leg = _leg(back), _leg(walk)
    rig_low = back[:, FEET, 1].min(axis=1) / leg
    motion_low = walk[:, FEET, 1].min(axis=1) / motion_leg
    assert abs(rig_low.min()) < 1e-4
    assert np.abs(rig_low - (motion_low - motion_low.min())).max() < 0.04
    # The root trajectory is the motion's, scaled by the leg ratio (in template units).
    travel = back[:, 0, [0, 2]] - back[0, 0, [0, 2]]
    expected = (walk[:, 0, [0, 2]] - walk[0, 0, [0, 2]]) * leg / motion_leg
    assert np.linalg.norm(expected, axis=-1).max() > 2 * leg  # the clip really travels
    assert np.abs(travel - expected).max() < 1e-4 * leg


def test_generated_motion_round_trips_within_the_same_bounds(templates, tmp_path):
    features = np.load(fixture_path("momask_example/000612.npy"))
    joints = joints_from_features(features)
    for name in ("mixamo_apose_cm", "humanik_zup"):
        result = retarget_to_rig(joints, templates[name])
        back = _read_back(save_bvh(result.bvh, tmp_path / f"{name}.bvh"), templates[name])
        error = _angles(joints, back, result.bones)
        assert np.median(error) < 2.0 and error.max() < 10.0, (name, error.max())


def test_the_template_hierarchy_offsets_and_channels_are_kept(templates, walk, tmp_path):
    for name in ("mixamo_apose_cm", "humanik_zup"):
        template = read_bvh(templates[name])
        written = read_bvh(Motion(joints=walk, fps=30.0).to_bvh(tmp_path / f"{name}.bvh",
                                                                rig=templates[name]))
        assert written.joint_names == template.joint_names
        np.testing.assert_array_equal(written.parents, template.parents)
        assert written.channels == template.channels
        np.testing.assert_allclose(written.offsets, template.offsets, atol=1e-6)
        np.testing.assert_allclose(written.end_site_offsets, template.end_site_offsets,
                                   atol=1e-6)
        assert written.num_frames == len(walk) and written.fps == pytest.approx(30.0)
    humanik = read_bvh(templates["humanik_zup"])
    assert humanik.channels[1] == ("xposition", "yposition", "zposition", "yrotation",
                                   "zrotation", "xrotation")


def test_unmapped_joints_keep_their_rest_rotation(templates, walk):
    bvh = retarget_to_rig(walk, templates["mixamo_apose_cm"]).bvh
    local = bvh.local_rotations()
    fingers = [j for j, n in enumerate(bvh.joint_names) if "HandIndex" in n or "Top_End" in n]
    assert len(fingers) == 7
    np.testing.assert_allclose(np.abs(local[:, fingers, 0]), 1.0, atol=1e-12)


def _unmapped_chain_rig(template: Path, tmp_path: Path) -> tuple[Path, dict]:
    """The Mixamo template with an extra spine joint (Spine1b, halfway from Spine1 to Spine2)
    and its clavicles (LeftShoulder, RightShoulder) left out of the mapping, the collars
    being the clavicles' midpoints as on CMU rigs: two unmapped joints between mapped ones."""
    rig = split_joint(read_bvh(template), "mixamorig:Spine2", "mixamorig:Spine1b")
    joints = dict(BUILTIN_MAPPINGS["mixamo"], left_collar=["LeftShoulder", "LeftArm", 0.5],
                  right_collar=["RightShoulder", "RightArm", 0.5])
    return save_bvh(rig, tmp_path / "unmapped_chain.bvh"), {"joints": joints}


@pytest.mark.parametrize("name", ["unmapped_chain", "cmu_cgspeed"])
def test_unmapped_joints_between_mapped_ones_turn_so_the_next_mapped_joint_follows(
        templates, walk, tmp_path, name):
    """Clavicles and extra spine joints the mapping does not name: the shoulders follow the
    motion's instead of moving rigidly with the chest (the CMU rig's shoulder line was 11.0
    degrees off on this clip), and the feet stay on the floor."""
    if name == "cmu_cgspeed":
        rig, mapping = fixture_path("mocap/cmu_bvh/01_01.bvh"), None
        clavicles, still = ["LeftShoulder", "RightShoulder"], ["LFingers", "RThumb"]
    else:
        rig, mapping = _unmapped_chain_rig(templates["mixamo_apose_cm"], tmp_path)
        clavicles = ["mixamorig:LeftShoulder", "mixamorig:RightShoulder"]
        still = [f"mixamorig:{side}HandIndex{i}" for side in ("Left", "Right") for i in (1, 2)]
    result = retarget_to_rig(walk, rig, mapping=mapping)
    path = save_bvh(result.bvh, tmp_path / "walk.bvh")
    read_mapping = detect_mapping(read_bvh(rig)) if mapping is None else \
        mapping_from_dict(mapping, "mapping")
    back = convert_bvh(path, read_mapping, unit=1.0).joints
    shoulder_line = (17, 16)
    assert shoulder_line in result.bones and LIMBS <= set(result.bones)
    error = _angles(walk, back, result.bones)
    assert np.median(error) < 2.0 and error.max() < 10.0, (np.median(error), error.max())
    assert error[result.bones.index(shoulder_line)].max() < 5.0
    leg, motion_leg = _leg(back), _leg(walk)
    rig_low = back[:, FEET, 1].min(axis=1) / leg
    motion_low = walk[:, FEET, 1].min(axis=1) / motion_leg
    assert abs(rig_low.min()) < 1e-4
    assert np.abs(rig_low - (motion_low - motion_low.min())).max() < 0.04
    # The clavicles turn (a shrug the chest does not make); joints off the chains do not.
    local = result.bvh.local_rotations()
    names = result.bvh.joint_names
    turned = np.linalg.norm(quat_to_axis_angle(local[:, [names.index(n) for n in clavicles]]),
                            axis=-1)
    assert np.degrees(turned).max(axis=0).min() > 2.0
    np.testing.assert_allclose(np.abs(local[:, [names.index(n) for n in still], 0]), 1.0,
                               atol=1e-12)


def test_an_independent_reader_sees_the_same_pose(templates, walk, tmp_path):
    bvhio = pytest.importorskip("bvhio")
    for name in ("mixamo_apose_cm", "humanik_zup"):
        path = save_bvh(retarget_to_rig(walk[::10], templates[name]).bvh, tmp_path / "a.bvh")
        ours = read_bvh(path)
        worst = worst_position_error(bvhio, path, ours)
        assert worst < 1e-3 * _leg(ours.global_positions()), (name, worst)


def test_a_root_joint_above_the_hips_carries_the_trajectory(templates, walk, tmp_path):
    """Game-engine rigs hang the hips under a root joint; here the hips have no position
    channels, so the root's must move the body, and the result is the same motion."""
    rig = read_bvh(templates["mixamo_apose_cm"])
    channels = [("xposition", "yposition", "zposition", "zrotation", "xrotation", "yrotation"),
                rig.channels[0][3:], *rig.channels[1:]]
    rooted = BVH(["Root", *rig.joint_names], np.concatenate([[-1], rig.parents + 1]),
                 np.vstack([[0.0, 0.0, 0.0], rig.offsets]), channels, rig.end_site_parents + 1,
                 rig.end_site_offsets, rig.frame_time, np.zeros((1, sum(map(len, channels)))))
    rooted_path = save_bvh(rooted, tmp_path / "rooted_template.bvh")
    plain = _read_back(Motion(joints=walk).to_bvh(tmp_path / "plain.bvh",
                                                  rig=templates["mixamo_apose_cm"]),
                       templates["mixamo_apose_cm"])
    written = Motion(joints=walk).to_bvh(tmp_path / "rooted.bvh", rig=rooted_path)
    back = _read_back(written, rooted_path)
    np.testing.assert_allclose(back, plain, atol=1e-3 * _leg(plain))
    hips = read_bvh(written).motion[:, 6:9]  # the hips' three rotation channels move
    assert np.ptp(hips, axis=0).min() > 1.0


def test_a_mapping_dict_or_file_gives_what_detection_gives(templates, walk, tmp_path):
    detected = retarget_to_rig(walk, templates["mixamo_apose_cm"])
    content = {"joints": {k: list(v) if isinstance(v, tuple) else v
                          for k, v in BUILTIN_MAPPINGS["mixamo"].items()}}
    from_dict = retarget_to_rig(walk, templates["mixamo_apose_cm"], mapping=content)
    mapping_file = tmp_path / "map.json"
    mapping_file.write_text(json.dumps(content))
    from_file = retarget_to_rig(walk, templates["mixamo_apose_cm"], mapping=mapping_file)
    assert detected.mapping == "mixamo" and from_file.mapping == str(mapping_file)
    np.testing.assert_allclose(from_dict.bvh.motion, detected.bvh.motion, atol=1e-9)
    np.testing.assert_allclose(from_file.bvh.motion, detected.bvh.motion, atol=1e-9)


def _renamed(bvh: BVH, old: str, new: str) -> BVH:
    return BVH([n.replace(old, new) for n in bvh.joint_names], bvh.parents, bvh.offsets,
               bvh.channels, bvh.end_site_parents, bvh.end_site_offsets, bvh.frame_time,
               bvh.motion)


def test_a_template_the_mapping_cannot_cover_is_refused_with_the_missing_joints(templates,
                                                                                walk):
    rig = _renamed(read_bvh(templates["mixamo_apose_cm"]), "LeftForeArm", "LeftElbowJoint")
    with pytest.raises(ValueError) as err:
        retarget_to_rig(walk, rig)
    message = str(err.value)
    assert "no built-in joint mapping fits" in message
    assert "'mixamorig:LeftElbowJoint'" in message  # the template's own joint names
    assert "which lacks ['LeftForeArm'] (for the HumanML3D joints ['left_elbow'])" in message
    mapping = {"joints": dict(BUILTIN_MAPPINGS["mixamo"], left_wrist="LeftPalm",
                              neck="Neck9")}
    with pytest.raises(ValueError) as err:
        retarget_to_rig(walk, templates["mixamo_apose_cm"], mapping=mapping)
    message = str(err.value)
    assert "needs joints it lacks for 2 of the 22 HumanML3D joints" in message
    assert "neck <- 'Neck9', left_wrist <- 'LeftPalm'" in message
    assert "'mixamorig:LeftHand'" in message


def test_a_joint_that_must_turn_needs_three_rotation_channels(templates, walk):
    rig = read_bvh(templates["mixamo_apose_cm"])
    knee = rig.joint_index("mixamorig:LeftLeg")
    channels = list(rig.channels)
    channels[knee] = ("xrotation",)
    width = sum(len(c) for c in channels)
    rig = BVH(rig.joint_names, rig.parents, rig.offsets, channels, rig.end_site_parents,
              rig.end_site_offsets, rig.frame_time, np.zeros((1, width)))
    with pytest.raises(ValueError, match=r"'mixamorig:LeftLeg' has to turn .* only the "
                                         r"rotation channels \['xrotation'\]"):
        retarget_to_rig(walk, rig)


def test_a_mapping_without_a_rig_is_refused(walk, tmp_path):
    with pytest.raises(ValueError, match="pass rig= too"):
        Motion(joints=walk).to_bvh(tmp_path / "a.bvh", mapping={"joints": {}})


# --- mogeflow sample --bvh PATH --rig TEMPLATE.bvh ---------------------------------------


def _sample(tmp_path: Path, *args: str, prior: str = "/nonexistent/prior") -> list[str]:
    return ["sample", "a person walks", "--prior", prior, "--out", str(tmp_path / "w.npy"),
            *args]


def _run(argv, capsys) -> tuple[int, str]:
    try:
        status = cli.main(argv)
    except SystemExit as exit_:
        status = exit_.code
    return status, capsys.readouterr().err


def test_cli_refuses_bad_rig_arguments_in_one_line_before_loading(templates, tmp_path, capsys):
    broken = tmp_path / "broken.bvh"
    broken.write_text("HIERARCHY\nROOT Hips\n{\n")
    uncovered = save_bvh(_renamed(read_bvh(templates["mixamo_apose_cm"]), "LeftForeArm",
                                  "LeftElbowJoint"), tmp_path / "uncovered.bvh")
    rig = str(templates["mixamo_apose_cm"])
    cases = [
        (["--bvh", "--rig", str(tmp_path / "none.bvh")], "--rig: no rig template BVH at"),
        (["--bvh", "--rig", str(broken)], "--rig: " + str(broken) + ", line 3: file ends"),
        (["--bvh", "--rig", str(uncovered)], "(for the HumanML3D joints ['left_elbow'])"),
        (["--rig", rig], "--rig needs a BVH output: pass --bvh [PATH] or --out NAME.bvh"),
        (["--bvh", "--rig-mapping", "m.json"], "--rig-mapping maps the joints of a --rig"),
        (["--bvh", str(tmp_path / "w.fbx")], "--bvh must end in .bvh, got 'w.fbx'"),
        (["--bvh", "/nonexistent/dir/w.bvh"], "--bvh: folder '/nonexistent/dir' does not"),
    ]
    for args, words in cases:
        status, err = _run(_sample(tmp_path, *args), capsys)
        assert status == 2 and err.count("\n") == 1 and "Traceback" not in err, err
        assert words in err, err
    assert not list(tmp_path.glob("w.*"))


def test_cli_writes_the_sample_onto_the_rig(templates, walk, tmp_path, capsys, monkeypatch):
    from mogeflow.pipeline import MoGeFlowPipeline

    prior = tmp_path / "prior"
    prior.mkdir()
    (prior / "config.json").write_text("{}")
    calls = []

    def fake_from_pretrained(folder):
        calls.append(str(folder))
        return lambda prompts, **kwargs: [Motion(joints=walk, fps=20.0, text=prompts[0])]

    monkeypatch.setattr(MoGeFlowPipeline, "from_pretrained", staticmethod(fake_from_pretrained))
    rig = templates["humanik_zup"]
    out = tmp_path / "w.npy"
    assert cli.main(_sample(tmp_path, "--bvh", str(tmp_path / "char.bvh"), "--rig", str(rig),
                            prior=str(prior))) == 0
    assert calls == [str(prior)] and out.is_file()
    printed = capsys.readouterr().out
    assert f"wrote {tmp_path / 'char.bvh'} (170 frames, 8.5 s on the rig of {rig})" in printed
    written = read_bvh(tmp_path / "char.bvh")
    assert written.joint_names == read_bvh(rig).joint_names
    back = _read_back(tmp_path / "char.bvh", rig)
    error = _angles(walk, back, retarget_to_rig(walk, rig).bones)
    assert error.max() < 10.0
    # Without --rig, --bvh keeps the SMPL writer, beside --out.
    assert cli.main(_sample(tmp_path, "--bvh", prior=str(prior))) == 0
    assert read_bvh(tmp_path / "w.bvh").joint_names[:2] == ["Hips", "LeftUpLeg"]
