"""Self-conditioning: the field reads its own endpoint estimate, in training and in sampling."""

import pytest
import torch
from flow_fakes import FakeTokenizer, code_caption_set

from mogeflow.flow.model import FlowField, preset_config
from mogeflow.flow.path import RectifiedPath
from mogeflow.flow.sample import SelfConditionedVelocity, sample_states

P, D, K = 6, 32, 16


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _field(self_condition=True, seed=2):
    config = preset_config("tiny", group_dim=D, text_dim=16, pooled_dim=16, num_codes=K,
                           self_condition=self_condition)
    torch.manual_seed(seed)
    return FlowField(config, torch.randn(P, K, D, generator=torch.Generator().manual_seed(seed)))


def _inputs(b=3, n=10, length=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    cond = dict(text_tokens=torch.randn(b, length, 16, generator=g),
                text_mask=torch.ones(b, length, dtype=torch.bool),
                text_pooled=torch.randn(b, 16, generator=g))
    return torch.randn(b, n, P, D, generator=g), torch.rand(b, generator=g), cond


def _wake(field, seed=3):
    """Move the zero-initialised heads and self-conditioning projections off zero."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in [*field.group_out, *field.self_cond_in]:
            m.weight.copy_(0.1 * torch.randn(m.weight.shape, generator=g))
    return field


@torch.no_grad()
def test_self_conditioning_starts_inert_then_reads_the_estimate():
    field = _field()
    x, t, cond = _inputs()
    estimate = torch.randn_like(x)
    # zero-initialised projections: at the start the field ignores the estimate
    torch.testing.assert_close(field(x, t, **cond, self_cond=estimate), field(x, t, **cond))
    _wake(field)
    moved = field(x, t, **cond, self_cond=estimate)
    assert float((moved - field(x, t, **cond)).abs().max()) > 1e-3
    # None means "no estimate yet": the same as zeros
    torch.testing.assert_close(field(x, t, **cond),
                               field(x, t, **cond, self_cond=torch.zeros_like(x)))


def test_self_cond_is_refused_where_it_cannot_be_read():
    x, t, cond = _inputs()
    with pytest.raises(ValueError, match="built without self_condition"):
        _field(self_condition=False)(x, t, **cond, self_cond=torch.zeros_like(x))
    with pytest.raises(ValueError, match="self_cond must have x's shape"):
        _field()(x, t, **cond, self_cond=torch.zeros(3, 10, P, D - 1))


def test_the_sampler_hands_back_the_previous_endpoint_estimate():
    seen = []

    def velocity(x, t, self_cond=None):
        seen.append(self_cond)
        return 2.0 * x + t.view(-1, 1)

    wrapped = SelfConditionedVelocity(velocity, min_remaining_time=0.05)
    x, t = torch.randn(4, 3), torch.tensor([0.1, 0.2, 0.5, 0.99])
    v = wrapped(x, t)
    wrapped(x + 1, t + 0.005)
    assert seen[0] is None
    # the estimate is x + (1 - t) v, with the field's floor on 1 - t
    expected = x + torch.tensor([0.9, 0.8, 0.5, 0.05])[:, None] * v
    torch.testing.assert_close(seen[1], expected)


def test_guided_sampling_uses_the_estimate_and_is_reproducible():
    from mogeflow.text.encoders import TextEmbedding

    field = _wake(_field()).eval()
    x_0 = torch.randn(2, 8, P, D, generator=torch.Generator().manual_seed(5))
    g = torch.Generator().manual_seed(6)
    cond = TextEmbedding(torch.randn(2, 4, 16, generator=g), torch.ones(2, 4, dtype=torch.bool),
                         torch.randn(2, 16, generator=g))
    uncond = TextEmbedding(torch.randn(1, 1, 16, generator=g), torch.ones(1, 1, dtype=torch.bool),
                           torch.randn(1, 16, generator=g))
    lengths = torch.tensor([8, 5])
    kw = dict(steps=4, guidance=2.0)
    a = sample_states(field, x_0, cond, uncond, lengths, **kw)
    torch.testing.assert_close(a, sample_states(field, x_0, cond, uncond, lengths, **kw))
    assert float(a[1, 5:].abs().max()) == 0.0  # padded frames stay zero
    with torch.no_grad():
        for m in field.self_cond_in:
            m.weight.zero_()
    blind = sample_states(field, x_0, cond, uncond, lengths, **kw)
    assert float((a - blind).abs().max()) > 1e-3


def _maker(train, tok, tmp_path, encoder, rate):
    from mogeflow.flow.codespace import CodeSpace
    from mogeflow.flow.train import BatchMaker
    from mogeflow.text.cache import caption_cache

    cache = caption_cache(tmp_path / "cache", encoder, train.all_captions())
    return BatchMaker(train, tok, CodeSpace.from_tokenizer(tok), cache, 0.1,
                      torch.device("cpu"), self_condition_rate=rate)


@pytest.fixture(scope="module")
def encoder():
    from mogeflow.text import MiniLMTextEncoder

    return MiniLMTextEncoder()


def test_half_the_batches_self_condition_and_the_others_draw_as_before(tmp_path, encoder):
    tok = FakeTokenizer()
    train = code_caption_set(tok, 16, seed=0)
    plain, half = (_maker(train, tok, tmp_path, encoder, r) for r in (0.0, 0.5))
    flags = []
    for step in range(40):
        a = plain.make(torch.arange(8), torch.Generator().manual_seed(step), lambda v: v)
        b = half.make(torch.arange(8), torch.Generator().manual_seed(step), lambda v: v)
        assert not a.self_condition
        # the coin is drawn after everything else: a run without it keeps its batches
        assert torch.equal(a.x_0, b.x_0) and torch.equal(a.t, b.t)
        flags.append(b.self_condition)
    assert 10 <= sum(flags) <= 30


def test_a_self_conditioned_loss_is_the_second_pass_reading_the_first(tmp_path, encoder):
    from mogeflow.flow.prior import FlowPrior
    from mogeflow.flow.train import losses

    tok = FakeTokenizer()
    train = code_caption_set(tok, 16, seed=0)
    batch = _maker(train, tok, tmp_path, encoder, 1.0).make(
        torch.arange(8), torch.Generator().manual_seed(0), lambda v: v)
    assert batch.self_condition
    config = preset_config("tiny", num_groups=6, group_dim=32, num_codes=128,
                           text_dim=encoder.dim, pooled_dim=encoder.pooled_dim,
                           self_condition=True)
    torch.manual_seed(0)
    model = FlowPrior(config, torch.randn(6, 128, 32))
    for m in [*model.field.group_out, *model.field.self_cond_in]:
        torch.nn.init.normal_(m.weight, std=0.1)
    terms = losses(model, batch)
    s = RectifiedPath().sample(batch.x_0, batch.x_1, batch.t)
    conditions = {**batch.text, "frame_mask": batch.frame_mask,
                  "length_pooled": batch.length_pooled}
    with torch.no_grad():
        first = model(s.x_t, s.t, **conditions)[0]
    estimate = RectifiedPath.endpoint_from(first, s.x_t, s.t, 0.05)
    v = model(s.x_t, s.t, **conditions, self_cond=estimate)[0]
    mask = batch.frame_mask
    expected = ((v - s.dx_t).pow(2).mean((-1, -2)) * mask).sum() / mask.sum()
    torch.testing.assert_close(terms.velocity, expected, rtol=1e-5, atol=1e-7)
    terms.velocity.backward()
    # the projections that read the estimate learn from the second pass
    assert all(float(m.weight.grad.abs().sum()) > 0 for m in model.field.self_cond_in)


def test_a_self_conditioned_prior_trains_saves_and_loads(tmp_path, encoder):
    from mogeflow.flow.prior import load_prior
    from mogeflow.flow.train import FlowTrainConfig, train_flow

    tok = FakeTokenizer()
    train, val = code_caption_set(tok, 24, seed=0), code_caption_set(tok, 8, seed=1)
    config = FlowTrainConfig.for_preset(
        "tiny", steps=6, batch_size=8, checkpoint_every=3, val_every=3, val_batches=1,
        log_every=1, field_config=preset_config("tiny", self_condition=True))
    folder = train_flow(tok, train, val, config, tmp_path / "run", text_encoder=encoder,
                        cache_dir=tmp_path / "cache", progress=False)
    prior, _, info = load_prior(folder)
    assert info.field.self_condition
    # trained off the zero start
    assert all(float(m.weight.abs().sum()) > 0 for m in prior.field.self_cond_in)
