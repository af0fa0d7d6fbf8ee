"""Motion editing: replacement guidance keeps the source exactly where kept; spans, groups,
strength, continuation, seams and every bad input, on the tiny tokenizer and a tiny prior."""

import numpy as np
import pytest
import torch
from flow_fakes import FakeTextEncoder

from mogeflow.eval.seams import seam_spike
from mogeflow.flow.code_captions import CodeCaptionSet
from mogeflow.flow.edit import ReplacementField, replacement_states
from mogeflow.flow.model import preset_config
from mogeflow.flow.prior import load_prior
from mogeflow.flow.train import FlowTrainConfig, train_flow
from mogeflow.motion.motion import Motion
from mogeflow.pipeline import MoGeFlowPipeline, source_codes
from mogeflow.text.encoders import TextEmbedding

STEPS = 4


def _tiny_pipe(dataset, tokenizer, out, **field):
    """A prior trained for 30 steps on the tiny tokenizer's codes of the tiny corpus."""
    sets = [CodeCaptionSet.from_export(
        tokenizer.export_codes(dataset, s, out / f"{s}.npz", progress=False),
        dataset, tokenizer) for s in ("train", "val")]
    config = FlowTrainConfig.for_preset("tiny", field_config=preset_config("tiny", **field),
                                        steps=30, val_every=30, val_batches=1,
                                        checkpoint_every=30)
    prior_dir = train_flow(tokenizer, *sets, config, out / "flow",
                           text_encoder=FakeTextEncoder(), progress=False)
    prior, space, info = load_prior(prior_dir)
    return MoGeFlowPipeline(prior, space, tokenizer, FakeTextEncoder(), info)


@pytest.fixture(scope="module")
def pipe(builtin_tiny, tiny_tokenizer, tmp_path_factory):
    """The tiny preset's prior (codebook head)."""
    return _tiny_pipe(builtin_tiny, tiny_tokenizer, tmp_path_factory.mktemp("edit_prior"))


@pytest.fixture(scope="module")
def linear_pipe(builtin_tiny, tiny_tokenizer, tmp_path_factory):
    """The same with the paper's linear head."""
    return _tiny_pipe(builtin_tiny, tiny_tokenizer, tmp_path_factory.mktemp("edit_linear"),
                      velocity_head="linear")


@pytest.fixture(scope="module")
def position_pipe(builtin_tiny, tiny_tokenizer, tmp_path_factory):
    """The same whose frames also read how far into their clip they are."""
    return _tiny_pipe(builtin_tiny, tiny_tokenizer, tmp_path_factory.mktemp("edit_position"),
                      clip_position=True)


@pytest.fixture(scope="module")
def source(builtin_tiny):
    """A test clip of 120 frames or more."""
    sample = next(s for s in builtin_tiny.split("test") if s.length >= 120)
    return builtin_tiny.motion(sample)


def test_replacement_field_feeds_the_field_the_source_path():
    g = torch.Generator().manual_seed(0)
    x_0, x_1 = torch.randn(2, 5, 3, 4, generator=g), torch.randn(2, 5, 3, 4, generator=g)
    keep = torch.rand(2, 5, 3, generator=g) < 0.5
    seen = []

    def field(x, t, **conditions):
        seen.append((x.clone(), t.clone()))
        return torch.sin(x) + t.view(-1, 1, 1, 1)

    text = TextEmbedding(torch.randn(2, 3, 8, generator=g), torch.ones(2, 3, dtype=torch.bool),
                         torch.randn(2, 8, generator=g))
    states = replacement_states(field, x_0, x_1, keep, text, text.select(torch.tensor([0])),
                                torch.tensor([5, 5]), steps=5, guidance=2.0, solver="heun",
                                strength=0.6)
    assert len(seen) == 2 * 3  # heun: two evaluations per step; ceil(5 * 0.6) = 3 steps
    assert torch.allclose(seen[0][1], torch.full((4,), 0.4))  # starts at t = 1 - strength
    k = keep.repeat(2, 1, 1)
    for x, t in seen:
        tb = t.view(-1, 1, 1, 1)
        path = (1 - tb) * x_0.repeat(2, 1, 1, 1) + tb * x_1.repeat(2, 1, 1, 1)
        torch.testing.assert_close(x[k], path[k])
    assert torch.equal(states[keep], x_1[keep])
    assert not torch.allclose(states[~keep], x_1[~keep])
    # without the final overwrite the kept entries already ride the path to x_1
    rf = ReplacementField(field, x_0, x_1, keep, 0.0)
    v = rf(x_0, torch.zeros(2))
    torch.testing.assert_close(v[keep], (x_1 - x_0)[keep])


