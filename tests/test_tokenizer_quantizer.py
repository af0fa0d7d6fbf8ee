"""EMA codebook and residual quantiser behaviour; PartVQ / ResidualVQ shapes."""

from __future__ import annotations

import pytest
import torch

from mogeflow.tokenizer.config import train_preset
from mogeflow.tokenizer.ema_codebook import EMACodebook
from mogeflow.tokenizer.outputs import QuantizerOutput
from mogeflow.tokenizer.partition import paper_partition
from mogeflow.tokenizer.partvq import PartVQ
from mogeflow.tokenizer.residual_quantizer import ResidualQuantizer
from mogeflow.tokenizer.residual_vq import ResidualVQ


def _codebook(entries: torch.Tensor, counts: torch.Tensor, decay=0.5) -> EMACodebook:
    cb = EMACodebook(num_codes=entries.shape[0], dim=entries.shape[1], decay=decay, eps=0.0)
    cb.embedding.copy_(entries)
    cb.cluster_size.copy_(counts)
    cb.embed_sum.copy_(entries * counts[:, None])
    cb.initialized.fill_(True)
    return cb


def test_initialised_from_first_batch():
    torch.manual_seed(0)
    cb = EMACodebook(num_codes=4, dim=3)
    x = torch.randn(4, 3)  # one row per entry: the EMA step after init leaves them in place
    codes = cb.train()(x).codes
    assert bool(cb.initialized)
    assert sorted(codes.tolist()) == [0, 1, 2, 3]
    assert torch.allclose(cb.embedding[codes], x, atol=1e-5), "entries are the batch's rows"


def test_ema_update_moves_entry_to_batch_mean():
    cb = _codebook(torch.tensor([[0.0, 0.0], [10.0, 10.0]]), torch.tensor([2.0, 2.0]))
    x = torch.tensor([[1.0, 0.0], [1.0, 2.0]])
    codes = cb.train()(x).codes
    assert codes.tolist() == [0, 0]
    # counts: 0.5 * 2 + 0.5 * 2 = 2; sums: 0.5 * 0 + 0.5 * (2, 2) = (1, 1)
    assert torch.allclose(cb.cluster_size, torch.tensor([2.0, 1.0]))
    assert torch.allclose(cb.embedding[0], torch.tensor([0.5, 0.5]))
    assert torch.allclose(cb.embedding[1], torch.tensor([10.0, 10.0]))


def test_eval_mode_does_not_update():
    cb = _codebook(torch.tensor([[0.0, 0.0], [10.0, 10.0]]), torch.tensor([2.0, 2.0]))
    before = cb.embedding.clone()
    cb.eval()(torch.tensor([[1.0, 1.0]]))
    assert torch.equal(cb.embedding, before)


def test_dead_codes_reset_to_batch_vectors():
    cb = _codebook(torch.tensor([[0.0, 0.0], [50.0, 50.0], [-50.0, 50.0]]),
                   torch.tensor([4.0, 0.5, 0.5]), decay=0.9)
    x = torch.tensor([[1.0, 1.0], [2.0, 1.0], [1.0, 2.0]])
    cb.train()(x)
    for k in (1, 2):
        assert (x - cb.embedding[k]).abs().sum(1).min() < 1e-6
        assert cb.cluster_size[k] == 1.0
    assert cb.cluster_size[0] > 1.0


def test_straight_through_gradient_and_values():
    cb = _codebook(torch.tensor([[0.0, 0.0], [1.0, 1.0]]), torch.tensor([5.0, 5.0]))
    z = torch.tensor([[0.9, 1.2], [0.1, -0.2]], requires_grad=True)
    out = cb.eval()(z)
    assert isinstance(out, QuantizerOutput)
    assert out.codes.tolist() == [1, 0] and out.perplexity.shape == out.usage.shape == ()
    assert torch.allclose(out.quantized, torch.tensor([[1.0, 1.0], [0.0, 0.0]]))
    (out.quantized * torch.tensor([[1.0, 2.0], [3.0, 4.0]])).sum().backward()
    assert torch.equal(z.grad, torch.tensor([[1.0, 2.0], [3.0, 4.0]]))
    assert out.commit_loss.item() == pytest.approx(((0.1**2 + 0.2**2) * 2) / 4)
    assert out.perplexity == pytest.approx(2.0) and out.usage == 1.0


def test_quantisation_stays_fp32_under_autocast():
    torch.manual_seed(0)
    cb = _codebook(torch.randn(64, 8), torch.ones(64) * 5)
    z = torch.randn(512, 8).bfloat16()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = cb.eval()(z)
    assert torch.equal(out.codes, cb.nearest(z.float()))
    assert out.quantized.dtype == torch.bfloat16


def test_residual_layers_reduce_error():
    torch.manual_seed(0)
    rq = ResidualQuantizer(num_layers=3, num_codes=16, dim=4).train()
    z = torch.randn(256, 4)
    for _ in range(5):
        out = rq(z)
    errs = [float((z - out.quantized[:, :k].sum(1)).pow(2).mean()) for k in (1, 2, 3)]
    assert errs[0] > errs[1] > errs[2]
    assert out.codes.shape == (256, 3) and out.perplexity.shape == (3,)


def test_stacked_output_joins_single_codebook_outputs():
    cb = _codebook(torch.tensor([[0.0, 0.0], [1.0, 1.0]]), torch.tensor([5.0, 5.0])).eval()
    first, second = cb(torch.tensor([[0.9, 1.2], [0.1, -0.2]])), cb(torch.tensor([[0.0, 0.1],
                                                                                  [0.1, 0.0]]))
    both = QuantizerOutput.stack([first, second])
    assert both.quantized.shape == (2, 2, 2) and both.codes.tolist() == [[1, 0], [0, 0]]
    assert torch.equal(both.quantized[:, 1], second.quantized)
    assert both.commit_loss == pytest.approx((first.commit_loss + second.commit_loss) / 2)
    assert both.perplexity.tolist() == pytest.approx([2.0, 1.0])
    assert both.usage.tolist() == [1.0, 0.5]


@pytest.mark.parametrize("kind", ["partvq", "rvq"])
def test_tokenizer_shapes_and_gradients(kind):
    torch.manual_seed(0)
    cfg = train_preset("tiny", kind=kind).tokenizer
    model = PartVQ(cfg, paper_partition().dims) if kind == "partvq" else ResidualVQ(cfg)
    x = torch.randn(5, 32, 263)  # 40 latent rows >= 32 entries: distinct initial entries
    out = model(x)
    g = 6
    assert out.reconstruction.shape == (5, 32, 263)
    assert out.quantizer.codes.shape == (5, 8, g)
    assert out.quantizer.quantized.shape == (5, 8, g, cfg.code_dim)
    out.reconstruction.abs().mean().backward()
    enc = model.encoders[0] if kind == "partvq" else model.encoder
    assert enc[0].weight.grad is not None and enc[0].weight.grad.abs().sum() > 0
    frozen = model.eval()(x).quantizer  # eval: no EMA step after choosing the codes
    # compared as vectors: tiny data can leave equal entries (e.g. zero residual layers)
    assert torch.allclose(model.embed(model.project(frozen.quantized.detach())),
                          model.embed(frozen.codes))
    with pytest.raises(ValueError, match="multiple of 4"):
        model(torch.randn(1, 30, 263))
