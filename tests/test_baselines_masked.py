"""The masked categorical prior: schedule, training masks, guidance, decoding, artifacts."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from mogeflow.baselines.masked import (
    TUNED_DROPOUT,
    TUNED_LR,
    MaskedPriorPipeline,
    MaskedTrainConfig,
    load_masked_prior,
    train_masked,
)
from mogeflow.baselines.masked_model import MaskedCodeTransformer, MaskedTransformerConfig
from mogeflow.baselines.masking import (
    CONFIDENCE_RESOLUTION,
    GuidedLogits,
    confidence_ranks,
    cosine_mask_ratio,
    decode_iteratively,
    masked_counts,
    training_mask,
)
from mogeflow.fingerprint import FingerprintMismatch
from mogeflow.flow.code_captions import CodeCaptionSet
from mogeflow.flow.model import FlowField, count_parameters, preset_config
from mogeflow.flow.train import FlowTrainConfig
from tests.flow_fakes import FakeTextEncoder


@pytest.fixture(scope="module")
def trained(builtin_tiny, tiny_tokenizer, tmp_path_factory):
    """The masked prior trained 40 steps on the tiny corpus's PartVQ codes (fake text)."""
    root = tmp_path_factory.mktemp("masked")
    sets = [CodeCaptionSet.from_export(tiny_tokenizer.export_codes(
        builtin_tiny, s, root / f"{s}.npz", progress=False), builtin_tiny, tiny_tokenizer)
        for s in ("train", "val")]
    config = MaskedTrainConfig.matching(FlowTrainConfig.for_preset("tiny", steps=40),
                                        val_every=40, val_batches=1, ema_decay=0.9)
    encoder = FakeTextEncoder()
    folder = train_masked(tiny_tokenizer, *sets, config, root / "run", text_encoder=encoder,
                          progress=False)
    model, info = load_masked_prior(folder, tokenizer_fingerprint=tiny_tokenizer.fingerprint,
                                    text_fingerprint=encoder.fingerprint)
    pipe = MaskedPriorPipeline(model, tiny_tokenizer, encoder, info)
    return {"folder": folder, "pipe": pipe, "root": root, "sets": sets, "config": config}


def test_cosine_schedule_runs_from_all_to_none():
    u = torch.linspace(0, 1, 11)
    r = cosine_mask_ratio(u)
    assert r[0] == pytest.approx(1.0) and r[-1] == pytest.approx(0.0, abs=1e-12)
    assert bool((r[1:] < r[:-1]).all())
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        cosine_mask_ratio(1.5)


@pytest.mark.parametrize("steps", [1, 2, 5, 10])
def test_decoding_counts_fall_to_zero(steps):
    totals = torch.tensor([6, 60, 294])
    counts = masked_counts(steps, totals)
    assert counts.shape == (steps, 3)
    assert bool((counts[-1] == 0).all())
    assert bool((counts[1:] <= counts[:-1]).all()) and bool((counts[0] < totals).all())
    with pytest.raises(ValueError, match="steps >= 1"):
        masked_counts(0, totals)


def test_training_masks_respect_padding_and_the_cosine_mean():
    g = torch.Generator().manual_seed(0)
    lengths = torch.tensor([3, 10, 49] * 200)
    mask = training_mask(lengths, 49, 6, g)
    valid = torch.arange(49)[None] < lengths[:, None]
    assert not bool(mask[~valid].any())
    per_sample = mask.sum((1, 2))
    assert bool((per_sample >= 1).all())
    # E[cos(u pi / 2)] = 2 / pi of the valid tokens (ceil adds < 1 token)
    fraction = (per_sample.float() / (lengths * 6)).mean()
    assert float(fraction) == pytest.approx(2 / math.pi, abs=0.04)


def _small_model(num_codes=8, groups=3):
    torch.manual_seed(0)
    model = MaskedCodeTransformer(MaskedTransformerConfig(num_groups=groups,
                                                          num_codes=num_codes, hidden=24,
                                                          depth=1, heads=2, text_dim=16,
                                                          pooled_dim=16))
    for p in model.parameters():  # leave AdaLN-Zero's identity start: real, varied logits
        torch.nn.init.normal_(p, std=0.3)
    return model.eval()


