"""Prior training: resume is bit-identical, fingerprints are enforced, the prior learns text."""

import pytest
import torch
from flow_fakes import FakeTokenizer, code_caption_set

from mogeflow.fingerprint import FingerprintMismatch
from mogeflow.flow.prior import load_prior
from mogeflow.flow.train import FlowTrainConfig, train_flow
from mogeflow.text import MiniLMTextEncoder
from mogeflow.training import CHECKPOINT

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def encoder():
    return MiniLMTextEncoder()


@pytest.fixture(scope="module")
def data():
    tok = FakeTokenizer()
    return tok, code_caption_set(tok, 24, seed=0), code_caption_set(tok, 8, seed=1)


def _config(**kw):
    kw = {"steps": 6, "batch_size": 8, "checkpoint_every": 3, "val_every": 3,
          "val_batches": 1, "log_every": 1, **kw}
    return FlowTrainConfig.for_preset("tiny", **kw)


def test_resume_is_bit_identical(tmp_path, encoder, data):
    tok, train, val = data
    cache = tmp_path / "cache"
    straight = train_flow(tok, train, val, _config(), tmp_path / "a", text_encoder=encoder,
                          cache_dir=cache, progress=False)
    assert train_flow(tok, train, val, _config(), tmp_path / "b", text_encoder=encoder,
                      cache_dir=cache, stop_at=3, progress=False) is None
    assert torch.load(tmp_path / "b" / CHECKPOINT, weights_only=True)["step"] == 3
    resumed = train_flow(tok, train, val, _config(), tmp_path / "b", text_encoder=encoder,
                         cache_dir=cache, progress=False)
    a = torch.load(tmp_path / "a" / CHECKPOINT, weights_only=True)
    b = torch.load(tmp_path / "b" / CHECKPOINT, weights_only=True)
    for key in ("model",):
        for name in a[key]:
            assert torch.equal(a[key][name], b[key][name]), name
    for name in a["ema"]["shadow"]:
        assert torch.equal(a["ema"]["shadow"][name], b["ema"]["shadow"][name]), name
    assert a["step"] == b["step"] == 6
    pa, _, _ = load_prior(straight)
    pb, _, _ = load_prior(resumed)
    for (na, ta), (_, tb) in zip(pa.state_dict().items(), pb.state_dict().items(), strict=True):
        assert torch.equal(ta, tb), na
    # weights moved away from the AdaLN-Zero start
    assert pa.field.group_out[0].weight.abs().sum() > 0


def test_checkpoint_and_prior_refuse_another_tokenizer(tmp_path, encoder, data):
    tok, train, val = data
    prior_dir = train_flow(tok, train, val, _config(steps=2), tmp_path, text_encoder=encoder,
                           progress=False)
    with pytest.raises(ValueError, match="other FlowTrainConfig"):
        train_flow(tok, train, val, _config(steps=4, lr=0.5), tmp_path, text_encoder=encoder,
                   progress=False)
    other = FakeTokenizer(seed=5)
    with pytest.raises(FingerprintMismatch) as err:
        train_flow(other, train, val, _config(steps=4), tmp_path, text_encoder=encoder,
                   progress=False)
    assert tok.fingerprint[:12] in str(err.value) and other.fingerprint[:12] in str(err.value)
    with pytest.raises(FingerprintMismatch, match="tokenizer") as err:
        load_prior(prior_dir, tokenizer_fingerprint=other.fingerprint)
    assert tok.fingerprint[:12] in str(err.value) and other.fingerprint[:12] in str(err.value)
    with pytest.raises(FingerprintMismatch, match="text encoder"):
        load_prior(prior_dir, tokenizer_fingerprint=tok.fingerprint, text_fingerprint="0" * 64)
    _, space, info = load_prior(prior_dir, tokenizer_fingerprint=tok.fingerprint,
                                text_fingerprint=encoder.fingerprint)
    assert info.field.num_groups == 6 and info.field.group_dim == 32
    # the normalisation statistics are those of each group's codebook, per dim
    torch.testing.assert_close(space.mean, tok.codebooks.mean(1))
    torch.testing.assert_close(space.std, tok.codebooks.std(1))


def test_bad_training_sets_are_rejected():
    from mogeflow.flow.code_captions import CodeCaptionSet
    with pytest.raises(ValueError, match="without captions"):
        CodeCaptionSet(["a"], [torch.zeros(3, 6).long().numpy()], [[]])
    with pytest.raises(ValueError, match="equal"):
        CodeCaptionSet(["a", "b"], [torch.zeros(3, 6).long().numpy()], [["x"]])


def _lever_batch(encoder, data, tmp_path, **kw):
    from mogeflow.flow.codespace import CodeSpace
    from mogeflow.flow.train import BatchMaker
    from mogeflow.text.cache import caption_cache

    tok, train, _ = data
    cache = caption_cache(tmp_path / "cache", encoder, train.all_captions())
    maker = BatchMaker(train, tok, CodeSpace.from_tokenizer(tok), cache, 0.0,
                       torch.device("cpu"), **kw)
    return maker.make(torch.arange(24), torch.Generator().manual_seed(0), lambda v: v)


