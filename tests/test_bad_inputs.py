"""Every bad input of issue 16 items 1 and 6 through its public entry point: the error type and
the words that say what was wrong, where, and what to do."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from flow_fakes import FakeTextEncoder, FakeTokenizer
from test_motion_features import random_motion

from mogeflow import cli
from mogeflow.baselines.masked import MaskedSampling
from mogeflow.flow.codespace import CodeSpace
from mogeflow.flow.model import preset_config
from mogeflow.flow.prior import FlowPrior, PriorInfo
from mogeflow.motion import HUMANML3D, Motion, features_from_joints, joints_from_features, mirror
from mogeflow.motion.kinematics import retarget_to_uniform_skeleton
from mogeflow.pipeline import MoGeFlowPipeline
from mogeflow.viz.loading import load_motion

WALK = random_motion(0)
FEATURES = features_from_joints(WALK)


def _with(array: np.ndarray, index, value) -> np.ndarray:
    out = np.array(array, dtype=np.float64)
    out[index] = value
    return out


def _rig_without_thigh() -> np.ndarray:
    joints = WALK.copy()
    joints[:, HUMANML3D.joint_index("left_knee")] = joints[:, HUMANML3D.joint_index("left_hip")]
    return joints


# --- motion arrays (item 1) ------------------------------------------------------------------

MOTION_CASES = [
    ("all-zero joints", lambda: features_from_joints(np.zeros((10, 22, 3))), ValueError,
     ["zero-length bone", "pelvis -> left_hip", "joint mapping"]),
    ("zero thigh", lambda: features_from_joints(_rig_without_thigh(), clip="rig.bvh"),
     ValueError, ["rig.bvh", "left_hip -> left_knee", "frames 0, 1"]),
    ("zero thigh, retarget alone",
     lambda: retarget_to_uniform_skeleton(_rig_without_thigh(), HUMANML3D), ValueError,
     ["left_hip -> left_knee"]),
    ("flat capture", lambda: features_from_joints(_with(WALK, (..., 1), 0.0)), ValueError,
     ["no height", "up axis"]),
    ("NaN joints", lambda: features_from_joints(_with(WALK, (3, 5, 0), np.nan), clip="a.npy"),
     ValueError, ["a.npy: joints has NaN or inf at frame 3 ", "interpolate"]),
    ("inf joints", lambda: features_from_joints(_with(WALK, (slice(4, 30), 0, 1), np.inf)),
     ValueError, ["frames 4, 5, 6", "and 16 more"]),
    ("one frame", lambda: features_from_joints(WALK[:1]), ValueError,
     ["has 1 frame; at least 2 are needed"]),
    ("ragged list of joints", lambda: features_from_joints([[[0.0, 1.0, 0.0]], [[0.0]]]),
     ValueError, ["joints is a list", "regular grid"]),
    ("string joints", lambda: features_from_joints("walk.npy"), TypeError,
     ["joints must be a numpy array or torch tensor, got str"]),
    ("NaN features", lambda: joints_from_features(_with(FEATURES, (7, 0), np.nan), clip="x"),
     ValueError, ["x: features has NaN or inf at frame 7 ", "regenerate or reconvert"]),
    ("NaN torch features",
     lambda: joints_from_features(torch.from_numpy(_with(FEATURES, (2, 9), np.nan))),
     ValueError, ["features has NaN or inf at frame 2 "]),
    ("0-frame features", lambda: joints_from_features(np.zeros((0, 263))), ValueError,
     ["features has 0 frames"]),
    ("list of wrong width", lambda: joints_from_features([[0.0] * 10]), ValueError,
     [r"features must have shape (..., T, 263), got (1, 10)"]),
    ("mirror of inf features", lambda: mirror(_with(FEATURES, (0, 0), np.inf)), ValueError,
     ["features has NaN or inf at frame 0 "]),
    ("Motion NaN joints", lambda: Motion(joints=_with(WALK, (9, 0, 0), np.nan)), ValueError,
     ["Motion: joints has NaN or inf at frame 9 "]),
    ("Motion 0 frames", lambda: Motion(joints=np.zeros((0, 22, 3))), ValueError,
     ["joints has 0 frames"]),
    ("Motion inf features", lambda: Motion(joints=WALK, features=_with(FEATURES, (1, 4), np.inf),
                                           meta={"source": "clip7.npy"}),
     ValueError, ["Motion clip7.npy: features has NaN or inf at frame 1 "]),
    ("Motion.from_features NaN", lambda: Motion.from_features(
        _with(FEATURES, (5, 3), np.nan), text="a person waves"), ValueError,
     ["Motion for 'a person waves': features has NaN or inf at frame 5 "]),
    ("Motion.from_features empty", lambda: Motion.from_features(np.zeros((0, 263))), ValueError,
     ["features has 0 frames"]),
    ("Motion.from_joints collapsed", lambda: Motion.from_joints(
        np.zeros((5, 22, 3)), meta={"source": "take3.bvh"}), ValueError,
     ["Motion take3.bvh: joints have a zero-length bone"]),
]


@pytest.mark.parametrize("case,call,error,words", MOTION_CASES, ids=[c[0] for c in MOTION_CASES])
def test_bad_motion_arrays_are_refused(case, call, error, words):
    with pytest.raises(error) as info:
        call()
    for word in words:
        assert word in str(info.value), (case, str(info.value))


def test_no_numpy_warning_on_degenerate_joints():
    with np.errstate(all="raise"), pytest.raises(ValueError, match="zero-length bone"):
        features_from_joints(np.zeros((10, 22, 3)))


def test_lists_are_accepted_where_arrays_are():
    recovered = joints_from_features(FEATURES[:3].tolist())
    assert isinstance(recovered, np.ndarray) and recovered.shape == (3, 22, 3)
    np.testing.assert_allclose(recovered, joints_from_features(FEATURES[:3].astype(np.float64)))


@pytest.mark.parametrize("writer", ["save", "to_npy", "to_bvh"])
def test_writers_refuse_a_motion_edited_to_nan(tmp_path, writer):
    motion = Motion.from_features(FEATURES, meta={"clip": "walk"})
    motion.joints[4, 2, 1] = np.nan
    with pytest.raises(ValueError, match="Motion walk: joints has NaN or inf at frame 4 "):
        getattr(motion, writer)(tmp_path / f"m.{writer}")
    assert not list(tmp_path.iterdir())


def test_files_with_nan_name_the_file(tmp_path):
    npz = tmp_path / "bad.npz"
    np.savez(npz, header=np.array(json.dumps({"fps": 20.0, "skeleton": "humanml3d",
                                              "text": None})),
             joints=_with(WALK, (2, 0, 0), np.nan))
    with pytest.raises(ValueError, match=r"bad\.npz: .*joints has NaN or inf at frame 2 "):
        Motion.load(npz)
    npy = tmp_path / "bad.npy"
    np.save(npy, _with(FEATURES, (6, 0), np.inf))
    with pytest.raises(ValueError, match=r"bad\.npy: .*features has NaN or inf at frame 6 "):
        load_motion(npy)


# --- pipeline and sampler arguments (item 6) -------------------------------------------------

@pytest.fixture(scope="module")
def pipe():
    """An untrained tiny prior on the fake tokenizer: every check runs before any compute."""
    tok, encoder = FakeTokenizer(), FakeTextEncoder()
    config = preset_config("tiny", num_groups=tok.num_groups, group_dim=tok.code_dim,
                           num_codes=tok.num_codes, text_dim=encoder.dim,
                           pooled_dim=encoder.pooled_dim, velocity_head="linear")
    info = PriorInfo(field=config, text=encoder.config, tokenizer_fingerprint=tok.fingerprint,
                     text_fingerprint=encoder.fingerprint, fingerprint="", train={})
    torch.manual_seed(0)
    return MoGeFlowPipeline(FlowPrior(config), CodeSpace.from_tokenizer(tok), tok, encoder, info)


PIPELINE_CASES = [
    (dict(lengths=[float("nan")]), "lengths[0] = nan is not a whole number of frames"),
    (dict(lengths=[np.float64(60.5)]), "lengths[0] = 60.5 is not a whole number"),
    (dict(lengths=0), "lengths[0] = 0 frames is outside 40..196"),
    (dict(seed=2**70), "seed must be an integer with 0 <= seed < 2**63"),
    (dict(seed=-1), "0 <= seed < 2**63"),
    (dict(seed=1.0), "seed must be an integer"),
    (dict(steps=True), "steps must be an integer >= 1, got True"),
    (dict(steps=np.float64(2.0)), "steps must be an integer >= 1"),
    (dict(guidance=np.float32("nan")), "guidance must be a finite number >= 0"),
    (dict(solver="rk4"), "unknown solver 'rk4'"),
    (dict(terminal="snap"), "unknown terminal 'snap'"),
    (dict(batch_size=0), "batch_size must be an integer >= 1"),
    (dict(prompts=None), "prompts must be a string or a list of strings"),
]


@pytest.mark.parametrize("kwargs,words", PIPELINE_CASES, ids=[str(c[0]) for c in PIPELINE_CASES])
def test_bad_pipeline_arguments_are_named(pipe, kwargs, words):
    call = dict(prompts=["a person walks forward"], lengths=[60], steps=1)
    call.update(kwargs)
    with pytest.raises(ValueError) as info:
        pipe(call.pop("prompts"), call.pop("lengths"), **call)
    assert words in str(info.value)


def test_numpy_scalars_are_accepted_wherever_numbers_are(pipe):
    a = pipe(["a person walks forward"], np.int64(40), steps=np.int64(1),
             guidance=np.float32(1.5), seed=np.int64(3), batch_size=np.int32(1))[0]
    b = pipe(["a person walks forward"], 40, steps=1, guidance=1.5, seed=3, batch_size=1)[0]
    assert a.num_frames == 40 and a.meta["seed"] == 3
    np.testing.assert_array_equal(a.features, b.features)
    assert MaskedSampling(steps=np.int64(3), guidance=np.float32(2.0)).check() is None


@pytest.mark.parametrize("settings,words", [
    (dict(temperature=float("nan")), "temperature must be a finite number"),
    (dict(steps=np.float32(3)), "steps must be an integer >= 1"),
    (dict(batch_size=-2), "batch_size must be an integer >= 1"),
])
def test_bad_masked_settings_are_named(settings, words):
    with pytest.raises(ValueError, match=words):
        MaskedSampling(**settings).check()


def test_an_over_long_prompt_warns_how_much_was_kept():
    from mogeflow.text import MiniLMTextEncoder

    prompt = "a person walks forward and then turns around slowly " * 200
    with pytest.warns(UserWarning) as record:
        MiniLMTextEncoder().encode([prompt, "a person jumps"])
    message = str(record[0].message)
    assert "1 caption(s) exceed the MiniLM text encoder's limit of 64 tokens" in message
    assert f"of {len(prompt)} characters" in message and "kept its first" in message
    kept = int(message.split("kept its first ")[1].split()[0])
    assert 200 < kept < 400, kept  # 64 word pieces of plain English words


def test_a_prompt_over_clips_context_warns_how_much_was_kept():
    """CLIP's tokenizer cuts to its 77-token context silently (OpenAI's raises unless told to
    cut): the encoder counts with the BPE and warns. Word-level ids stand in for the BPE here
    (open_clip and CLIP weights are not installed in CI)."""
    from mogeflow.text.encoders import clip_cut_captions, warn_cut_captions

    def encode(text):
        return [hash(w) for w in text.split(" ") if w]

    long = " ".join(f"w{i}" for i in range(20))  # 20 words + start/end = 22 tokens
    cut = clip_cut_captions([long, "a person jumps"], encode, context=10)
    assert cut == [(long, len("w0 w1 w2 w3 w4 w5 w6 w7 "), 22)]
    with pytest.warns(UserWarning, match=r"1 caption\(s\) exceed the CLIP text encoder's "
                      r"limit of 10 tokens and were cut: 'w0 .*kept its first 24 of 69 "
                      r"characters \(10 of 22 tokens\)"):
        warn_cut_captions(cut, 10, "CLIP")


# --- the command line (item 6): checked before any prior is loaded ---------------------------

def _sample(*args: str, prior: str = "/nonexistent/prior") -> list[str]:
    return ["sample", "a person walks", "--prior", prior, *args]


CLI_CASES = [
    (["--frames", "0"], "--frames 0 frames is outside 24..196"),
    (["--frames", "197"], "--frames 197 frames is outside 24..196"),
    (["--steps", "0"], "--steps must be an integer >= 1, got 0"),
    (["--guidance", "nan"], "--guidance must be a finite number >= 0, got nan"),
    (["--guidance", "-1"], "--guidance must be a finite number >= 0"),
    (["--guidance-interval", "0.8", "0.2"],
     "--guidance-interval must satisfy 0 <= lo < hi <= 1, got (0.8, 0.2)"),
    (["--guidance-interval", "0", "2"], "--guidance-interval must satisfy 0 <= lo < hi <= 1"),
    (["--head-temperature", "0"], "--head-temperature must be > 0, got 0.0"),
    (["--head-temperature", "nan"], "--head-temperature must be a finite number >= 0, got nan"),
    (["--solver", "rk4"], "unknown --solver 'rk4'; choose one of"),
    (["--terminal", "snap"], "unknown --terminal 'snap'; choose one of"),
    (["--seed", str(2**70)], "--seed must be an integer with 0 <= --seed < 2**63"),
    (["--seed", "-1"], "0 <= --seed < 2**63"),
    (["--out", "motion.avi"], "--out must end in one of"),
    (["--out", "/nonexistent/dir/m.npz"], "--out: folder '/nonexistent/dir' does not exist"),
    (["--frames", "abc"], "argument --frames: invalid int value: 'abc'"),
    ([], "--prior: no trained prior at /nonexistent/prior"),
]


def _run_cli(argv, capsys) -> tuple[int, str]:
    try:
        status = cli.main(argv)
    except SystemExit as exit_:
        status = exit_.code
    err = capsys.readouterr().err
    return status, err


@pytest.mark.parametrize("args,words", CLI_CASES,
                         ids=[" ".join(c[0]) or "prior" for c in CLI_CASES])
def test_cli_refuses_bad_arguments_in_one_line(args, words, capsys):
    status, err = _run_cli(_sample(*args), capsys)
    assert status == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert words in err, err


def test_cli_refuses_a_head_temperature_for_a_timeline(tmp_path, capsys):
    timeline = tmp_path / "timeline.tsv"
    timeline.write_text("3\ta person walks forward\n3\ta person jumps\n")
    status, err = _run_cli(["sample", "--timeline", str(timeline), "--prior", "/nonexistent",
                            "--head-temperature", "0.5"], capsys)
    assert status == 2 and err.count("\n") == 1
    assert "--head-temperature applies to one prompt, not to --timeline" in err


def test_cli_refuses_prior_folders_without_config(tmp_path, capsys):
    status, err = _run_cli(_sample(prior=str(tmp_path)), capsys)
    assert status == 2 and err.count("\n") == 1
    assert "holds neither pipeline.json nor a prior config.json" in err
    (tmp_path / "pipeline.json").write_text(json.dumps(
        {"format": "mogeflow-pipeline-1", "prior": "prior", "tokenizer": "tokenizer",
         "defaults": {}}))
    status, err = _run_cli(_sample(prior=str(tmp_path)), capsys)
    assert status == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert str(tmp_path) in err


def test_cli_process_exits_2_without_traceback():
    result = subprocess.run([sys.executable, "-m", "mogeflow.cli", *_sample("--steps", "-3")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr.strip() == "error: --steps must be an integer >= 1, got -3"
