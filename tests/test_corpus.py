"""The built-in corpus: layout, determinism, captions, ground truth and physics of every clip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from data_prep.builtin import build_corpus
from data_prep.builtin.corpus import make_clip, real_clips
from data_prep.builtin.phrases import swap_sides
from data_prep.builtin.program import ACTIONS, MAX_FRAMES, MIN_FRAMES
from mogeflow.motion import HUMANML3D, physics
from mogeflow.motion.kinematics import facing_direction
from tests.conftest import FIXTURES

# Limits of the physical checks (issue 3); joint steps: the fastest limbs (a running knee, a
# kicking foot, a throwing hand) reach about 15 m/s, i.e. 0.75 m per frame at 20 fps.
MAX_JOINT_STEP = 0.75
SPEED_RANGES = {"walk": (0.8, 1.8), "jog": (1.8, 3.0), "run": (2.5, 5.0),
                "walk_backward": (0.3, 1.1), "side_step": (0.25, 0.85)}
POS = {"VERB", "NOUN", "DET", "ADP", "NUM", "AUX", "PRON", "ADJ", "ADV", "OTHER"}


@pytest.fixture(scope="module")
def corpus(builtin_tiny) -> Path:
    """The `tiny` corpus folder, built once per test session by `build_corpus` (through the
    shared `builtin_tiny` fixture, so the suite generates it only once)."""
    return Path(builtin_tiny.path)


def _split(corpus: Path, name: str) -> list[str]:
    return (corpus / f"{name}.txt").read_text().split()


@pytest.fixture(scope="module")
def synthetic(corpus) -> list[str]:
    real = set(_split(corpus, "real"))
    names = [n for s in ("train", "val", "test") for n in _split(corpus, s) if n not in real]
    assert len(names) == 300
    return names


def _load(corpus: Path, name: str):
    joints = np.load(corpus / "new_joints" / f"{name}.npy")
    features = np.load(corpus / "new_joint_vecs" / f"{name}.npy")
    attributes = json.loads((corpus / "attributes" / f"{name}.json").read_text())
    return joints, features, attributes


def test_layout_splits_and_statistics(corpus, synthetic):
    splits = {s: _split(corpus, s) for s in ("train", "val", "test")}
    everything = [n for names in splits.values() for n in names]
    assert len(everything) == len(set(everything))
    for name in synthetic:
        twin = name[1:] if name.startswith("M") else f"M{name}"
        assert [s for s in splits if name in splits[s]] == [s for s in splits if twin in
                                                           splits[s]]
    base = [n for n in synthetic if not n.startswith("M")]
    share = {s: sum(n in splits[s] for n in base) / len(base) for s in splits}
    assert share["train"] == pytest.approx(0.8, abs=0.02)
    assert share["val"] == pytest.approx(0.05, abs=0.02)
    real = _split(corpus, "real")
    assert set(real) <= set(splits["test"])
    mean, std = np.load(corpus / "Mean.npy"), np.load(corpus / "Std.npy")
    assert mean.shape == std.shape == (263,) and (std > 0).all()
    manifest = json.loads((corpus / "manifest.json").read_text())
    assert manifest["size"] == "tiny" and manifest["seed"] == 0
    assert manifest["counts"]["clips"] == len(everything)
    assert manifest["counts"]["real"] == len(real)


def test_every_action_occurs(corpus, synthetic):
    seen = set()
    for name in synthetic:
        for seg in _load(corpus, name)[2]["segments"]:
            seen.add(seg["action"])
            if seg.get("upper"):
                seen.add(seg["upper"]["action"])
    assert seen == set(ACTIONS) and len(ACTIONS) >= 24


def test_clip_lengths_and_attribute_spans(corpus, synthetic):
    truncated = 0
    for name in synthetic:
        joints, features, attributes = _load(corpus, name)
        assert joints.shape == (len(features), 22, 3) and features.shape[1] == 263
        assert MIN_FRAMES - 1 <= len(features) <= MAX_FRAMES - 1, name
        assert attributes["num_frames"] == len(features)
        previous_end = 0
        for seg in attributes["segments"]:
            assert previous_end <= seg["start"] < seg["end"] <= len(features), (name, seg)
            previous_end = seg["end"]
            truncated += seg.get("truncated", False)
    assert truncated <= 0.02 * len(synthetic)


def test_every_clip_is_physically_plausible(corpus, synthetic):
    for name in synthetic:
        joints, features, attributes = _load(corpus, name)
        drift = physics.bone_length_drift(joints)
        assert drift.max_rel < 1e-3, (name, drift)
        lengths = HUMANML3D.bone_lengths_of(joints).mean(0)
        np.testing.assert_allclose(lengths, HUMANML3D.bone_lengths[1:], rtol=2e-3, atol=1e-4)
        assert physics.ground_penetration(joints).min_height >= -0.02, name
        skate = physics.foot_skating(joints, contacts=features[:, -4:])
        assert skate.mean_slide < 0.01, (name, skate)
        bends = physics.bend_directions(joints)
        assert bends.wrong_frames == 0.0, (name, bends)
        jump = physics.joint_jumps(joints)
        assert jump.max_step < MAX_JOINT_STEP, (name, jump)


def test_root_speeds_match_the_actions(corpus, synthetic):
    checked = 0
    for name in synthetic:
        joints, _, attributes = _load(corpus, name)
        for seg in attributes["segments"]:
            cruise = seg.get("measured", {}).get("cruise")
            if seg["action"] not in SPEED_RANGES or not cruise or cruise[1] - cruise[0] < 3:
                continue
            lo, hi = SPEED_RANGES[seg["action"]]
            speed = physics.mean_root_speed(joints, cruise[0], cruise[1])
            assert lo <= speed <= hi, (name, seg["action"], seg["params"], speed)
            checked += 1
    assert checked > 40


def test_standing_still_keeps_the_root_still(corpus, synthetic):
    for name in synthetic:
        joints, _, attributes = _load(corpus, name)
        for seg in attributes["segments"]:
            if seg["action"] == "stand" and not seg.get("upper"):
                assert physics.mean_root_speed(joints, seg["start"], seg["end"]) < 0.15


def _captions(corpus: Path, name: str) -> list[str]:
    return (corpus / "texts" / f"{name}.txt").read_text().splitlines()


def test_captions_are_three_tagged_paraphrases(corpus, synthetic):
    for name in synthetic:
        lines = _captions(corpus, name)
        assert len(lines) == 3 and len({line.split("#")[0] for line in lines}) == 3, name
        for line in lines:
            text, tags, start, end = line.split("#")
            assert (start, end) == ("0.0", "0.0")
            words = text.rstrip(".").replace(",", "").split()
            pairs = [t.rsplit("/", 1) for t in tags.split()]
            assert len(pairs) == len(words), line
            assert all(pos in POS and lemma for lemma, pos in pairs), line


def test_mirrored_captions_swap_left_and_right(corpus, synthetic):
    swapped = 0
    for name in synthetic:
        if name.startswith("M"):
            continue
        original, mirrored = _captions(corpus, name), _captions(corpus, f"M{name}")
        assert mirrored == [swap_sides(line) for line in original]
        swapped += original != mirrored
    assert swapped > 30


def test_mirrored_attributes_swap_sides(corpus, synthetic):
    flip = {"left": "right", "right": "left", "clockwise": "counterclockwise",
            "counterclockwise": "clockwise"}
    for name in synthetic:
        if name.startswith("M"):
            continue
        a, m = _load(corpus, name)[2], _load(corpus, f"M{name}")[2]
        assert m["mirror_of"] == name
        for sa, sm in zip(a["segments"], m["segments"], strict=True):
            for key, value in sa["params"].items():
                assert sm["params"][key] == flip.get(value, value) if isinstance(value, str) \
                    else sm["params"][key] == value


def _facing_angle(joints: np.ndarray) -> float:
    forward = facing_direction(joints, HUMANML3D, official=False)
    return float(np.arctan2(forward[0], forward[2]))


def test_turns_go_the_way_the_attributes_say(corpus, synthetic):
    """A left turn turns the facing direction counterclockwise seen from above (+x is the
    body's left when facing +z), by about the stated angle."""
    checked = 0
    for name in synthetic:
        joints, _, attributes = _load(corpus, name)
        for seg in attributes["segments"]:
            if seg["action"] != "turn":
                continue
            turned = np.degrees(np.angle(np.exp(1j * (
                _facing_angle(joints[seg["end"] - 1]) - _facing_angle(joints[seg["start"]])))))
            sign = 1 if seg["params"]["side"] == "left" else -1
            if seg["params"]["angle"] == 180:
                assert abs(turned) == pytest.approx(180, abs=15), (name, seg, turned)
            else:
                assert sign * turned == pytest.approx(seg["params"]["angle"], abs=15), (
                    name, seg, turned)
            checked += 1
    assert checked > 5


def test_generation_is_deterministic_from_the_seed(corpus):
    for index in (0, 7):
        a, b = make_clip(index, 0), make_clip(index, 0)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x["features"], y["features"])
            assert x["captions"] == y["captions"] and x["attributes"] == y["attributes"]
        stored = np.load(corpus / "new_joint_vecs" / f"{index:06d}.npy")
        np.testing.assert_array_equal(stored, a[0]["features"])
    other = make_clip(0, 1)[0]
    assert other["features"].shape != a[0]["features"].shape or not np.allclose(
        other["features"], make_clip(0, 0)[0]["features"])


