"""Generic RVQ + flow: the residual terminal projection and the pipeline over a ResidualVQ."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mogeflow.flow.code_captions import CodeCaptionSet
from mogeflow.flow.prior import load_prior
from mogeflow.flow.residual import ResidualProjection, residual_project
from mogeflow.flow.train import FlowTrainConfig, train_flow
from mogeflow.pipeline import MoGeFlowPipeline
from mogeflow.tokenizer.config import train_preset
from mogeflow.tokenizer.train import train_tokenizer
from tests.flow_fakes import FakeTextEncoder


@pytest.fixture(scope="module")
def rvq(builtin_tiny, tmp_path_factory):
    """A ResidualVQ (3 layers) trained briefly on the tiny corpus."""
    out = tmp_path_factory.mktemp("rvq")
    config = train_preset("tiny", kind="rvq", steps=30, val_every=30, checkpoint_every=30)
    config.tokenizer.num_layers = 3
    return train_tokenizer(builtin_tiny, config, out, progress=False).tokenizer


def _clips(dataset, n=4, frames=64):
    return torch.from_numpy(np.stack([s.features[:frames] for s in dataset.split("train")
                                      if s.length >= frames][:n]))


def test_exact_sums_of_layer_codes_project_back(rvq, builtin_tiny):
    codes = rvq.encode(_clips(builtin_tiny))
    assert torch.equal(residual_project(rvq, rvq.embed(codes)), codes)
    g = torch.Generator().manual_seed(0)
    random_codes = torch.randint(0, rvq.num_codes, (2, 5, 3), generator=g)
    assert torch.equal(residual_project(rvq, rvq.embed(random_codes)), random_codes)


def test_projection_of_an_unsplit_latent_is_the_encoders_quantisation(rvq, builtin_tiny):
    x = _clips(builtin_tiny)
    z = rvq.model.encoder(rvq.normalize(x).transpose(1, 2)).transpose(1, 2)
    state = torch.zeros(*z.shape[:2], rvq.num_groups, rvq.code_dim)
    state[:, :, 0] = z  # all of the target in layer 0: the residual chain must recover it
    assert torch.equal(residual_project(rvq, state), rvq.encode(x))
    # independent per-layer projection would not: layers 1.. see zeros
    assert not torch.equal(rvq.project(state), rvq.encode(x))


def test_residual_projection_rejects_wrong_shapes_and_tokenizers(rvq, tiny_tokenizer):
    with pytest.raises(ValueError, match="layers"):
        residual_project(rvq, torch.zeros(2, 4, rvq.code_dim))
    with pytest.raises(ValueError, match="ResidualVQ"):
        ResidualProjection(tiny_tokenizer)


def test_flow_over_rvq_generates_raw_features(rvq, builtin_tiny, tmp_path):
    sets = [CodeCaptionSet.from_export(rvq.export_codes(builtin_tiny, s, tmp_path / f"{s}.npz",
                                                        progress=False), builtin_tiny, rvq)
            for s in ("train", "val")]
    encoder = FakeTextEncoder()
    folder = train_flow(rvq, *sets, FlowTrainConfig.for_preset("tiny", steps=5, val_every=5,
                                                               val_batches=1),
                        tmp_path / "flow", text_encoder=encoder, progress=False)
    prior, space, info = load_prior(folder, tokenizer_fingerprint=rvq.fingerprint)
    view = ResidualProjection(rvq)
    assert view.fingerprint == rvq.fingerprint and view.num_groups == 3
    pipe = MoGeFlowPipeline(prior, space, view, encoder, info)
    motions = pipe(["a person walks", "someone jumps"], [40, 84], steps=2, seed=0)
    assert [m.features.shape for m in motions] == [(40, 263), (84, 263)]
    for m in motions:  # the nearest terminal's codes are residual-projection fixed points
        codes = torch.from_numpy(m.codes)[None]
        assert torch.equal(residual_project(rvq, rvq.embed(codes)), codes)
        np.testing.assert_allclose(m.features, rvq.decode(codes)[0].numpy(), atol=1e-5)
    out = pipe.generate_fn(["walk"], np.array([60]), 1, steps=2)
    assert out[0].shape == (60, 263) and out[0].dtype == np.float32
