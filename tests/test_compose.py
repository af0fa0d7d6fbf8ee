"""Composition: timelines longer than the prior's 196 frames through the editing ODE, on the
tiny tokenizer and a tiny prior; the window plan, continuity across segments, held context,
bad timelines, `mogeflow sample --timeline` and the sampler's timeline editor."""

import numpy as np
import pytest
import torch
from test_edit import _tiny_pipe

from mogeflow import cli
from mogeflow.flow.compose import WINDOW, compose_codes, plan_timeline, window_seed
from mogeflow.motion.kinematics import facing_direction
from mogeflow.motion.motion import Motion
from mogeflow.motion.skeleton import HUMANML3D

STEPS = 3
TIMELINE = [("a person walks forward", 8.0), ("a person jumps in place", 7.0),
            ("a person turns left", 9.0), ("a person runs forward", 8.0)]


@pytest.fixture(scope="module")
def pipe(builtin_tiny, tiny_tokenizer, tmp_path_factory):
    return _tiny_pipe(builtin_tiny, tiny_tokenizer, tmp_path_factory.mktemp("compose_prior"))


@pytest.fixture(scope="module")
def composed(pipe):
    return pipe.compose(TIMELINE, transition_seconds=1.0, steps=STEPS, seed=0)


def test_plan_covers_the_timeline_in_windows_the_prior_can_generate():
    plan = plan_timeline(TIMELINE, 20.0, transition_seconds=1.0, context_seconds=2.0)
    assert plan.segments == ((0, 40), (40, 75), (75, 120), (120, 160))
    assert plan.boundaries == [40, 75, 120] and plan.num_latent == 160
    assert plan.transitions() == [(38, 43), (73, 78), (118, 123)]
    generated = np.zeros(plan.num_latent, dtype=int)
    for w in plan.windows:
        assert w.end - w.start <= WINDOW and w.start <= w.edit[0] < w.edit[1] <= w.end
        if w.to_prompt is None:
            generated[w.edit[0]:w.edit[1]] += 1
            # the context before a new stretch is the 10 latent frames already generated
            assert w.edit[0] - w.start == (10 if w.edit[0] else 0)
            a, b = plan.segments[w.prompt]
            assert a <= w.edit[0] and w.edit[1] <= b
        else:
            assert w.to_prompt == w.prompt + 1 and w.start < w.edit[0] and w.edit[1] < w.end
    np.testing.assert_array_equal(generated, 1)  # pass 1 generates every frame once
    weight = plan.windows[-1].blend_weight()
    assert weight[0] == 0 and weight[-1] == 1 and bool((weight.diff() >= 0).all())


def test_a_row_longer_than_the_prior_is_generated_in_overlapping_windows():
    plan = plan_timeline([("a person walks in a circle", 30.0), ("a person waves", 2.0)],
                         20.0, transition_seconds=2.0, context_seconds=2.0)
    first = [(w.start, w.end, w.edit) for w in plan.windows if w.prompt == 0 and
             w.to_prompt is None]
    assert first == [(0, 49, (0, 49)), (39, 88, (49, 88)), (78, 127, (88, 127)),
                     (117, 150, (127, 150))]
    (start, end, edit), = [(w.start, w.end, w.edit) for w in plan.windows
                           if w.to_prompt is not None]
    assert edit == (145, 155) and (start, end) == (135, 160)


def test_compose_codes_holds_what_each_window_keeps():
    plan = plan_timeline(TIMELINE, 20.0, transition_seconds=2.0)
    seen = []

    def run_window(codes, keep, window, noise_seed):
        # every held entry was generated before this window
        assert bool((codes[keep] >= 0).all())
        seen.append(noise_seed)
        k = len(seen)
        return torch.full_like(codes, k), torch.full((*codes.shape, 4), float(k))

    codes, inputs = compose_codes(plan, 3, 4, run_window, seed=7)
    assert seen == [window_seed(7, k) for k in range(len(plan.windows))]
    expected = np.zeros(plan.num_latent, dtype=int)
    for k, w in enumerate(plan.windows, start=1):
        expected[w.edit[0]:w.edit[1]] = k
    np.testing.assert_array_equal(codes.numpy(), np.repeat(expected[:, None], 3, 1))
    np.testing.assert_array_equal(inputs[..., 0].numpy(), codes.numpy())