def test_group_edit_keeps_the_other_groups_codes(pipe, source, tiny_tokenizer):
    names = tiny_tokenizer.group_names
    edited_names = names[:2]
    out = pipe.edit(source, "a person waves", groups=edited_names, steps=STEPS, seed=1)
    src = source_codes(pipe, source)
    n = len(source.features) // 4
    assert isinstance(out, Motion) and out.num_frames == 4 * n
    assert out.codes.shape == src.shape
    kept = [i for i, g in enumerate(names) if g not in edited_names]
    np.testing.assert_array_equal(out.codes[:, kept], src[:, kept])
    assert (out.codes[:, :2] != src[:, :2]).any()
    assert out.meta["edit"]["groups"] == edited_names and out.meta["edit"]["boundaries"] == []
    # decoding the codes gives the features (nearest terminal)
    decoded = tiny_tokenizer.decode(torch.from_numpy(out.codes)[None])[0].numpy()
    np.testing.assert_allclose(out.features, decoded, atol=1e-5)


def test_span_edit_keeps_frames_outside_and_widens_to_latent_frames(pipe, source):
    out = pipe.edit(source, "a person jumps", frames=(41, 79), steps=STEPS, seed=2)
    src = source_codes(pipe, source)
    info = out.meta["edit"]
    assert info["latent"] == [10, 20] and info["frames"] == [40, 80]
    assert info["boundaries"] == [40, 80]
    np.testing.assert_array_equal(out.codes[:10], src[:10])
    np.testing.assert_array_equal(out.codes[20:], src[20:])
    assert (out.codes[10:20] != src[10:20]).any()
    by_seconds = pipe.edit(source, "a person jumps", seconds=(2.05, 3.95), steps=STEPS, seed=2)
    np.testing.assert_array_equal(by_seconds.codes, out.codes)


def test_editing_everything_is_generation(pipe, source):
    n = len(source.features) // 4 * 4
    out = pipe.edit(source, "a person runs", steps=STEPS, guidance=3.0, seed=5)
    generated, = pipe(["a person runs"], [n], steps=STEPS, guidance=3.0, seed=5)
    np.testing.assert_array_equal(out.codes, generated.codes)
    np.testing.assert_allclose(out.features, generated.features, atol=1e-5)


def test_strength_starts_from_the_source(linear_pipe, source):
    # on the linear head: a light strength is one short Euler step from the source's path.
    # The codebook head's last step lands on its own estimate of the endpoint, which a 30-step
    # prior cannot make yet (it keeps 0.05 of the codes); the trained cpu prior keeps 0.91 at
    # strength 0.05 and 0.41 at 0.3 (8 small test clips, steps 10)
    pipe = linear_pipe
    src = source_codes(pipe, source)
    region = slice(8, 24)

    def same(strength, seed):
        out = pipe.edit(source, "a person kicks", frames=(32, 96), strength=strength,
                   steps=10, seed=seed)
        return float((out.codes[region] == src[region]).mean())

    light = np.mean([same(0.05, s) for s in range(3)])
    full = np.mean([same(1.0, s) for s in range(3)])
    assert light > 0.9 and light > full + 0.2


def test_same_seed_same_edit(pipe, source):
    kwargs = dict(groups=pipe.tokenizer.group_names[-1:], frames=(20, 100), steps=STEPS)
    a = pipe.edit(source, "someone claps", seed=3, **kwargs)
    b = pipe.edit(source, "someone claps", seed=3, **kwargs)
    c = pipe.edit(source, "someone claps", seed=4, **kwargs)
    np.testing.assert_array_equal(a.features, b.features)
    assert not np.array_equal(a.codes, c.codes)


