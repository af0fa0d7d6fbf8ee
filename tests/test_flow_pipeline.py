"""The pipeline on a tiny trained prior: determinism, terminals, lengths, I/O, bad input."""

import numpy as np
import pytest
import torch
from flow_fakes import FakeTokenizer, code_caption_set

from mogeflow.fingerprint import FingerprintMismatch
from mogeflow.flow.model import preset_config
from mogeflow.flow.train import FlowTrainConfig, train_flow
from mogeflow.motion.motion import Motion
from mogeflow.pipeline import MoGeFlowPipeline
from mogeflow.text import MiniLMTextEncoder

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("prior")
    tok = FakeTokenizer()
    config = FlowTrainConfig.for_preset("tiny", steps=200, batch_size=16, lr=3e-3,
                                        val_every=200, checkpoint_every=200)
    prior_dir = train_flow(tok, code_caption_set(tok, 32, max_frames=24),
                           code_caption_set(tok, 8, seed=1, max_frames=24),
                           config, out, text_encoder=MiniLMTextEncoder(), progress=False)
    tok_dir = out / "tokenizer"
    tok_dir.mkdir()
    (tok_dir / "weights.bin").write_bytes(b"fake tokenizer folder")
    pipe = MoGeFlowPipeline.from_pretrained(prior_dir, tokenizer=tok)
    pipe.tokenizer_dir = tok_dir
    return pipe, tok


def test_prior_learned_the_text(trained):
    pipe, _ = trained
    jump, walk = pipe(["a person jumps up", "a person walks forward"], [80, 80], steps=10,
                      guidance=2.0, seed=0)
    # training clips: jump captions use codes 64..127, walk captions 0..63
    assert (jump.codes >= 64).mean() > 0.8
    assert (walk.codes < 64).mean() > 0.8


def test_a_guidance_interval_changes_only_the_guided_steps(trained):
    pipe, _ = trained
    prompts, call = ["a person jumps up", "a person walks forward"], dict(steps=4, seed=0)
    everywhere = pipe(prompts, [80, 80], guidance=3.0, **call)
    default = pipe(prompts, [80, 80], guidance=3.0, guidance_interval=(0.0, 1.0), **call)
    nowhere = pipe(prompts, [80, 80], guidance=3.0, guidance_interval=(0.9, 1.0), **call)
    conditional = pipe(prompts, [80, 80], guidance=1.0, **call)
    late = pipe(prompts, [80, 80], guidance=3.0, guidance_interval=(0.5, 1.0), **call)
    for a, b, c, d, e in zip(everywhere, default, nowhere, conditional, late, strict=True):
        np.testing.assert_array_equal(a.features, b.features)
        # 4 Euler steps evaluate t = 0, .25, .5, .75: none inside (0.9, 1)
        np.testing.assert_allclose(c.features, d.features, atol=1e-5)
        assert not np.allclose(e.features, a.features) and not np.allclose(e.features, d.features)
        assert e.meta["guidance_interval"] == (0.5, 1.0)


def test_the_head_temperature_changes_the_draw_and_is_recorded(trained):
    pipe, _ = trained
    prompts, call = ["a person jumps up", "a person walks forward"], dict(steps=4, seed=0)
    plain = pipe(prompts, [80, 80], **call)
    one = pipe(prompts, [80, 80], head_temperature=1.0, **call)
    sharp = pipe(prompts, [80, 80], head_temperature=0.25, **call)
    for a, b, c in zip(plain, one, sharp, strict=True):
        np.testing.assert_array_equal(a.features, b.features)
        assert not np.allclose(a.features, c.features)
        assert c.meta["head_temperature"] == 0.25 and a.meta["head_temperature"] == 1.0


def test_motions_are_typed_and_deterministic(trained):
    pipe, tok = trained
    prompts = ["a person jumps up", "someone strolls ahead", ""]
    a = pipe(prompts, [40, 101, 196], steps=4, seed=3)
    b = pipe(prompts, [40, 101, 196], steps=4, seed=3, batch_size=1)
    c = pipe(prompts, [40, 101, 196], steps=4, seed=4)
    for m, frames in zip(a, (40, 100, 196), strict=True):
        assert isinstance(m, Motion)
        assert m.features.shape == (frames, 263) and m.joints.shape == (frames, 22, 3)
        assert m.codes.shape == (frames // 4, 6) and m.codes.dtype == np.int64
        assert m.meta["steps"] == 4 and m.meta["length_source"] == "given"
    assert [m.text for m in a] == prompts
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x.features, y.features, atol=1e-4)
    assert not np.allclose(a[0].features, c[0].features)


def test_nearest_terminal_decodes_valid_codes(trained):
    pipe, tok = trained
    near, = pipe(["a person jumps up"], [80], steps=6, seed=1, terminal="nearest")
    cont, = pipe(["a person jumps up"], [80], steps=6, seed=1, terminal="continuous")
    assert near.codes.min() >= 0 and near.codes.max() < tok.num_codes
    decoded = tok.decode(torch.from_numpy(near.codes)[None])[0].numpy()
    np.testing.assert_allclose(near.features, decoded, atol=1e-5)
    np.testing.assert_array_equal(near.codes, cont.codes)
    assert not np.allclose(near.features, cont.features)


