"""Real motion capture converters: every fixture clip, physical plausibility, CLIs, options."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from data_prep import bvh_folder, deepmimic, smpl_joints
from data_prep.captions import action_captions, caption_line, mirror_caption, tag_caption
from data_prep.humanml3d_folder import (
    CaptionSpan,
    ConvertedClip,
    captions_for_window,
    read_captions_csv,
    resample,
    window_spans,
    write_humanml3d_folder,
)
from data_prep.mocap import real_fixture_clips
from mogeflow.data.captions import parse_caption_line
from mogeflow.motion import physics, rigs
from mogeflow.motion.bvh import BVH, read_bvh, save_bvh
from mogeflow.motion.features import features_from_joints, joints_from_features, mirror_joints
from mogeflow.motion.rotations import qinv, qmul, quat_to_euler
from mogeflow.motion.smpl_bvh import smpl_bvh_from_joints
from tests.conftest import fixture_path

# Limits for real data, relaxed from the built-in corpus's where real capture deserves it:
# - foot slide while flagged in contact: 3 cm/frame (corpus 1 cm). The HumanML3D contact rule
#   flags any foot moving < 4.5 cm/frame, which in DeepMimic's dances, spins and flips
#   includes pivoting and shuffling feet (measured up to 2.4 cm).
# - knees/elbows bending the wrong way in at most 10% of frames (corpus: never); the forward
#   roll tucks the arms behind the body in 5% of its frames.
# - largest joint step 0.8 m per frame (16 m/s): feet in the backflip and spin kick reach
#   14 m/s (measured 0.71 m per frame).
MAX_MEAN_SLIDE = 0.03
MAX_WRONG_BEND_FRAMES = 0.10
MAX_JOINT_STEP = 0.8
# Standing on the climbing frame keeps the feet far above the clip's floor.
OFF_FLOOR_ACTIONS = {"climb up and down"}


@pytest.fixture(scope="module")
def clips():
    root = fixture_path("mocap/deepmimic/humanoid.urdf").parents[2]
    return {c.name: c for c in real_fixture_clips(root)}


@pytest.fixture(scope="module")
def canonical(clips):
    """Each clip as its HumanML3D features recover it (what new_joints holds)."""
    return {name: joints_from_features(features_from_joints(c.joints.astype(np.float64)))
            for name, c in clips.items()}


def test_every_fixture_clip_converts(clips):
    assert sum(c.source == "deepmimic" for c in clips.values()) == 20
    assert sum(c.source == "cmu" for c in clips.values()) == 5
    assert {n.split("_", 1)[1] for n in clips if n.startswith("deepmimic_")} == \
        set(deepmimic.ACTIONS)
    for clip in clips.values():
        assert clip.joints.dtype == np.float32 and clip.joints.shape[1:] == (22, 3)
        assert 31 <= len(clip.joints) <= 196, clip.name
        assert np.isfinite(clip.joints).all()
        assert len(clip.captions) == 3 and len(set(clip.captions)) == 3
        for text in clip.captions:
            parse_caption_line(caption_line(text))


def test_bone_lengths_are_constant(clips):
    # Every mapped joint is rigid with one body of the source rig, so bones cannot stretch.
    for clip in clips.values():
        assert physics.bone_length_drift(clip.joints).max_abs < 1e-3, clip.name


def test_converted_clips_pass_relaxed_physical_checks(clips, canonical):
    for name, joints in canonical.items():
        assert physics.ground_penetration(joints).min_height > -0.02, name
        assert physics.foot_skating(joints).mean_slide < MAX_MEAN_SLIDE, name
        assert physics.bend_directions(joints).wrong_frames <= MAX_WRONG_BEND_FRAMES, name
        assert physics.joint_jumps(joints).max_step < MAX_JOINT_STEP, name
        lowest = joints[..., 1].min(axis=1)
        if clips[name].action not in OFF_FLOOR_ACTIONS:
            # Some joint touches the floor in most frames (flips and jumps leave it briefly).
            assert np.mean(lowest < 0.10) > 0.7, name


def test_deepmimic_feet_meet_the_simulators_floor(clips):
    # Raw (not re-floored) joints: the DeepMimic ground is y = 0, so this checks the URDF
    # scale and the foot placement rule together.
    for clip in clips.values():
        if clip.source != "deepmimic":
            continue
        feet = clip.joints[:, [7, 8, 10, 11], 1]
        assert feet.min() > -0.03, clip.name
        if clip.action in ("walk", "walk forward", "turn left", "turn right", "run"):
            assert 0.0 < np.median(feet.min(axis=1)) < 0.06, clip.name


def test_walk_and_run_speeds_are_human(canonical):
    for name in ("deepmimic_humanoid3d_walk", "deepmimic_walker_0walk_forward"):
        assert 0.8 <= physics.mean_root_speed(canonical[name]) <= 1.8, name
    assert 2.5 <= physics.mean_root_speed(canonical["deepmimic_humanoid3d_run"]) <= 5.0


def test_jump_root_peak_is_where_a_jump_belongs(clips):
    jump = clips["deepmimic_humanoid3d_jump"].joints[:, 0, 1]
    walk = clips["deepmimic_humanoid3d_walk"].joints[:, 0, 1]
    rise = jump.max() - jump[0]  # above the standing height the clip starts from
    assert 0.15 <= rise <= 0.6
    assert walk.max() - walk.min() < 0.05
    # The peak is a flight phase: both feet leave the ground then.
    peak = int(np.argmax(jump))
    assert clips["deepmimic_humanoid3d_jump"].joints[peak, [10, 11], 1].min() > 0.1


def test_looping_clips_tile_without_a_seam():
    body = deepmimic.read_urdf_body(fixture_path("mocap/deepmimic/humanoid.urdf"))
    path = fixture_path("mocap/deepmimic/humanoid3d_walk.txt")
    clip = deepmimic.read_deepmimic_clip(path, body)
    closed = deepmimic.close_loop(clip)
    tiled = deepmimic.tile_cycles(clip, 4.0)
    assert tiled.repetitions == 4 and tiled.duration == pytest.approx(4 * clip.duration)
    joints = deepmimic.humanml3d_joints(tiled, body)
    n = len(clip.times)
    steps = np.linalg.norm(np.diff(joints, axis=0), axis=-1).max(axis=1)
    seams = [k * (n - 1) - 1 for k in range(1, 4)]
    assert steps[seams].max() < 1.2 * steps[: n - 1].max()
    # After closing, the cycle's last pose is its first up to the root's ground move and turn.
    one = deepmimic.humanml3d_joints(closed, body)
    shape = np.linalg.norm(one - one[:, :1], axis=-1)  # distances from the root: turn-free
    assert np.abs(shape[-1] - shape[0]).max() < 1e-6
    # Tiling keeps walking straight on: 4 cycles cover 4 times one cycle's distance.
    walked = np.linalg.norm(joints[-1, 0, [0, 2]] - joints[0, 0, [0, 2]])
    assert walked == pytest.approx(4 * np.linalg.norm(clip.root_position[-1, [0, 2]] -
                                                      clip.root_position[0, [0, 2]]), rel=0.05)


def test_deepmimic_command_writes_a_humanml3d_folder(tmp_path, clips):
    in_dir = fixture_path("mocap/deepmimic/humanoid.urdf").parent
    out = tmp_path / "dm"
    deepmimic.main([str(in_dir), str(out), "--split", "test"])
    names = (out / "test.txt").read_text().split()
    assert len(names) == 20 and (out / "train.txt").read_text() == ""
    for name in names:
        features = np.load(out / "new_joint_vecs" / f"{name}.npy")
        joints = np.load(out / "new_joints" / f"{name}.npy")
        assert features.shape == (len(clips[name].joints) - 1, 263)
        assert joints.shape == (len(features), 22, 3)
        lines = (out / "texts" / f"{name}.txt").read_text().splitlines()
        assert [parse_caption_line(line).text for line in lines] == clips[name].captions
    assert np.load(out / "Mean.npy").shape == (263,) and np.load(out / "Std.npy").min() > 0
    record = json.loads((out / "conversion.json").read_text())["clips"]
    assert record["deepmimic_humanoid3d_run"]["repetitions"] == 3


def test_mirrored_copies_swap_sides_in_motion_and_captions(tmp_path, clips):
    walk = clips["deepmimic_walker_turn_left0"]
    clip = ConvertedClip(walk.name, walk.joints, [CaptionSpan(walk.captions[0])], "src")
    write_humanml3d_folder([clip], tmp_path, split="train", mirror=True)
    assert (tmp_path / "train.txt").read_text().split() == [walk.name, f"M{walk.name}"]
    mirrored = (tmp_path / "texts" / f"M{walk.name}.txt").read_text()
    assert mirrored.startswith("a person walks forward while turning right.#")
    np.testing.assert_allclose(np.load(tmp_path / "new_joint_vecs" / f"M{walk.name}.npy"),
                               features_from_joints(mirror_joints(walk.joints)), atol=1e-6)


def test_deepmimic_reports_bad_files(tmp_path):
    body = deepmimic.read_urdf_body(fixture_path("mocap/deepmimic/humanoid.urdf"))
    bad = tmp_path / "bad.txt"
    bad.write_text(json.dumps({"Loop": "none", "Frames": [[0.1] * 44, [0.1] * 43]}))
    with pytest.raises(ValueError, match="frame 1 has 43 values"):
        deepmimic.read_deepmimic_clip(bad, body)
    bad.write_text("not json")
    with pytest.raises(ValueError, match="not a DeepMimic JSON"):
        deepmimic.read_deepmimic_clip(bad, body)


def _to_z_up_cm(bvh: BVH) -> BVH:
    """The same motion in a Z-up, centimetre rig: rotate everything +90 degrees about X."""
    r = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0])
    local = bvh.local_rotations()
    local = qmul(qmul(r, local), qinv(r))
    order = "".join(c[0] for c in bvh.channels[1])
    euler = np.degrees(quat_to_euler(local, order)).reshape(len(local), -1)
    def turn(v: np.ndarray) -> np.ndarray:
        return np.stack([v[:, 0], -v[:, 2], v[:, 1]], -1)

    return BVH(bvh.joint_names, bvh.parents, turn(bvh.offsets) * 100, bvh.channels,
               bvh.end_site_parents, turn(bvh.end_site_offsets) * 100, bvh.frame_time,
               np.concatenate([turn(bvh.motion[:, :3]) * 100, euler], axis=1))


def test_bvh_folder_detects_units_up_axis_and_rate(tmp_path):
    joints = np.load(fixture_path("humanml3d_sample/new_joints/012314.npy")).astype(np.float64)
    in_dir = tmp_path / "in"
    in_dir.mkdir()
    # Written as 40 fps so the converter has to resample it to 20.
    save_bvh(smpl_bvh_from_joints(joints, fps=40), in_dir / "yup_m.bvh")
    save_bvh(_to_z_up_cm(smpl_bvh_from_joints(joints, fps=40)), in_dir / "zup_cm.bvh")
    for name in ("yup_m", "zup_cm"):
        result = bvh_folder.convert_bvh(in_dir / f"{name}.bvh")
        assert result.mapping == "smpl" and result.source_fps == pytest.approx(40)
        assert (result.unit_name, result.up) == (("m", "y") if name == "yup_m" else ("cm", "z"))
        np.testing.assert_allclose(result.joints, joints[::2], atol=1e-3)
    cmu = bvh_folder.convert_bvh(fixture_path("mocap/cmu_bvh/01_01.bvh"))
    assert (cmu.mapping, cmu.unit_name, cmu.up) == ("cmu", "cmu", "y")
    assert 0.9 < np.median(cmu.joints[:, 0, 1]) < 1.1  # standing pelvis height in metres
    with pytest.warns(UserWarning, match="declares 3069 frames"):
        boxing = bvh_folder.convert_bvh(fixture_path("mocap/bvh_edge_cases/Boxing_Toes.bvh"))
    assert (boxing.mapping, boxing.unit_name) == ("biovision", "cm")
    assert len(boxing.joints) == 614  # 3,070 frames at 100 fps -> 30.69 s at 20 fps


def test_bvh_folder_command_windows_and_captions(tmp_path):
    in_dir = tmp_path / "in"
    in_dir.mkdir()
    (in_dir / "01_01.bvh").symlink_to(fixture_path("mocap/cmu_bvh/01_01.bvh"))
    captions = tmp_path / "captions.csv"
    captions.write_text("name,caption,start,end\n01_01,a person jumps forward.,0,0\n"
                        "01_01,someone turns around.,6.5,8.5\n")
    out = tmp_path / "out"
    bvh_folder.main([str(in_dir), str(out), "--captions", str(captions), "--split", "train"])
    names = (out / "train.txt").read_text().split()
    assert names == ["01_01_00", "01_01_01", "01_01_02"]  # 22.9 s -> 3 windows of 7.65 s
    lengths = [len(np.load(out / "new_joint_vecs" / f"{n}.npy")) for n in names]
    assert all(150 <= n <= 153 for n in lengths)
    first = [parse_caption_line(x) for x in (out / "texts" / "01_01_00.txt").read_text()
             .splitlines()]
    second = [parse_caption_line(x) for x in (out / "texts" / "01_01_01.txt").read_text()
              .splitlines()]
    assert [c.text for c in first] == ["a person jumps forward.", "someone turns around."]
    assert (first[1].start, first[1].end) == (6.5, 7.65)
    assert (second[1].start, second[1].end) == (0.0, 0.85)


def test_bvh_mapping_file_and_unknown_rigs(tmp_path):
    boxing = fixture_path("mocap/bvh_edge_cases/Boxing_Toes.bvh")
    mapping = dict(rigs.BUILTIN_MAPPINGS["biovision"])
    path = tmp_path / "rig.json"
    path.write_text(json.dumps({"joints": mapping, "unit": "cm", "up": "y"}))
    loaded = bvh_folder.load_mapping(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = bvh_folder.convert_bvh(boxing, loaded).joints
        b = bvh_folder.convert_bvh(boxing).joints
    np.testing.assert_array_equal(a, b)
    del mapping["head"]
    path.write_text(json.dumps({"joints": mapping}))
    with pytest.raises(ValueError, match=r"missing keys \['head'\]"):
        bvh_folder.load_mapping(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rig = read_bvh(boxing)
    rig.joint_names = [f"j{i}" for i in range(rig.num_joints)]
    with pytest.raises(ValueError, match="no built-in joint mapping fits.*--mapping"):
        bvh_folder.detect_mapping(rig)


def test_smpl_joints_command(tmp_path):
    joints = np.load(fixture_path("humanml3d_sample/new_joints/012314.npy")).astype(np.float64)
    t = len(joints)
    fine = resample(joints, 20.0, 60.0)  # an AMASS-like 60 fps clip ...
    z_up = np.stack([fine[..., 0], -fine[..., 2], fine[..., 1]], -1)  # ... Z up ...
    smplh = np.concatenate([z_up, np.zeros((len(fine), 30, 3))], axis=1)  # ... with 52 joints
    in_dir = tmp_path / "in"
    in_dir.mkdir()
    np.savez(in_dir / "clip.npz", joints=smplh, mocap_framerate=60.0)
    np.save(in_dir / "no_rate.npy", smplh)
    captions = tmp_path / "captions.csv"
    captions.write_text("name,caption\nclip,a person walks forward.\n")
    out = tmp_path / "out"
    with pytest.warns(UserWarning, match="no_rate.npy: no frame rate"):
        smpl_joints.main([str(in_dir), str(out), "--up", "z", "--split", "val",
                          "--captions", str(captions)])
    assert (out / "val.txt").read_text().split() == ["clip"]
    assert (out / "texts" / "clip.txt").read_text().startswith("a person walks forward.#a/DET")
    features = np.load(out / "new_joint_vecs" / "clip.npy")
    assert features.shape == (t - 1, 263)
    np.testing.assert_allclose(features, features_from_joints(joints), atol=2e-3)


def test_windows_resampling_and_caption_spans():
    assert window_spans(459) == [(0, 153), (153, 306), (306, 459)]
    assert window_spans(196) == [(0, 196)] and window_spans(197) == [(0, 98), (98, 197)]
    x = np.arange(7, dtype=float)[:, None, None] * np.ones((1, 2, 3))
    np.testing.assert_allclose(resample(x, 60.0, 20.0)[:, 0, 0], [0, 3, 6])
    np.testing.assert_allclose(resample(x, 10.0, 20.0)[:, 0, 0], np.arange(13) / 2)
    spans = [CaptionSpan("all"), CaptionSpan("part", 1.0, 3.0), CaptionSpan("late", 9.0, 9.5)]
    got = captions_for_window(spans, 2.0, 4.0)
    assert got == [CaptionSpan("all"), CaptionSpan("part", 0.0, 1.0)]
    assert captions_for_window([CaptionSpan("x", 1.0, 5.0)], 2.0, 4.0) == [CaptionSpan("x")]


def test_captions_csv_errors_name_the_row(tmp_path):
    path = tmp_path / "c.csv"
    path.write_text("name,caption,start,end\na,walks,0,0\nb,jumps,3,1\n")
    with pytest.raises(ValueError, match="row 3: need 0 <= start < end"):
        read_captions_csv(path)
    path.write_text("clip,text\na,walks\n")
    with pytest.raises(ValueError, match="columns 'name' and 'caption'"):
        read_captions_csv(path)


def test_tagger_and_mirrored_captions():
    assert tag_caption("A person walks forward and waves the left hand.") == \
        "a/DET person/NOUN walk/VERB forward/ADV and/OTHER wave/VERB the/DET left/ADJ hand/NOUN"
    assert tag_caption("someone does a kick with both feet") == \
        "someone/PRON do/VERB a/DET kick/NOUN with/ADP both/ADJ foot/NOUN"
    assert tag_caption("he is running in 2 circles") == \
        "he/PRON is/AUX run/VERB in/ADP 2/NUM circle/NOUN"
    assert mirror_caption("Turns left, then right, clockwise.") == \
        "Turns right, then left, counterclockwise."
    assert action_captions("backflip", 2)[0] == "a person does a backflip twice."
    with pytest.raises(ValueError, match="holds no words"):
        tag_caption(" ... ")
    with pytest.raises(KeyError, match="known"):
        action_captions("moonwalk")


def test_bvh_command_rejects_an_unknown_unit(tmp_path, capsys):
    with pytest.raises(SystemExit):
        bvh_folder.main([str(tmp_path), str(tmp_path / "out"), "--unit", "parsec"])
    assert "unit must be one of" in capsys.readouterr().err
