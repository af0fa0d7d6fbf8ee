"""The generation-level shuffled control (`ShuffledCodebook`) on the shipped PartVQ and real
clips: codes keep their meaning to the decoder, only the geometry the flow sees is scrambled."""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch
from conftest import fixture_path

from mogeflow import pretrained
from mogeflow.diagnostics.shuffled_codebook import ShuffledCodebook
from mogeflow.fingerprint import FingerprintMismatch
from mogeflow.flow.code_captions import CodeCaptionSet
from mogeflow.flow.codespace import CodeSpace
from mogeflow.flow.train import FlowTrainConfig, train_flow
from mogeflow.pipeline import MoGeFlowPipeline
from mogeflow.text import MiniLMTextEncoder
from mogeflow.tokenizer.frozen import PAD_CODE, FrozenTokenizer

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def shipped():
    return FrozenTokenizer.load(pretrained.pretrained_tokenizer_folder())


@pytest.fixture(scope="module")
def real_codes(shipped):
    """(1, T', P) codes of the official HumanML3D sample clip 012314 under the shipped PartVQ."""
    features = np.load(fixture_path("humanml3d_sample/new_joint_vecs/012314.npy"))
    frames = len(features) // 4 * 4
    return shipped.encode(torch.from_numpy(features[None, :frames]).float())


def test_codes_decode_as_before_and_round_trip_through_their_new_embeddings(shipped,
                                                                             real_codes):
    shuffled = ShuffledCodebook(shipped, seed=0)
    np.testing.assert_array_equal(shuffled.decode(real_codes).numpy(),
                                  shipped.decode(real_codes).numpy())
    states = shuffled.embed(real_codes)
    assert torch.equal(shuffled.project(states), real_codes)
    assert torch.equal(shipped.project(states), shuffled.perm[
        torch.arange(shipped.num_groups), real_codes])
    moved = (states - shipped.embed(real_codes)).abs().amax(-1) > 0
    assert moved.float().mean() > 0.9


def test_padding_stays_padding(shipped, real_codes):
    codes = real_codes.clone()
    codes[0, -3:] = PAD_CODE
    shuffled = ShuffledCodebook(shipped, seed=0)
    states = shuffled.embed(codes)
    assert not states[0, -3:].any() and states[0, :-3].abs().sum(-1).gt(0).all()


def test_the_flow_space_statistics_are_kept_and_the_neighbours_are_not(shipped):
    shuffled = ShuffledCodebook(shipped, seed=0)
    real, mixed = CodeSpace.from_tokenizer(shipped), CodeSpace.from_tokenizer(shuffled)
    torch.testing.assert_close(mixed.mean, real.mean)
    torch.testing.assert_close(mixed.std, real.std)
    same_neighbour = []
    for p in range(shipped.num_groups):
        for book in (shipped.codebook(p), shuffled.codebook(p)):
            d = torch.cdist(book, book).fill_diagonal_(float("inf"))
            same_neighbour.append(d.argmin(1))
        same_neighbour[-2:] = [(same_neighbour[-2] == same_neighbour[-1]).float().mean()]
    # each code's nearest other code: kept by chance for ~1/127 of codes, not ~all
    assert float(torch.stack(same_neighbour).mean()) < 0.05


def test_the_permutation_and_fingerprint_follow_the_seed(shipped):
    a, b, c = (ShuffledCodebook(shipped, seed=s) for s in (0, 0, 1))
    assert torch.equal(a.perm, b.perm) and a.fingerprint == b.fingerprint
    assert not torch.equal(a.perm, c.perm) and a.fingerprint != c.fingerprint
    assert shipped.fingerprint not in (a.fingerprint, c.fingerprint)
    for p in range(shipped.num_groups):
        assert sorted(a.perm[p].tolist()) == list(range(shipped.num_codes))


def test_continuous_decoding_and_a_residual_tokenizer_are_refused(shipped, real_codes):
    shuffled = ShuffledCodebook(shipped, seed=0)
    with pytest.raises(ValueError, match="terminal='nearest'"):
        shuffled.decode(shuffled.embed(real_codes))
    with pytest.raises(ValueError, match="PartVQ group codebooks; got a rvq"):
        ShuffledCodebook(types.SimpleNamespace(kind="rvq"))


def test_a_prior_trained_on_it_samples_through_it_and_refuses_the_real_tokenizer(
        tiny_tokenizer, builtin_tiny, tmp_path):
    real = tiny_tokenizer
    sets = [CodeCaptionSet.from_export(real.export_codes(builtin_tiny, s, tmp_path / f"{s}.npz",
                                                         progress=False), builtin_tiny, real)
            for s in ("train", "val")]
    shuffled = ShuffledCodebook(real, seed=0)
    config = FlowTrainConfig.for_preset("tiny", steps=2, batch_size=4, val_batches=1)
    prior = train_flow(shuffled, *sets, config, tmp_path / "flow", text_encoder=MiniLMTextEncoder(),
                       progress=False)
    with pytest.raises(FingerprintMismatch, match="tokenizer fingerprint mismatch"):
        MoGeFlowPipeline.from_pretrained(prior, tokenizer=real)
    pipe = MoGeFlowPipeline.from_pretrained(prior, tokenizer=shuffled)
    if pipe.prior.field.config.velocity_head == "codebook":
        torch.testing.assert_close(pipe.prior.field.codebooks,
                                   CodeSpace.from_tokenizer(shuffled).flow_codebooks(shuffled))
    motion = pipe(["a person walks forward"], [48], steps=2, guidance=2.0, seed=0,
                  terminal="nearest")[0]
    decoded = real.decode(torch.from_numpy(motion.codes)[None])[0].numpy()
    np.testing.assert_allclose(motion.features, decoded, atol=1e-5)