def test_no_two_clips_are_identical(corpus, synthetic):
    seen = set()
    for name in synthetic:
        features = np.load(corpus / "new_joint_vecs" / f"{name}.npy")
        key = features[:, 4:67].round(3).tobytes()
        assert key not in seen, name
        seen.add(key)


def test_bad_arguments_raise(tmp_path, corpus):
    with pytest.raises(ValueError, match="unknown corpus size"):
        build_corpus(tmp_path / "x", size="huge")
    with pytest.raises(FileExistsError, match="not empty"):
        build_corpus(corpus, size="tiny")


def test_real_subset_is_test_only_when_fixtures_exist(corpus):
    real = _split(corpus, "real")
    if not FIXTURES.is_dir():
        pytest.skip(f"real-data fixtures not found at {FIXTURES}")
    assert len(real) >= 10
    assert set(real) <= set(_split(corpus, "test"))
    assert not set(real) & (set(_split(corpus, "train")) | set(_split(corpus, "val")))
    for name in real:
        joints, features, attributes = _load(corpus, name)
        assert attributes["real"] and len(_captions(corpus, name)) >= 1
        assert MIN_FRAMES - 1 <= len(features) <= MAX_FRAMES - 1


def test_real_subset_degrades_with_a_reason(tmp_path):
    clips, reason = real_clips(tmp_path / "no-fixtures-here")
    assert clips == [] and reason and "no-fixtures-here" in reason


def test_sides_are_what_the_attributes_say(corpus, synthetic):
    """The named hand waves / rises, the named foot kicks, the other foot is held up in a hop,
    in the original clips and in their mirror images alike."""
    wrists, ankles = {"left": 20, "right": 21}, {"left": 7, "right": 8}
    other = {"left": "right", "right": "left"}
    checked = 0
    for name in synthetic:
        joints, _, attributes = _load(corpus, name)
        for seg in attributes["segments"]:
            for action, params in [(seg["action"], seg["params"])] + (
                    [(seg["upper"]["action"], seg["upper"]["params"])] if seg.get("upper") else []):
                side = params.get("side")
                if side not in ("left", "right"):
                    continue
                span = joints[seg["start"]:seg["end"]]
                if action in ("wave", "raise_arms"):
                    high, low = wrists[side], wrists[other[side]]
                elif action == "kick":
                    high, low = ankles[side], ankles[other[side]]
                elif action == "hop":
                    high, low = ankles[other[side]], ankles[side]
                else:
                    continue
                assert span[:, high, 1].max() > span[:, low, 1].max() + 0.1, (name, action, side)
                checked += 1
    assert checked > 20