def test_compose_makes_one_long_motion(composed, pipe):
    m = composed
    assert isinstance(m, Motion) and m.num_frames == 32 * 20 and m.duration == pytest.approx(32)
    assert m.codes.shape == (160, pipe.tokenizer.num_groups) and (m.codes >= 0).all()
    info = m.meta["compose"]
    assert info["boundaries"] == [160, 300, 480]
    assert [s["frames"] for s in info["segments"]] == [[0, 160], [160, 300], [300, 480],
                                                      [480, 640]]
    assert m.text == " | ".join(p for p, _ in TIMELINE)
    assert info["foot_lock"] is True
    decoded = pipe.tokenizer.decode(torch.from_numpy(m.codes)[None])[0].numpy()
    # the foot lock rewrites only the root and local velocity dims of the transitions' steps
    relocked = np.zeros(m.features.shape, dtype=bool)
    for a, b in info["transitions"]:
        relocked[a:b, 1:3] = relocked[a:b, 193:259] = True
    np.testing.assert_allclose(m.features[~relocked], decoded[~relocked], atol=1e-4)


def test_foot_lock_holds_planted_feet_over_the_transitions(pipe, composed):
    unlocked = pipe.compose(TIMELINE, transition_seconds=1.0, steps=STEPS, seed=0,
                            foot_lock=False)
    assert unlocked.meta["compose"]["foot_lock"] is False
    np.testing.assert_array_equal(unlocked.codes, composed.codes)
    decoded = pipe.tokenizer.decode(torch.from_numpy(unlocked.codes)[None])[0].numpy()
    np.testing.assert_allclose(unlocked.features, decoded, atol=1e-4)
    feet = [*HUMANML3D.left_foot, *HUMANML3D.right_foot]
    steps = np.zeros(composed.num_frames - 1, dtype=bool)
    for a, b in composed.meta["compose"]["transitions"]:
        steps[a:b] = True
    planted = (unlocked.features[:-1, 259:263] > 0.5) & \
        (unlocked.joints[:-1, feet, 1] <= 0.05) & steps[:, None]
    assert planted.any(), "no planted foot in the transitions: the test shows nothing"

    def slide(m):
        step = np.diff(m.joints[:, feet].astype(np.float64), axis=0)
        return np.linalg.norm(step[..., [0, 2]], axis=-1)[planted]

    assert slide(composed).mean() < 0.5 * slide(unlocked).mean()
    # outside the transitions the motion is the unlocked one up to a horizontal offset
    away = np.flatnonzero(~steps)[:-1]
    np.testing.assert_allclose(np.diff(composed.joints[away], axis=0)[..., 1],
                               np.diff(unlocked.joints[away], axis=0)[..., 1], atol=1e-5)
    with pytest.raises(ValueError, match="foot_lock must be True or False"):
        pipe.compose(TIMELINE, foot_lock="yes")


def test_root_and_facing_carry_on_across_segments(composed):
    joints = composed.joints.astype(np.float64)
    root = joints[:, 0, [0, 2]]
    root_step = np.linalg.norm(np.diff(root, axis=0), axis=-1)
    yaw = np.unwrap(np.arctan2(*facing_direction(joints, HUMANML3D)[:, [0, 2]].T))
    yaw_step = np.abs(np.diff(yaw))
    for b in composed.meta["compose"]["boundaries"]:
        near = slice(b - 2, b + 1)
        assert root_step[near].max() <= 3 * np.median(root_step) + 1e-3
        assert yaw_step[near].max() <= 3 * np.median(yaw_step) + 0.02
    # each segment starts where the previous one ended, not back at the origin
    starts = np.array([root[b] for b in composed.meta["compose"]["boundaries"]])
    assert np.linalg.norm(starts - root[0], axis=-1).min() > 0.05