@pytest.mark.parametrize("solver", ["euler", "heun", "midpoint"])
def test_every_solver_and_guidance_one(trained, solver):
    pipe, _ = trained
    m, = pipe(["someone hops"], 60, steps=3, guidance=1.0, solver=solver, seed=0)
    assert m.features.shape == (60, 263) and np.isfinite(m.features).all()


def test_predicted_lengths(trained):
    pipe, _ = trained
    motions = pipe(["a person jumps up", ""], steps=2, seed=0)
    for m in motions:
        assert 40 <= m.num_frames <= 196 and m.num_frames % 4 == 0
        assert m.meta["length_source"] == "predicted"


def test_generate_fn_signature(trained):
    pipe, _ = trained
    out = pipe.generate_fn(["a person walks forward", "someone hops"], np.array([64, 90]), 7,
                           steps=2)
    assert [f.shape for f in out] == [(64, 263), (88, 263)]
    assert all(f.dtype == np.float32 for f in out)


def test_save_and_load_round_trip(trained, tmp_path):
    pipe, tok = trained
    pipe.save_pretrained(tmp_path / "pipe")
    assert (tmp_path / "pipe" / "tokenizer" / "weights.bin").exists()
    again = MoGeFlowPipeline.from_pretrained(tmp_path / "pipe", tokenizer=tok)
    a, = pipe(["a person jumps up"], [72], steps=3, seed=2)
    b, = again(["a person jumps up"], [72], steps=3, seed=2)
    np.testing.assert_array_equal(a.features, b.features)
    # the tiny preset's codebook head: its codebooks travel with the weights (the loaded
    # buffer is the frozen codebooks in the flow's space, not the zeros it is built with)
    assert again.prior.field.config.velocity_head == "codebook"
    torch.testing.assert_close(again.prior.field.codebooks, again.space.flow_codebooks(tok))
    assert again.prior.field.codebooks.abs().sum() > 0
    with pytest.raises(FingerprintMismatch, match="tokenizer"):
        MoGeFlowPipeline.from_pretrained(tmp_path / "pipe", tokenizer=FakeTokenizer(seed=9))


class _CountingEncoder:
    def __init__(self, encoder):
        self.encoder, self.calls = encoder, 0

    def __getattr__(self, name):
        return getattr(self.encoder, name)

    def encode(self, captions):
        self.calls += 1
        return self.encoder.encode(captions)


@pytest.mark.parametrize("kwargs,match", [
    (dict(prompts=None), "prompts"),
    (dict(prompts=["ok", 3]), "prompts\\[1\\]"),
    (dict(prompts=[]), "empty"),
    (dict(lengths=[39]), "outside"),
    (dict(lengths=[197]), "outside"),
    (dict(lengths=[60, 60]), "entries"),
    (dict(lengths=[60.5]), "whole number"),
    (dict(steps=0), "steps"),
    (dict(guidance=-1.0), "guidance"),
    (dict(guidance=float("nan")), "guidance"),
    (dict(solver="rk4"), "solver"),
    (dict(terminal="snap"), "terminal"),
    (dict(seed="zero"), "seed"),
    (dict(guidance_interval=(0.8, 0.2)), "guidance_interval"),
    (dict(guidance_interval=(0.0, 1.5)), "guidance_interval"),
    (dict(guidance_interval=0.5), "guidance_interval"),
    (dict(head_temperature=0.0), "head_temperature must be > 0"),
    (dict(head_temperature=-0.5), "head_temperature"),
    (dict(head_temperature=float("nan")), "head_temperature"),
])
def test_bad_input_fails_before_compute(trained, kwargs, match):
    pipe, _ = trained
    counting = _CountingEncoder(pipe.text_encoder)
    original, pipe.text_encoder = pipe.text_encoder, counting
    try:
        call = dict(prompts=["a person walks forward"], lengths=[60], steps=2)
        call.update(kwargs)
        with pytest.raises(ValueError, match=match):
            pipe(call.pop("prompts"), call.pop("lengths"), **call)
        assert counting.calls == 0
    finally:
        pipe.text_encoder = original


def test_the_papers_linear_head_learns_the_text_too(tmp_path):
    tok = FakeTokenizer()
    field = preset_config("tiny", velocity_head="linear")
    config = FlowTrainConfig.for_preset("tiny", field_config=field, steps=200, batch_size=16,
                                        lr=3e-3, val_every=200, checkpoint_every=200)
    prior_dir = train_flow(tok, code_caption_set(tok, 32, max_frames=24),
                           code_caption_set(tok, 8, seed=1, max_frames=24), config,
                           tmp_path / "run", text_encoder=MiniLMTextEncoder(), progress=False)
    pipe = MoGeFlowPipeline.from_pretrained(prior_dir, tokenizer=tok)
    assert pipe.prior.field.config.velocity_head == "linear"
    assert not hasattr(pipe.prior.field, "codebooks")
    jump, walk = pipe(["a person jumps up", "a person walks forward"], [80, 80], steps=10,
                      guidance=2.0, seed=0)
    assert (jump.codes >= 64).mean() > 0.8 and (walk.codes < 64).mean() > 0.8