def test_edits_sample_the_field_as_trained_whatever_the_head_temperature(pipe, linear_pipe,
                                                                        source):
    kwargs = dict(groups=pipe.tokenizer.group_names[-1:], frames=(20, 100), steps=STEPS, seed=3)
    plain = pipe.edit(source, "someone claps", **kwargs)
    pipe.defaults.head_temperature = 0.25
    try:
        edited = pipe.edit(source, "someone claps", **kwargs)
        generated = pipe(["someone claps"], [120], steps=STEPS)[0]
    finally:
        pipe.defaults.head_temperature = 1.0
    np.testing.assert_array_equal(edited.features, plain.features)
    assert edited.meta["head_temperature"] == 1.0 and generated.meta["head_temperature"] == 0.25
    with pytest.raises(ValueError, match="needs a prior with the codebook head"):
        linear_pipe(["someone claps"], [120], steps=STEPS, head_temperature=0.5)


def test_a_clip_position_prior_edits_and_continues_as_it_generates(position_pipe, source):
    # a held frame reads its position in the edited clip, as in generation
    assert torch.count_nonzero(position_pipe.prior.field.clip_position.project.weight) > 0
    n = len(source.features) // 4 * 4
    out = position_pipe.edit(source, "a person runs", steps=STEPS, guidance=3.0, seed=5)
    generated, = position_pipe(["a person runs"], [n], steps=STEPS, guidance=3.0, seed=5)
    np.testing.assert_array_equal(out.codes, generated.codes)
    src = source_codes(position_pipe, source)
    longer = position_pipe.continue_motion(source, "then the person turns left", 1.1,
                                           steps=STEPS, seed=0)
    np.testing.assert_array_equal(longer.codes[:len(src)], src)
    assert (longer.codes[len(src):] >= 0).all() and len(longer.codes) == len(src) + 6


@pytest.mark.parametrize("at", ["end", "start"])
def test_continuation_adds_frames_and_keeps_the_source(pipe, source, at):
    src = source_codes(pipe, source)
    n = len(src)
    out = pipe.continue_motion(source, "then the person turns left", 1.1, at=at, steps=STEPS,
                               seed=0)
    assert out.num_frames == 4 * (n + 6)  # 22 frames -> 6 latent frames
    kept = slice(0, n) if at == "end" else slice(6, 6 + n)
    np.testing.assert_array_equal(out.codes[kept], src)
    assert out.meta["edit"]["boundaries"] == [4 * n if at == "end" else 24]
    assert out.meta["edit"]["kind"] == f"continue_{at}"


def test_seam_spike_finds_a_jump(source):
    joints = source.joints.astype(np.float64)
    smooth = seam_spike(joints, joints, [30, 60])
    typical = np.median(np.linalg.norm(np.diff(joints, axis=0), axis=-1).max(-1))
    jumped = joints.copy()
    jumped[60:] += np.array([20 * typical, 0.0, 0.0])
    spiky = seam_spike(joints, jumped, [30, 60])
    assert smooth.shape == (2,) and smooth.max() < 4
    assert spiky[1] > 10 and spiky[0] == pytest.approx(smooth[0])
    with pytest.raises(ValueError, match="outside"):
        seam_spike(joints, joints, [0])
    with pytest.raises(ValueError, match="does not move"):
        seam_spike(np.zeros((10, 22, 3)), joints, [5])


@pytest.mark.parametrize("kwargs, match", [
    (dict(frames=(0, 1000)), "outside the clip"),
    (dict(frames=(-4, 20)), "outside the clip"),
    (dict(seconds=(1.0, 99.0)), "outside the clip"),
    (dict(frames=(40, 40)), "empty"),
    (dict(seconds=(3.0, 2.0)), "empty"),
    (dict(frames=(1.5, 20)), "whole frame"),
    (dict(frames=(0, 20), seconds=(0, 1)), "not both"),
    (dict(frames=40), "pair"),
    (dict(groups=["tail"]), r"unknown group name.*\['tail'\].*groups are"),
    (dict(groups=[]), "empty"),
    (dict(strength=0.0), "strength"),
    (dict(strength=1.5), "strength"),
    (dict(steps=0), "steps"),
    (dict(guidance=-1.0), "guidance"),
    (dict(solver="rk4"), "solver"),
    (dict(terminal="soft"), "terminal"),
    (dict(seed=1.5), "seed"),
])
def test_bad_edit_input(pipe, source, kwargs, match, monkeypatch):
    def no_compute(*args, **kw):
        raise AssertionError("computed before checking the input")

    monkeypatch.setattr(pipe.tokenizer, "encode", no_compute)
    with pytest.raises(ValueError, match=match):
        pipe.edit(source, "a person waves", **kwargs)


