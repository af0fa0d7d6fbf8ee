"""FrozenTokenizer: round trips, frozen parameters, save/load with tamper detection, export."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tokenizer_data import make_folder, real_clips

from mogeflow.data import load_dataset
from mogeflow.fingerprint import FingerprintMismatch
from mogeflow.tokenizer.config import train_preset
from mogeflow.tokenizer.frozen import PAD_CODE, FrozenTokenizer, build_tokenizer, load_codes
from mogeflow.tokenizer.partition import discover_partition


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("tok_frozen")
    return load_dataset(make_folder(root / "data"), cache_dir=root / "cache", progress=False)


def _frozen(dataset, kind: str) -> FrozenTokenizer:
    """A tokenizer whose codebooks were initialised from real windows (one training pass)."""
    torch.manual_seed(0)
    cfg = train_preset("tiny", kind=kind).tokenizer
    table = dataset.clips("train")
    part = discover_partition([table.clip(i) for i in range(len(table))]) if kind == "partvq" \
        else None
    model = build_tokenizer(cfg, part)
    norm = dataset.normalizer("tokenizer")
    x = torch.from_numpy(np.stack([norm.normalize(table.clip(i)[:96]) for i in range(8)]))
    model.train()(x)
    return FrozenTokenizer(model, norm, part, dataset.fingerprint)


@pytest.fixture(scope="module")
def tok(dataset):
    return _frozen(dataset, "partvq")


def _raw(n=2, t=64):
    return torch.from_numpy(np.stack([c[:t] for c in real_clips()[:n]]))


def test_shapes_and_round_trips(tok):
    x = _raw()
    codes = tok.encode(x)
    assert codes.shape == (2, 16, 6) and codes.dtype == torch.long
    emb = tok.embed(codes)
    assert emb.shape == (2, 16, 6, tok.code_dim)
    assert torch.equal(tok.project(emb), codes)
    assert torch.equal(tok.embed(tok.project(emb + 1e-4)), emb)
    out = tok.decode(codes)
    assert out.shape == (2, 64, 263)
    assert torch.allclose(out, tok.decode(emb))
    assert tok.codebook(3).shape == (tok.num_codes, tok.code_dim)
    for g in range(6):
        assert torch.equal(emb[:, :, g], tok.codebook(g)[codes[:, :, g]])
    assert len(tok.group_names) == 6 and sorted(d for g in tok.groups for d in g) == list(
        range(263))


def test_everything_frozen(tok):
    assert all(not p.requires_grad for p in tok.model.parameters())
    x = _raw().requires_grad_(True)
    out = tok.decode(tok.encode(x))
    assert not out.requires_grad
    before = tok.codebook(0).clone()
    tok.encode(_raw())
    assert torch.equal(before, tok.codebook(0)), "encoding must not update codebooks"


def test_raw_in_raw_out(tok):
    x = _raw()
    assert torch.allclose(tok.denormalize(tok.normalize(x)), x, atol=1e-4)
    recon = tok.reconstruct(x)
    assert recon.shape == x.shape
    # normalised-space output would sit near 0; raw root height (dim 3) sits near 1 m
    assert recon[..., 3].mean() > 0.3


def test_lengths_encode_each_sequence_alone(tok):
    x = _raw(2, 64).clone()
    x[1, 40:] = 0.0
    with pytest.warns(UserWarning, match="not all multiples of 4"):
        codes = tok.encode(x, lengths=[64, 42])
    assert torch.equal(codes[0], tok.encode(x[:1])[0])
    assert torch.equal(codes[1, :10], tok.encode(x[1:2, :40])[0])
    assert (codes[1, 10:] == PAD_CODE).all()
    assert (tok.embed(codes)[1, 10:] == 0).all()
    with pytest.raises(ValueError, match="multiple of 4"):
        tok.encode(x[:, :62])
    with pytest.raises(ValueError, match="lengths must be"):
        tok.encode(x, lengths=[64, 80])


def test_bad_codes_and_states(tok):
    with pytest.raises(ValueError, match="codes must lie in"):
        tok.embed(torch.full((1, 2, 6), tok.num_codes))
    with pytest.raises(ValueError, match="states must end in"):
        tok.project(torch.zeros(1, 2, 5, tok.code_dim))


def test_save_load_and_tamper(tok, tmp_path):
    tok.save(tmp_path / "tok")
    back = FrozenTokenizer.load(tmp_path / "tok")
    assert back.fingerprint == tok.fingerprint
    assert back.dataset_fingerprint == tok.dataset_fingerprint
    assert back.group_names == tok.group_names
    x = _raw()
    assert torch.equal(back.encode(x), tok.encode(x))
    assert torch.allclose(back.decode(back.encode(x)), tok.decode(tok.encode(x)))
    with pytest.raises(FingerprintMismatch, match="tokenizer fingerprint mismatch"):
        FrozenTokenizer.load(tmp_path / "tok", expected_fingerprint="0" * 64)
    weights = tmp_path / "tok" / "weights.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 1
    weights.write_bytes(bytes(data))
    with pytest.raises(FingerprintMismatch, match="weights.safetensors"):
        FrozenTokenizer.load(tmp_path / "tok")
    with pytest.raises(FileNotFoundError, match="not a frozen tokenizer folder"):
        FrozenTokenizer.load(tmp_path)


def test_export_codes(tok, dataset, tmp_path):
    path = tok.export_codes(dataset, "val", tmp_path / "val_codes.npz", progress=False)
    export = load_codes(path, tok)
    samples = dataset.split("val")
    assert export.names == [s.name for s in samples]
    assert export.tokenizer_fingerprint == tok.fingerprint
    first = samples[0].features[:samples[0].length // 4 * 4]
    assert np.array_equal(export.codes[0], tok.encode(first[None])[0].numpy())
    other = _frozen(dataset, "rvq")
    with pytest.raises(FingerprintMismatch, match="tokenizer"):
        load_codes(path, other)


def test_rvq_has_the_same_interface(dataset, tmp_path):
    tok = _frozen(dataset, "rvq")
    codes = tok.encode(_raw())
    assert codes.shape == (2, 16, 6) and tok.group_names[0] == "layer0"
    assert tok.decode(codes).shape == (2, 64, 263)
    back = FrozenTokenizer.load(tok.save(tmp_path / "rvq"))
    assert back.kind == "rvq" and torch.equal(back.encode(_raw()), codes)