def test_recipe_levers_are_checked():
    for bad, match in ((dict(time_sampling="beta"), "time_sampling"),
                       (dict(loss_weighting="snr"), "loss_weighting"),
                       (dict(time_scale=0.0), "time_scale"), (dict(code_ce_weight=-1), ">= 0")):
        with pytest.raises(ValueError, match=match):
            _config(**bad)
    from mogeflow.flow.model import preset_config
    with pytest.raises(ValueError, match="codebook velocity head"):
        _config(code_ce_weight=1.0, field_config=preset_config("tiny", velocity_head="linear"))
    # the cpu recipe's code loss belongs to its codebook head; the paper's linear head drops it
    cpu = FlowTrainConfig.for_preset("cpu")
    assert (cpu.loss_weighting, cpu.code_ce_weight) == ("endpoint", 1.0)
    linear = FlowTrainConfig.for_preset("cpu", field_config=preset_config("cpu",
                                                                          velocity_head="linear"))
    assert (linear.loss_weighting, linear.code_ce_weight) == ("endpoint", 0.0)


def test_logit_normal_time_sampling_shifts_the_draws(tmp_path, encoder, data):
    uniform = _lever_batch(encoder, data, tmp_path).t
    late = _lever_batch(encoder, data, tmp_path, time_sampling=("logit_normal", 2.0, 0.5)).t
    assert 0.2 < float(uniform.median()) < 0.8
    # sigmoid(2 + 0.5 n): median sigmoid(2) = 0.88, all draws in (0, 1)
    assert abs(float(late.median()) - 0.881) < 0.06 and bool(((late > 0) & (late < 1)).all())


def test_endpoint_weighting_is_the_endpoint_mse_and_code_ce_the_code_cross_entropy(
        tmp_path, encoder, data):
    import torch.nn.functional as F

    from mogeflow.flow.model import preset_config
    from mogeflow.flow.path import RectifiedPath
    from mogeflow.flow.prior import FlowPrior
    from mogeflow.flow.train import losses

    tok, _, _ = data
    batch = _lever_batch(encoder, data, tmp_path)
    batch.t = batch.t.clamp(max=0.9)  # inside the head's 1 - t floor, where the identity is exact
    config = preset_config("tiny", num_groups=6, group_dim=32, num_codes=128,
                           text_dim=encoder.dim, pooled_dim=encoder.pooled_dim)
    torch.manual_seed(0)
    model = FlowPrior(config, torch.randn(6, 128, 32))
    for p in model.field.group_out:  # away from the zero start, so the logits carry information
        torch.nn.init.normal_(p.weight, std=0.1)
    terms = losses(model, batch, weighting="endpoint", code_ce=True)
    s = RectifiedPath().sample(batch.x_0, batch.x_1, batch.t)
    v, _, logits = model(s.x_t, s.t, **batch.text, frame_mask=batch.frame_mask,
                         length_pooled=batch.length_pooled)
    endpoint = s.x_t + (1 - s.t)[:, None, None, None] * v
    mask = batch.frame_mask
    expected = ((endpoint - batch.x_1).pow(2).mean((-1, -2)) * mask).sum() / mask.sum()
    torch.testing.assert_close(terms.flow, expected, rtol=1e-4, atol=1e-6)
    ce = F.cross_entropy(logits[mask].reshape(-1, 128), batch.codes[mask].reshape(-1))
    torch.testing.assert_close(terms.code_ce, ce, rtol=1e-4, atol=1e-6)
    assert float(terms.velocity) > float(terms.flow)  # 1 / (1 - t)^2 > 1 weights the velocity


def test_geometric_code_targets_spread_by_codebook_distance():
    from mogeflow.flow.train import code_targets

    g = torch.Generator().manual_seed(0)
    books = torch.randn(2, 16, 8, generator=g)
    books[0, 1] = books[0, 0] + 0.05  # code 1 is code 0's near twin in group 0
    targets = code_targets(books, 0.05)
    assert targets.shape == (2, 16, 16)
    torch.testing.assert_close(targets.sum(-1), torch.ones(2, 16))
    # the true code keeps the most mass, its near twin the next, far codes next to none
    assert bool((targets.argmax(-1) == torch.arange(16)).all())
    assert targets[0, 0, 1] > 0.3 and targets[0, 0, 2:].max() < 1e-6
    d2 = (books[0, 0] - books[0]).pow(2).mean(-1)
    torch.testing.assert_close(targets[0, 0], torch.softmax(-d2 / 0.05, -1))
    # a small tau gives the one-hot target back
    torch.testing.assert_close(code_targets(books, 1e-4)[1], torch.eye(16))
    with pytest.raises(ValueError, match="tau must be > 0"):
        code_targets(books, 0.0)