def test_bad_source_and_prompt(pipe, source):
    with pytest.raises(ValueError, match="Motion"):
        pipe.edit(source.joints, "a person waves")
    with pytest.raises(ValueError, match="prompt"):
        pipe.edit(source, None)
    short = Motion.from_features(source.features[:30])
    with pytest.raises(ValueError, match="30 frames"):
        pipe.edit(short, "a person waves")
    fast = Motion(joints=source.joints, features=source.features, fps=30.0)
    with pytest.raises(ValueError, match="fps"):
        pipe.edit(fast, "a person waves")


@pytest.mark.parametrize("extra, at, match", [
    (0, "end", "positive"), (-1.0, "end", "positive"), (float("nan"), "end", "positive"),
    (30.0, "end", "at most"), (1.0, "middle", "at must be"),
])
def test_bad_continuation(pipe, source, extra, at, match):
    with pytest.raises(ValueError, match=match):
        pipe.continue_motion(source, "then walks", extra, at=at)


def _gif_frame_count(output) -> int:
    import base64
    import io

    import imageio.v3 as iio

    data = output["data"]["image/gif"]
    raw = base64.b64decode(data) if isinstance(data, str) else data
    return iio.imread(io.BytesIO(raw), index=None).shape[0]


@pytest.fixture
def panel_parts(pipe, builtin_tiny):
    from mogeflow.viz import MatplotlibRenderer
    from mogeflow.viz.edit_panel import LAST_GENERATED, EditPanel
    from mogeflow.viz.widgets import SamplerApp

    renderer = MatplotlibRenderer(width=64, height=64)
    sampler = SamplerApp(pipe, renderer=renderer)
    panel = EditPanel(pipe, dataset=builtin_tiny, count=2, sampler=sampler, renderer=renderer,
                      step=8)
    return panel, sampler, LAST_GENERATED


