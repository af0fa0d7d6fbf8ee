"""Text encoders: the real MiniLM model, its caption cache, CLIP's errors."""

import pytest
import torch

from mogeflow.text import (
    UNCONDITIONAL,
    CaptionEmbeddingCache,
    CLIPTextEncoder,
    MiniLMTextEncoder,
    TextEmbedding,
    TextEncoderConfig,
    build_text_encoder,
)


@pytest.fixture(scope="module")
def minilm():
    return MiniLMTextEncoder()


def test_minilm_shapes_mask_and_frozen(minilm):
    emb = minilm.encode(["a person walks forward", "jump", UNCONDITIONAL])
    assert emb.tokens.shape[0] == 3 and emb.tokens.shape[2] == 384
    assert emb.mask.dtype == torch.bool and emb.mask.shape == emb.tokens.shape[:2]
    # [CLS] + words + [SEP]; "" still has its two special tokens (a real null input)
    assert emb.mask.sum(1).tolist()[2] == 2 and emb.mask.sum(1)[0] > emb.mask.sum(1)[1]
    torch.testing.assert_close(emb.pooled.norm(dim=-1), torch.ones(3))
    assert not any(p.requires_grad for p in minilm.model.parameters())
    assert not minilm.model.training


def test_minilm_similar_captions_are_closer(minilm):
    pooled = minilm.encode(["a person walks forward slowly", "someone strolls ahead",
                            "a man throws a ball overhead with his right hand"]).pooled
    similar = float(pooled[0] @ pooled[1])
    unrelated = float(pooled[0] @ pooled[2])
    assert similar > unrelated + 0.1


def test_padding_does_not_change_a_caption(minilm):
    alone = minilm.encode(["jump"])
    batched = minilm.encode(["jump", "a person walks forward then turns around and sits"])
    n = int(alone.mask.sum())
    torch.testing.assert_close(batched.tokens[0, :n], alone.tokens[0, :n], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(batched.pooled[0], alone.pooled[0], atol=1e-5, rtol=1e-4)


def test_fingerprint_depends_on_settings(minilm):
    other = MiniLMTextEncoder(TextEncoderConfig(max_tokens=16))
    assert len(minilm.fingerprint) == 64 and other.fingerprint != minilm.fingerprint
    assert MiniLMTextEncoder().fingerprint == minilm.fingerprint


class _Counting:
    def __init__(self, encoder):
        self.encoder, self.calls = encoder, 0
        self.fingerprint = encoder.fingerprint

    def encode(self, captions):
        self.calls += len(captions)
        return self.encoder.encode(captions)


def test_cache_encodes_each_caption_once_and_persists(minilm, tmp_path):
    counting = _Counting(minilm)
    cache = CaptionEmbeddingCache(tmp_path, counting)
    first = cache.lookup(["a person jumps", "walk", "a person jumps"])
    assert counting.calls == 2 and len(cache) == 2
    cache.lookup(["walk", "a person jumps"])
    assert counting.calls == 2
    # a new process: read from disk, nothing re-encoded
    counting2 = _Counting(minilm)
    again = CaptionEmbeddingCache(tmp_path, counting2).lookup(["a person jumps", "walk"])
    assert counting2.calls == 0
    direct = minilm.encode(["a person jumps", "walk"])
    torch.testing.assert_close(again.pooled, direct.pooled)
    assert torch.equal(again.mask, direct.mask)
    torch.testing.assert_close(again.tokens[again.mask], direct.tokens[direct.mask])
    torch.testing.assert_close(first.pooled[0], first.pooled[2])


def test_two_caches_writing_the_same_file_at_once_both_succeed(minilm, tmp_path, monkeypatch):
    """Two trainings side by side share a caption cache: the second writer finishing while the
    first is still writing must not move the first one's file away."""
    import numpy as np

    first = CaptionEmbeddingCache(tmp_path, minilm)
    second = CaptionEmbeddingCache(tmp_path, minilm)
    second.add(["a person waves"])
    savez = np.savez
    interleaved = []

    def savez_then_the_other_writes(file, **arrays):
        savez(file, **arrays)
        if not interleaved:
            interleaved.append(True)
            second._write()

    monkeypatch.setattr(np, "savez", savez_then_the_other_writes)
    first.add(["a person jumps"])
    assert interleaved
    assert sorted(p.name for p in tmp_path.iterdir()) == [first.path.name]
    assert len(CaptionEmbeddingCache(tmp_path, minilm)) == 1


def test_cache_is_keyed_by_encoder(minilm, tmp_path):
    CaptionEmbeddingCache(tmp_path, minilm).add(["walk"])
    other = MiniLMTextEncoder(TextEncoderConfig(max_tokens=16))
    cache = CaptionEmbeddingCache(tmp_path, other)
    assert len(cache) == 0 and cache.path.name != CaptionEmbeddingCache(tmp_path, minilm).path.name


def test_text_embedding_cat_and_select():
    a = TextEmbedding(torch.ones(2, 3, 4), torch.ones(2, 3, dtype=torch.bool), torch.ones(2, 4))
    b = TextEmbedding(torch.zeros(1, 5, 4), torch.ones(1, 5, dtype=torch.bool), torch.zeros(1, 4))
    c = TextEmbedding.cat([a, b])
    assert c.tokens.shape == (3, 5, 4) and c.mask[:2, 3:].sum() == 0 and c.mask[2].all()
    s = c.select(torch.tensor([0, 1]))
    assert s.tokens.shape == (2, 3, 4)


def test_bad_captions(minilm):
    for bad in (None, "a single string", ["ok", None], ["ok", 3]):
        with pytest.raises(ValueError, match="captions"):
            minilm.encode(bad)
    with pytest.raises(ValueError, match="empty"):
        minilm.encode([])


def test_clip_errors_are_clear(tmp_path):
    with pytest.raises(FileNotFoundError, match="CLIP weights not found"):
        CLIPTextEncoder(tmp_path / "missing.pt")
    with pytest.raises(FileNotFoundError, match="CLIP weights not found"):
        build_text_encoder(TextEncoderConfig(kind="clip", clip_path=""))
    weights = tmp_path / "ViT-B-32.pt"
    weights.write_bytes(b"not really weights")
    try:
        import open_clip  # noqa: F401
    except ImportError:
        try:
            import clip  # noqa: F401
        except ImportError:
            with pytest.raises(ImportError, match="open_clip"):
                CLIPTextEncoder(weights)
    with pytest.raises(ValueError, match="unknown text encoder"):
        build_text_encoder(TextEncoderConfig(kind="t5"))