def test_guidance_convention_and_one_batched_forward():
    model = _small_model()
    enc = FakeTextEncoder()
    cond, uncond = enc.encode(["a person walks", "someone jumps"]), enc.encode([""])
    mask = torch.tensor([[True] * 5, [True] * 3 + [False] * 2])
    codes = torch.randint(0, 9, (2, 5, 3), generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        c = model(codes, **cond.as_conditions(), frame_mask=mask)
        u = model(codes, **uncond.select(torch.zeros(2, dtype=torch.long)).as_conditions(),
                  frame_mask=mask)
        assert torch.equal(GuidedLogits(model, cond, uncond, 1.0, mask)(codes), c)
        torch.testing.assert_close(GuidedLogits(model, cond, uncond, 0.0, mask)(codes), u)
        torch.testing.assert_close(GuidedLogits(model, cond, uncond, 3.0, mask)(codes),
                                   u + 3.0 * (c - u))
    calls = []
    model.register_forward_hook(lambda m, args, kwargs_out: calls.append(args[0].shape[0]))
    with torch.no_grad():
        GuidedLogits(model, cond, uncond, 3.0, mask)(codes)
    assert calls == [4]
    with pytest.raises(ValueError, match=">= 0"):
        GuidedLogits(model, cond, uncond, -1.0, mask)


@pytest.mark.parametrize("temperature", [0.0, 1.0])
def test_decoding_fills_every_token_on_schedule(temperature):
    model = _small_model()
    enc = FakeTextEncoder()
    cond = enc.encode(["walk", "jump", "turn"])
    lengths = torch.tensor([7, 2, 5])
    mask = torch.arange(7)[None] < lengths[:, None]
    seen, history = [], []

    def logits_fn(codes):
        seen.append(int((codes == 8).sum()))
        history.append(codes.clone())
        return model(codes, **cond.as_conditions(), frame_mask=mask)

    steps = 4
    gens = [torch.Generator().manual_seed(i) for i in range(3)]
    codes = decode_iteratively(logits_fn, lengths, num_groups=3, num_codes=8, steps=steps,
                               generators=gens, max_frames=10, temperature=temperature)
    schedule = masked_counts(steps, lengths * 3)
    assert seen == [int((lengths * 3).sum())] + schedule[:-1].sum(1).tolist()
    assert codes.shape == (3, 7, 3)
    assert bool(((codes >= 0) & (codes < 8))[mask].all()) and not bool(codes[~mask].any())
    for before in history[1:]:  # a decoded token never changes again
        decoded = (before != 8) & mask[..., None]
        assert torch.equal(before[decoded], codes[decoded])


def test_float_noise_does_not_reorder_tied_confidences():
    # the all-[MASK] first step gives every frame of a group the same logits; a batched forward
    # perturbs them by ~1e-5 depending on the batch, which must not change which tokens are kept
    base = torch.randn(1, 1, 3, 8, generator=torch.Generator().manual_seed(0)).expand(1, 9, 3, 8)
    lengths = torch.tensor([9])

    def decode(noise_seed):
        noise = torch.Generator().manual_seed(noise_seed)

        def logits_fn(codes):
            return base + 1e-5 * torch.randn(base.shape, generator=noise)

        return decode_iteratively(logits_fn, lengths, num_groups=3, num_codes=8, steps=5,
                                  generators=[torch.Generator().manual_seed(7)], max_frames=12)

    first = decode(1)
    assert all(torch.equal(first, decode(seed)) for seed in range(2, 6))
    # the tie-break is the sample's own noise: another seed keeps other tokens first
    other = decode_iteratively(lambda codes: base, lengths, num_groups=3, num_codes=8, steps=5,
                               generators=[torch.Generator().manual_seed(8)], max_frames=12)
    assert not torch.equal(first, other)


def test_confidence_ranks_keep_order_beyond_the_resolution():
    # the middle two lie in one grid cell (closer than the resolution), the first cells away
    r = CONFIDENCE_RESOLUTION
    confidence = torch.tensor([[-50.5 * r, -10.5 * r, -10.4 * r, math.inf]])
    key = confidence_ranks(confidence, torch.tensor([[0.9, 0.2, 0.1, 0.5]]))
    assert key[0, 0] < key[0, 1] and key[0, 2] < key[0, 1] and key[0, 3] == math.inf


def test_decoding_rejects_bad_settings():
    lengths = torch.tensor([4])
    with pytest.raises(ValueError, match="one generator per sample"):
        decode_iteratively(lambda c: c, lengths, num_groups=1, num_codes=2, steps=2,
                           generators=[], max_frames=4)
    with pytest.raises(ValueError, match="max_frames"):
        decode_iteratively(lambda c: c, torch.tensor([9]), num_groups=1, num_codes=2, steps=2,
                           generators=[torch.Generator()], max_frames=4)


def test_model_rejects_out_of_range_codes():
    model = _small_model()
    cond = FakeTextEncoder().encode(["walk"])
    with pytest.raises(ValueError, match=r"0\.\.8"):
        model(torch.full((1, 2, 3), 9), **cond.as_conditions())
    with pytest.raises(ValueError, match=r"\(B, T, 3\)"):
        model(torch.zeros(1, 2, 4, dtype=torch.long), **cond.as_conditions())


@pytest.mark.parametrize("preset", ["tiny", "cpu"])
def test_body_and_parameter_count_match_the_flow_preset(preset):
    # the cpu tokenizer preset: P = 6 groups, K = 128 codes of d = 32; tiny: K = 32, d = 8
    k, d = (128, 32) if preset == "cpu" else (32, 8)
    masked = MaskedCodeTransformer(MaskedTransformerConfig.for_flow_preset(
        preset, num_groups=6, num_codes=k, text_dim=384, pooled_dim=384))
    flow = FlowField(preset_config(preset, num_groups=6, group_dim=d, num_codes=k))
    assert len(masked.blocks) == len(flow.blocks)
    assert count_parameters(masked.blocks) == count_parameters(flow.blocks)
    assert abs(count_parameters(masked) / count_parameters(flow) - 1) < 0.10


def test_the_body_takes_the_dropout_in_training_only():
    config = MaskedTransformerConfig.for_flow_preset("tiny", num_groups=6, num_codes=32,
                                                     text_dim=16, pooled_dim=16)
    masked = MaskedCodeTransformer(replace(config, dropout=0.3))
    assert [block.drop.p for block in masked.blocks] == [0.3] * config.depth
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in masked.parameters():
            p.copy_(0.2 * torch.randn(p.shape, generator=g))
    codes = torch.randint(0, 33, (2, 9, 6), generator=g)
    cond = dict(text_tokens=torch.randn(2, 4, 16, generator=g),
                text_mask=torch.ones(2, 4, dtype=torch.bool),
                text_pooled=torch.randn(2, 16, generator=g))
    masked.eval()
    torch.testing.assert_close(masked(codes, **cond), masked(codes, **cond), rtol=0, atol=0)
    masked.train()
    assert not torch.allclose(masked(codes, **cond), masked(codes, **cond))


@pytest.mark.parametrize("option", ["clip_position", "clip_length"])
def test_the_body_reads_the_same_clip_features_as_the_flow_field(option):
    flow = FlowTrainConfig.for_preset("cpu")
    field = replace(flow.field_config, **{option: True})
    config = MaskedTrainConfig.matching(replace(flow, field_config=field)).model
    assert getattr(config, option) and getattr(config.body(), option)
    masked = MaskedCodeTransformer(replace(config, num_codes=32, text_dim=16, pooled_dim=16))
    projection = getattr(masked, option).project
    g = torch.Generator().manual_seed(0)
    codes = torch.randint(0, 33, (2, 9, 6), generator=g)
    cond = dict(text_tokens=torch.randn(2, 4, 16, generator=g),
                text_mask=torch.ones(2, 4, dtype=torch.bool),
                text_pooled=torch.randn(2, 16, generator=g))
    frame_mask = torch.ones(2, 9, dtype=torch.bool)
    frame_mask[1, 5:] = False
    masked.eval()
    # the projection starts at zero: the model starts as the one without the option
    assert torch.count_nonzero(projection.weight) == 0
    with torch.no_grad():
        for p in masked.parameters():
            p.copy_(0.2 * torch.randn(p.shape, generator=g))
    logits = masked(codes, frame_mask=frame_mask, **cond)
    # a padded clip reads its positions / length as the same clip alone does
    alone = masked(codes[1:, :5], **{k: v[1:] for k, v in cond.items()})
    torch.testing.assert_close(alone[0], logits[1, :5], atol=1e-4, rtol=1e-4)
    with torch.no_grad():
        projection.weight.zero_()
    assert not torch.allclose(masked(codes, frame_mask=frame_mask, **cond), logits, atol=1e-4)


def test_budget_matches_the_flow_run():
    flow = FlowTrainConfig.for_preset("cpu", steps=123)
    masked = MaskedTrainConfig.matching(flow)
    for name in ("steps", "batch_size", "warmup_steps", "betas", "weight_decay",
                 "grad_clip", "ema_decay", "cond_dropout", "min_lr_ratio", "seed", "preset"):
        assert getattr(masked, name) == getattr(flow, name), name
    # each prior at its own tuned peak lr on the cpu preset; the flow's where none is tuned
    assert (masked.lr, flow.lr) == (TUNED_LR["cpu"], 2e-3)
    tiny = FlowTrainConfig.for_preset("tiny", lr=3e-4)
    assert "tiny" not in TUNED_LR and MaskedTrainConfig.matching(tiny).lr == 3e-4
    assert MaskedTrainConfig.matching(flow, lr=5e-4).lr == 5e-4


def test_the_body_matches_the_flow_field_but_for_the_tuned_dropout():
    flow = FlowTrainConfig.for_preset("cpu")
    model = MaskedTrainConfig.matching(flow).model
    field = flow.field_config
    assert (model.hidden, model.depth, model.heads, model.mlp_ratio) == (
        field.hidden, field.depth, field.heads, field.mlp_ratio)
    # the categorical prior at its own dropout on the cpu preset, MoGeFlow at its preset's
    assert (model.dropout, field.dropout) == (TUNED_DROPOUT["cpu"], 0.0) != (0.0, 0.0)
    tiny = FlowTrainConfig.for_preset("tiny", field_config=replace(
        FlowTrainConfig.for_preset("tiny").field_config, dropout=0.2))
    assert "tiny" not in TUNED_DROPOUT and MaskedTrainConfig.matching(tiny).model.dropout == 0.2
    given = replace(model, dropout=0.0)
    assert MaskedTrainConfig.matching(flow, model=given).model is given


def test_training_fits_the_body_to_its_tokenizer_and_text_encoder(trained, tiny_tokenizer):
    # the config says the flow field's P = 6, K = 128 and text sizes; the run takes its partners'
    config, model = trained["config"].model, trained["pipe"].model.config
    assert (config.num_codes, config.text_dim) != (model.num_codes, model.text_dim)
    assert (model.num_groups, model.num_codes) == (tiny_tokenizer.num_groups,
                                                   tiny_tokenizer.num_codes)
    assert (model.text_dim, model.pooled_dim) == (FakeTextEncoder().dim,
                                                  FakeTextEncoder().pooled_dim)
    assert (model.hidden, model.depth, model.dropout) == (config.hidden, config.depth,
                                                          config.dropout)


def test_training_lowers_the_masked_cross_entropy(trained):
    from mogeflow.training import read_jsonl

    history = read_jsonl(trained["root"] / "run" / "history.jsonl")
    ce = [r["ce"] for r in history if "ce" in r]
    k = trained["pipe"].model.config.num_codes
    assert ce[0] == pytest.approx(math.log(k), rel=0.05)  # uniform logits at the start
    assert ce[-1] < ce[0] - 0.15
    assert history[-1]["val_ce"] < math.log(k) - 0.15


def test_generate_fn_shapes_and_raw_features(trained, builtin_tiny):
    pipe = trained["pipe"]
    out = pipe.generate_fn(["a person walks forward", "", "someone jumps"],
                           np.array([40, 63, 196]), 0, steps=3)
    assert [o.shape for o in out] == [(40, 263), (60, 263), (196, 263)]
    assert all(o.dtype == np.float32 and np.isfinite(o).all() for o in out)
    # raw (unnormalised) scale: the root height dim sits near the corpus mean, not near 0
    assert abs(float(np.mean([o[:, 3].mean() for o in out])) - builtin_tiny.mean[3]) < 0.5


def test_sampling_is_deterministic_and_batch_independent(trained):
    pipe = trained["pipe"]
    prompts, lengths = ["walk forward", "jump", "turn left", "kick"], [48, 80, 120, 64]
    a = pipe.sample_codes(prompts, lengths, seed=3, steps=4)
    again = pipe.sample_codes(prompts, lengths, seed=3, steps=4)
    alone = pipe.sample_codes(prompts, lengths, seed=3, steps=4, batch_size=1)
    other = pipe.sample_codes(prompts, lengths, seed=4, steps=4)
    first = pipe.sample_codes(prompts[:2], lengths[:2], seed=3, steps=4)
    assert all(np.array_equal(x, y) for x, y in zip(a, again, strict=True))
    # a prompt's noise depends on (seed, index) only, and its codes on nothing else: padded
    # or alone, in a batch of 4 or of its first 2
    assert all(np.array_equal(x, y) for x, y in zip(a, alone, strict=True))
    assert all(np.array_equal(x, y) for x, y in zip(a[:2], first, strict=True))
    assert max(float((x == y).mean()) for x, y in zip(a, other, strict=True)) < 0.5
    assert [x.shape for x in a] == [(12, 6), (20, 6), (30, 6), (16, 6)]


def test_save_load_round_trip_and_fingerprint_refusal(trained, tiny_tokenizer, tmp_path):
    model, info = load_masked_prior(trained["folder"])
    for k, v in trained["pipe"].model.state_dict().items():
        assert torch.equal(v, model.state_dict()[k]), k
    assert info.tokenizer_fingerprint == tiny_tokenizer.fingerprint
    with pytest.raises(FingerprintMismatch, match="tokenizer"):
        load_masked_prior(trained["folder"], tokenizer_fingerprint="0" * 64)
    with pytest.raises(FingerprintMismatch, match="text encoder"):
        load_masked_prior(trained["folder"], text_fingerprint="0" * 64)
    info_other = type(info)(**{**vars(info), "tokenizer_fingerprint": "1" * 64})
    with pytest.raises(FingerprintMismatch):
        MaskedPriorPipeline(model, tiny_tokenizer, FakeTextEncoder(), info_other)
    with pytest.raises(FileNotFoundError, match="not a masked-prior folder"):
        load_masked_prior(tmp_path)


def test_resume_refuses_other_settings(trained, tiny_tokenizer):
    config = MaskedTrainConfig.matching(FlowTrainConfig.for_preset("tiny", steps=40),
                                        val_every=40, val_batches=1, ema_decay=0.9, lr=0.5)
    with pytest.raises(ValueError, match="other MaskedTrainConfig settings"):
        train_masked(tiny_tokenizer, *trained["sets"], config, trained["root"] / "run",
                     text_encoder=FakeTextEncoder(), progress=False)


@pytest.mark.parametrize("kwargs, match", [
    (dict(lengths=None), "needs lengths"),
    (dict(steps=0), "steps must be an integer >= 1"),
    (dict(guidance=-1.0), "guidance must be a finite number >= 0"),
    (dict(lengths=[300]), "outside"),
])
def test_bad_sampling_input_is_refused(trained, kwargs, match):
    args = {"lengths": [60], **kwargs}
    with pytest.raises(ValueError, match=match):
        trained["pipe"].sample_codes(["walk"], **args)


def test_the_call_returns_motions_and_the_folder_round_trips(trained, tiny_tokenizer, tmp_path,
                                                             monkeypatch):
    """The masked pipeline shares MoGeFlowPipeline's call and folder (TextToMotionPipeline)."""
    from mogeflow.motion.motion import Motion
    from mogeflow.pipeline import MoGeFlowPipeline

    pipe = trained["pipe"]
    motions = pipe(["walk forward", "jump"], [48, 81], seed=2, steps=3)
    assert all(isinstance(m, Motion) for m in motions)
    assert [m.num_frames for m in motions] == [48, 80]
    codes = pipe.sample_codes(["walk forward", "jump"], [48, 81], seed=2, steps=3)
    for m, c in zip(motions, codes, strict=True):
        np.testing.assert_array_equal(m.codes, c)
        assert m.meta["steps"] == 3 and m.meta["length_source"] == "given"
    pipe.save_pretrained(tmp_path / "pipe")
    # the prior was trained with the fake text encoder; rebuild that one, not MiniLM
    encoder = pipe.text_encoder
    monkeypatch.setattr("mogeflow.pipeline.build_text_encoder", lambda config, device: encoder)
    again = MaskedPriorPipeline.from_pretrained(tmp_path / "pipe")
    assert again.tokenizer.fingerprint == tiny_tokenizer.fingerprint
    back = again(["walk forward", "jump"], [48, 81], seed=2, steps=3)
    for a, b in zip(motions, back, strict=True):
        np.testing.assert_array_equal(a.codes, b.codes)
    with pytest.raises(ValueError, match="pipeline of a masked-prior"):
        MoGeFlowPipeline.from_pretrained(tmp_path / "pipe")
    with pytest.raises(ValueError, match="needs lengths"):
        pipe(["walk forward"])