def test_edit_panel_headless(panel_parts, pipe):
    panel, _, _ = panel_parts
    names = pipe.tokenizer.group_names
    assert list(panel.groups) == names and len(panel.source.options) == 3
    source = panel.chosen()
    duration = len(source.features) // 4 * 4 / 20
    assert panel.span.max == pytest.approx(duration)
    panel.span.value = (1.0, 2.0)
    for name in names[2:]:
        panel.groups[name].value = False
    panel.prompt.value = "a person waves"
    panel.steps.value = STEPS
    panel.splice.value = True
    panel.button.click()
    assert panel.last_error is None, panel.status.value
    assert "mogeflow-success" in panel.status.value
    edited = panel.edited
    assert edited.meta["edit"]["frames"] == [20, 40]
    assert edited.meta["edit"]["groups"] == names[:2] and edited.meta["edit"]["splice"]
    src = source_codes(pipe, source)
    np.testing.assert_array_equal(edited.codes[:, 2:], src[:, 2:])
    np.testing.assert_array_equal(edited.codes[:5], src[:5])
    gif, = panel.output.outputs
    assert _gif_frame_count(gif) == -(-edited.num_frames // 8)


def test_edit_panel_reports_errors_and_uses_the_sampler(panel_parts, source):
    panel, sampler, last = panel_parts
    for box in panel.groups.values():
        box.value = False
    assert panel.run() is None
    assert "mogeflow-error" in panel.status.value and "tick" in panel.status.value
    assert "Traceback" not in panel.status.value and panel.output.outputs == ()
    panel.source.value = last
    assert panel.run() is None and "sample one first" in panel.status.value
    sampler.motions = [source]
    panel.source.value = last
    panel.groups[next(iter(panel.groups))].value = True
    panel.steps.value = STEPS
    assert panel.run() is not None and panel.source_motion is source
    assert panel.span.max == pytest.approx(len(source.features) // 4 * 4 / 20)
    tabs = type(panel).with_sampler(sampler, panel.pipeline, renderer=panel.renderer)
    assert tabs.children[0] is sampler.widget and tabs.children[1] is tabs.panel.widget
    assert tabs.get_title(1) == "Edit" and tabs.panel.source.options == (last,)


def test_edit_panel_continues_a_motion(panel_parts, pipe):
    panel, _, _ = panel_parts
    source = panel.chosen()
    n = len(source_codes(pipe, source))
    assert panel.extra.max == pytest.approx((196 - 4 * n) / 20) and panel.extra.disabled
    panel.mode.value = "prefix before"
    assert not panel.extra.disabled and panel.span.disabled and panel.strength.disabled
    assert all(box.disabled for box in panel.groups.values())
    for box in panel.groups.values():
        box.value = False  # ignored: continuation generates every group of the new frames
    panel.extra.value = 1.0
    panel.prompt.value = "a person steps forward, then stands"
    panel.steps.value = STEPS
    panel.splice.value = False
    panel.button.click()
    assert panel.last_error is None, panel.status.value
    edited = panel.edited
    assert edited.meta["edit"]["kind"] == "continue_start"
    assert edited.num_frames == 4 * (n + 5)
    np.testing.assert_array_equal(edited.codes[5:], source_codes(pipe, source))
    gif, = panel.output.outputs
    assert _gif_frame_count(gif) == -(-edited.num_frames // 8)
    panel.extra.value = panel.extra.max
    panel.mode.value = "continue after"
    panel.steps.value = STEPS
    assert panel.run() is not None and panel.edited.num_frames == 196
    panel.mode.value = "regenerate"
    assert panel.extra.disabled and not panel.span.disabled


def test_span_of_an_uncropped_clip(pipe, source):
    odd = Motion.from_features(source.features[:122])  # encoded: the first 120 frames
    out = pipe.edit(odd, "a person jumps", frames=(100, 122), steps=STEPS, seed=0)
    assert out.num_frames == 120 and out.meta["edit"]["latent"] == [25, 30]
    assert out.meta["edit"]["boundaries"] == [100]
    with pytest.raises(ValueError, match="not encoded"):
        pipe.edit(odd, "a person jumps", frames=(120, 122))


def test_splice_keeps_the_kept_body_parts_exactly(pipe, source, tiny_tokenizer):
    part = tiny_tokenizer.partition
    edited = [n for n, joints in zip(part.names, part.joints, strict=True) if 0 not in joints]
    kept_joints = sorted(j for n, joints in zip(part.names, part.joints, strict=True)
                         if n not in edited for j in joints)
    plain = pipe.edit(source, "a person waves", groups=edited[:2], steps=STEPS, seed=1)
    spliced = pipe.edit(source, "a person waves", groups=edited[:2], steps=STEPS, seed=1,
                   splice=True)
    np.testing.assert_array_equal(spliced.codes, plain.codes)
    cropped = Motion.from_features(source.features[:plain.num_frames])
    np.testing.assert_allclose(spliced.joints[:, kept_joints], cropped.joints[:, kept_joints],
                               atol=1e-4)
    assert not np.allclose(plain.joints[:, kept_joints], cropped.joints[:, kept_joints],
                           atol=1e-3)
    dims = [d for i, n in enumerate(part.names) if n in edited[:2] for d in part.dims[i]]
    np.testing.assert_array_equal(spliced.features[:, dims], plain.features[:, dims])
    longer = pipe.continue_motion(source, "then walks", 0.4, steps=STEPS, splice=True)
    np.testing.assert_array_equal(longer.features[:plain.num_frames], cropped.features)
    with pytest.raises(ValueError, match="splice"):
        pipe.edit(source, "a person waves", splice="yes")


def test_splice_fades_into_an_edited_span(pipe, source, tiny_tokenizer):
    part = tiny_tokenizer.partition
    group = part.names[-1]
    dims = part.dims[-1]
    kwargs = dict(frames=(40, 80), groups=[group], steps=STEPS, seed=2)
    plain = pipe.edit(source, "a person waves", **kwargs)
    spliced = pipe.edit(source, "a person waves", splice=True, **kwargs)
    src = source.features[:plain.num_frames]
    for frame, w in ((40, 0.2), (43, 0.8), (76, 0.8), (79, 0.2), (44, 1.0), (60, 1.0)):
        np.testing.assert_allclose(spliced.features[frame, dims],
                                   w * plain.features[frame, dims] + (1 - w) * src[frame, dims],
                                   rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(spliced.features[:40], src[:40])
    np.testing.assert_array_equal(spliced.features[80:], src[80:])