def test_held_context_and_kept_codes_stay(pipe, composed):
    plain = pipe.compose(TIMELINE, transition_seconds=0.0, steps=STEPS, seed=0)
    info = composed.meta["compose"]
    outside = np.ones(len(plain.codes), dtype=bool)
    for a, b in info["transitions"]:
        outside[a // 4:b // 4] = False
    assert not outside.all()
    # the transition pass changes only the transition spans
    np.testing.assert_array_equal(composed.codes[outside], plain.codes[outside])
    assert (composed.codes[~outside] != plain.codes[~outside]).any()
    # the first window has no context: it is the first prompt generated alone, same noise
    alone, = pipe([TIMELINE[0][0]], [160], steps=STEPS, seed=window_seed(0, 0))
    np.testing.assert_array_equal(plain.codes[:40], alone.codes)
    # the same timeline and seed give the same motion; another seed another one
    again = pipe.compose(TIMELINE, transition_seconds=1.0, steps=STEPS, seed=0)
    np.testing.assert_array_equal(again.features, composed.features)
    other = pipe.compose(TIMELINE, transition_seconds=1.0, steps=STEPS, seed=1)
    assert not np.array_equal(other.codes, composed.codes)


def test_a_clip_position_prior_composes_from_its_held_context(builtin_tiny, tiny_tokenizer,
                                                            tmp_path):
    # each window is a clip of its own to the prior: positions restart at every window
    pipe = _tiny_pipe(builtin_tiny, tiny_tokenizer, tmp_path, clip_position=True)
    timeline = TIMELINE[:2]
    plain = pipe.compose(timeline, transition_seconds=0.0, steps=STEPS, seed=0)
    alone, = pipe([timeline[0][0]], [160], steps=STEPS, seed=window_seed(0, 0))
    np.testing.assert_array_equal(plain.codes[:40], alone.codes)
    blended = pipe.compose(timeline, transition_seconds=1.0, steps=STEPS, seed=0)
    (a, b), = blended.meta["compose"]["transitions"]
    outside = np.ones(len(plain.codes), dtype=bool)
    outside[a // 4:b // 4] = False
    np.testing.assert_array_equal(blended.codes[outside], plain.codes[outside])
    again = pipe.compose(timeline, transition_seconds=1.0, steps=STEPS, seed=0)
    np.testing.assert_array_equal(again.features, blended.features)


def test_transition_guidance_changes_only_the_transitions(pipe, composed):
    assert composed.meta["compose"]["transition_guidance"] == 1.0
    assert pipe.settings().guidance != 1.0  # else the comparison below shows nothing
    strong = pipe.compose(TIMELINE, transition_seconds=1.0, steps=STEPS, seed=0,
                          transition_guidance=None)
    assert strong.meta["compose"]["transition_guidance"] == pipe.settings().guidance
    outside = np.ones(len(composed.codes), dtype=bool)
    for a, b in composed.meta["compose"]["transitions"]:
        outside[a // 4:b // 4] = False
    np.testing.assert_array_equal(strong.codes[outside], composed.codes[outside])
    assert (strong.codes[~outside] != composed.codes[~outside]).any()
    # None follows the call's guidance
    explicit = pipe.compose(TIMELINE, transition_seconds=1.0, steps=STEPS, seed=0,
                            transition_guidance=pipe.settings().guidance)
    np.testing.assert_array_equal(explicit.codes, strong.codes)
    with pytest.raises(ValueError, match="transition_guidance must be a finite number"):
        pipe.compose(TIMELINE, transition_guidance=-1.0)


@pytest.mark.parametrize("timeline, kwargs, match", [
    ([], {}, "timeline is empty"),
    ("a person walks", {}, "list of"),
    ([("a person walks", 0.0)], {}, r"timeline\[0\].*positive"),
    ([("a", 3.0), ("b", -1.0)], {}, r"timeline\[1\] \('b'\): seconds must be a positive"),
    ([("a", 3.0), ("b", float("nan"))], {}, r"timeline\[1\]"),
    ([("a", 3.0), ("b", 1.0)], {"transition_seconds": 2.0},
     r"timeline\[1\] \('b'\) lasts 1 s, shorter than the transition"),
    ([("a", 3.0), (None, 3.0)], {}, r"timeline\[1\]: the prompt must be a string"),
    ([("a", 3.0), ("b",)], {}, r"timeline\[1\] must be a \(prompt, seconds\) pair"),
    ([("a", 3.0), ("b", "3")], {}, r"timeline\[1\]"),
    ([("a", 3.0)], {"transition_seconds": 10.0}, "leaves no held frame"),
    ([("a", 3.0)], {"transition_seconds": -1.0}, "transition_seconds"),
    ([("a", 3.0)], {"context_seconds": 0.0}, "context_seconds"),
    ([("a", 3.0)], {"context_seconds": 6.0}, "context_seconds"),
    ([("a", 3.0)], {"steps": 0}, "steps"),
    ([("a", 3.0)], {"seed": -1}, "seed"),
])
def test_bad_timelines_are_named(pipe, timeline, kwargs, match, monkeypatch):
    def no_compute(*args, **kw):
        raise AssertionError("computed before checking the input")

    monkeypatch.setattr(pipe.text_encoder, "encode", no_compute)
    with pytest.raises(ValueError, match=match):
        pipe.compose(timeline, **kwargs)


def _run_cli(argv, capsys) -> tuple[int, str, str]:
    try:
        status = cli.main(argv)
    except SystemExit as exit_:
        status = exit_.code
    out, err = capsys.readouterr()
    return status, out, err


def test_sample_timeline_through_the_cli(pipe, tmp_path, capsys, monkeypatch):
    from mogeflow.pipeline import MoGeFlowPipeline

    prior = tmp_path / "prior"
    prior.mkdir()
    (prior / "config.json").write_text("{}")
    monkeypatch.setattr(MoGeFlowPipeline, "from_pretrained", classmethod(lambda cls, d: pipe))
    timeline = tmp_path / "timeline.tsv"
    timeline.write_text("12\ta person walks forward\n\n10.4\ta person jumps\n9.6\ta person "
                        "sits down\n")
    out = tmp_path / "long.npz"
    status, printed, err = _run_cli(["sample", "--timeline", str(timeline), "--prior",
                                     str(prior), "--out", str(out), "--steps", "2"], capsys)
    assert status == 0, err
    m = Motion.load(out)
    assert m.num_frames == 640 and "640 frames, 32.0 s" in printed
    assert m.meta["compose"]["boundaries"] == [240, 448]

    def refused(text, *extra):
        timeline.write_text(text)
        status, _, err = _run_cli(["sample", *extra, "--timeline", str(timeline), "--prior",
                                   str(prior), "--out", str(out)], capsys)
        assert status == 2 and err.count("\n") == 1 and "Traceback" not in err
        return err

    assert f"{timeline} line 2: expected 'seconds<TAB>prompt'" in refused("3\twalk\n3 jump\n")
    assert "line 1: seconds 'abc' is not a number" in refused("abc\twalk\n")
    assert "line 1: seconds must be a positive" in refused("-2\twalk\n")
    assert "holds no timeline rows" in refused("\n\n")
    assert "shorter than the transition" in refused("3\twalk\n1\tjump\n")
    assert "not both" in refused("3\twalk\n", "a person waves")
    assert "--frames does not apply" in refused("3\twalk\n", "--frames", "80")


def _gif_frames(output) -> int:
    import base64
    import io

    import imageio.v3 as iio

    data = output["data"]["image/gif"]
    raw = base64.b64decode(data) if isinstance(data, str) else data
    return iio.imread(io.BytesIO(raw), index=None).shape[0]


def test_timeline_editor_headless(pipe, tmp_path):
    from mogeflow.viz import MatplotlibRenderer
    from mogeflow.viz.edit_panel import EditPanel
    from mogeflow.viz.timeline_panel import TimelinePanel
    from mogeflow.viz.widgets import SamplerApp

    renderer = MatplotlibRenderer(width=48, height=48)
    panel = TimelinePanel(pipe, rows=[("a person walks forward", 12.0),
                                      ("a person jumps", 10.0)],
                          renderer=renderer, out_dir=tmp_path, step=16)
    assert len(panel.rows) == 2 and "2 row(s), 22.0 s" in panel.total.value
    panel.add_button.click()
    new = panel.rows[-1]
    assert new.prompt.value == "" and panel.row_box.children[-1] is new.box
    panel.button.click()  # an empty prompt is refused, naming the row
    assert panel.motion is None and "row 3 has no prompt" in panel.status.value
    assert "mogeflow-error" in panel.status.value and panel.output.outputs == ()
    new.prompt.value, new.seconds.value = "a person sits down", 10.0
    new.up.click()  # reorder: the new row becomes the second
    assert [r.prompt.value for r in panel.rows] == ["a person walks forward",
                                                    "a person sits down", "a person jumps"]
    assert panel.rows[0].up.disabled and panel.rows[-1].down.disabled
    panel.rows[0].down.click()
    assert panel.rows[1].prompt.value == "a person walks forward"
    panel.rows[1].remove.click()
    assert [r.prompt.value for r in panel.rows] == ["a person sits down", "a person jumps"]
    panel.add_row("a person turns left", 12.0)
    panel.steps.value, panel.transition.value = STEPS, 1.0
    motion = panel.run()
    assert panel.last_error is None, panel.status.value
    assert motion.num_frames == 640 and "mogeflow-success" in panel.status.value
    assert motion.meta["compose"]["boundaries"] == [200, 400]
    assert [s["prompt"] for s in motion.meta["compose"]["segments"]] == [
        "a person sits down", "a person jumps", "a person turns left"]
    gif, = panel.output.outputs
    assert _gif_frames(gif) == 640 // 16
    assert sorted(panel.files) == ["bvh", "mp4", "npy"]
    assert all(p.is_file() and p.parent == tmp_path for p in panel.files.values())
    assert panel.downloads.value.count("<a download") == 3
    np.testing.assert_allclose(np.load(panel.files["npy"]), motion.joints, atol=1e-5)
    for _ in range(3):
        panel.rows[0].remove.click()
    assert panel.run() is None and "timeline is empty" in panel.status.value
    sampler = SamplerApp(pipe, renderer=renderer)
    tabs = TimelinePanel.with_sampler(sampler, pipe, renderer=renderer)
    assert tabs.get_title(0) == "Sample" and tabs.get_title(1) == "Timeline"
    both = tabs.timeline.add_to(EditPanel.with_sampler(sampler, pipe, renderer=renderer))
    assert [both.get_title(i) for i in range(3)] == ["Sample", "Edit", "Timeline"]


def test_continuous_terminal_composes_the_same_codes(pipe, composed):
    smooth = pipe.compose(TIMELINE, transition_seconds=1.0, steps=STEPS, seed=0,
                          terminal="continuous")
    assert smooth.num_frames == composed.num_frames
    assert smooth.meta["terminal"] == "continuous"
    # the terminal changes what is decoded, not the states: every window sees the same codes
    np.testing.assert_array_equal(smooth.codes, composed.codes)
    assert not np.allclose(smooth.features, composed.features)