def test_geometric_code_ce_is_the_cross_entropy_against_the_soft_targets(
        tmp_path, encoder, data):
    from mogeflow.flow.model import preset_config
    from mogeflow.flow.path import RectifiedPath
    from mogeflow.flow.prior import FlowPrior
    from mogeflow.flow.train import code_targets, losses

    batch = _lever_batch(encoder, data, tmp_path)
    config = preset_config("tiny", num_groups=6, group_dim=32, num_codes=128,
                           text_dim=encoder.dim, pooled_dim=encoder.pooled_dim)
    torch.manual_seed(0)
    books = torch.randn(6, 128, 32)
    books[:, 1::2] = books[:, 0::2] + 0.05  # every even code has a near twin
    model = FlowPrior(config, books)
    for p in model.field.group_out:
        torch.nn.init.normal_(p.weight, std=0.1)
    hard = losses(model, batch, code_ce=True)
    one_hot = torch.eye(128).expand(6, 128, 128)
    torch.testing.assert_close(losses(model, batch, code_ce=True, targets=one_hot).code_ce,
                               hard.code_ce)
    soft = code_targets(books, 0.05)
    terms = losses(model, batch, code_ce=True, targets=soft)
    s = RectifiedPath().sample(batch.x_0, batch.x_1, batch.t)
    _, _, logits = model(s.x_t, s.t, **batch.text, frame_mask=batch.frame_mask,
                         length_pooled=batch.length_pooled)
    target = soft[torch.arange(6), batch.codes]  # (B, T, P, K)
    per = -(target * logits.log_softmax(-1)).sum(-1).mean(-1)
    mask = batch.frame_mask
    torch.testing.assert_close(terms.code_ce, (per * mask).sum() / mask.sum(), rtol=1e-4,
                               atol=1e-6)
    assert torch.equal(terms.flow, hard.flow)


def test_code_ce_smoothing_is_checked():
    with pytest.raises(ValueError, match="code_ce_smoothing must be >= 0"):
        _config(code_ce_weight=1.0, code_ce_smoothing=-0.1)
    with pytest.raises(ValueError, match="needs code_ce_weight > 0"):
        _config(code_ce_weight=0.0, code_ce_smoothing=0.05)


def test_cli_takes_the_recipe_levers(builtin_tiny, tiny_tokenizer, tmp_path):
    from mogeflow.configs import config_from_dict
    from mogeflow.flow import train as flow_train

    tiny_tokenizer.save(tmp_path / "tok")
    flow_train.main(["--tokenizer-dir", str(tmp_path / "tok"), "--dataset",
                     str(builtin_tiny.path), "--preset", "tiny", "--steps", "2",
                     "--batch-size", "4", "--loss-weighting", "endpoint", "--code-ce-weight",
                     "0.5", "--code-ce-smoothing", "0.05", "--time-sampling", "logit_normal",
                     "--self-condition",
                     "--clip-position", "--clip-length", "--out", str(tmp_path / "run")])
    stored = torch.load(tmp_path / "run" / CHECKPOINT, weights_only=True)["config"]
    config = config_from_dict(FlowTrainConfig, stored)
    assert (config.loss_weighting, config.code_ce_weight, config.time_sampling) == (
        "endpoint", 0.5, "logit_normal")
    assert config.field_config.self_condition and config.field_config.clip_position
    assert config.field_config.clip_length and config.code_ce_smoothing == 0.05


def test_cli_clip_positions_default_to_the_presets_and_turn_off_on_the_cpu_preset():
    from mogeflow.flow.model import preset_config
    from mogeflow.flow.train import _parse, config_from_args

    def field(*flags):
        args = _parse(["--tokenizer-dir", "tok", "--out", "run", *flags])
        return config_from_args(args).field_config

    assert field().clip_position and not field("--no-clip-position").clip_position
    assert field("--no-clip-position") == preset_config("cpu", clip_position=False)
    assert not field("--preset", "tiny").clip_position
    assert field("--preset", "tiny", "--clip-position").clip_position
    assert not field().clip_length and field("--clip-length").clip_length
    assert field("--clip-length") == preset_config("cpu", clip_length=True)


def test_length_classes_follow_the_skeletons_shortest_clip():
    from mogeflow.checks import check_lengths
    from mogeflow.flow.length import LengthPredictor, min_frames_for

    assert (min_frames_for("humanml3d"), min_frames_for("kit")) == (40, 24)
    kit = LengthPredictor(8, min_frames=24)
    assert kit(torch.zeros(3, 8)).shape == (3, (196 - 24) // 4 + 1)
    assert kit.classes(torch.tensor([24, 27, 28, 196, 199])).tolist() == [0, 0, 1, 43, 43]
    assert check_lengths([24, 27], 2, min_frames=24) == [24, 24]
    with pytest.raises(ValueError, match=r"lengths\[0\] = 24 frames is outside 40..196"):
        check_lengths(24, 1)
    with pytest.raises(ValueError, match="min_frames must be a multiple of 4"):
        LengthPredictor(8, min_frames=26)
