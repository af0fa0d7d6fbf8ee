"""The repeated, seeded protocol: reproducibility, recorded protocol, intervals, bad inputs."""

import json

import numpy as np
import pytest
import torch
from eval_corpus import fixture_corpus as fixture_corpus_fixture
from eval_corpus import one_thread as one_thread_fixture

from mogeflow.eval.evaluator import EvaluatorConfig, TextMotionEvaluator
from mogeflow.eval.protocol import (
    REAL_ROW,
    Interval,
    Reconstruction,
    evaluate,
    interval,
    repeat_seed,
    tokenizer_reconstruction,
)
from mogeflow.eval.words import WordVectors
from mogeflow.fingerprint import FingerprintMismatch

fixture_corpus = fixture_corpus_fixture
one_thread = one_thread_fixture


@pytest.fixture(scope="module")
def evaluator(fixture_corpus):
    torch.manual_seed(0)
    config = EvaluatorConfig(movement_hidden=32, movement_latent=32, text_hidden=32,
                             motion_hidden=32, embed_dim=32)
    return TextMotionEvaluator(config, WordVectors.glove_6b_50d(), fixture_corpus.mean,
                               fixture_corpus.std,
                               dataset_fingerprint=fixture_corpus.fingerprint).freeze()


def lookup_generator(dataset):
    """Returns a real training motion with the same caption (a retrieval baseline)."""
    by_text = {}
    for s in dataset.split("train"):
        for c in s.captions:
            by_text.setdefault(c.text, []).append(s.features)

    def generate(captions, lengths, seed):
        rng = np.random.default_rng(seed)
        out = []
        for text, n in zip(captions, lengths, strict=True):
            pool = by_text[text]
            clip = pool[rng.integers(len(pool))]
            out.append(np.resize(clip, (int(n), clip.shape[1])) if len(clip) < n else clip[:n])
        return out

    return generate


def noise_generator(dataset):
    def generate(captions, lengths, seed):
        rng = np.random.default_rng(seed)
        return [(dataset.mean + dataset.std * rng.normal(size=(int(n), dataset.feature_dim)))
                .astype(np.float32) for n in lengths]

    return generate


def test_protocol_is_reproducible_from_the_seed(fixture_corpus, evaluator, one_thread):
    gens = {"lookup": lookup_generator(fixture_corpus), "noise": noise_generator(fixture_corpus)}
    kw = dict(repeats=3, evaluator=evaluator, mm_prompts=3, mm_samples=10, progress=False)
    a = evaluate(gens, fixture_corpus, seed=0, **kw)
    b = evaluate(gens, fixture_corpus, seed=0, **kw)
    c = evaluate(gens, fixture_corpus, seed=1, **kw)
    assert a.rows == b.rows
    assert a.rows != c.rows
    assert list(a.rows) == [REAL_ROW, "lookup", "noise"]
    assert len(a.rows["noise"]["FID"]) == 3
    assert "MultiModality" in a.rows["noise"] and "MultiModality" not in a.rows[REAL_ROW]
    s = a.summary()
    # Real crops sit near the reference pass; noise does not.
    assert s[REAL_ROW]["FID"].mean < s["lookup"]["FID"].mean < s["noise"]["FID"].mean
    assert s["noise"]["MultiModality"].mean > 0


def test_a_rows_scores_do_not_depend_on_the_other_rows(fixture_corpus, evaluator, one_thread):
    kw = dict(repeats=2, evaluator=evaluator, mm_prompts=2, mm_samples=10, progress=False)
    noise = noise_generator(fixture_corpus)
    alone = evaluate({"noise": noise}, fixture_corpus, **kw)
    second = evaluate({"lookup": lookup_generator(fixture_corpus), "noise": noise},
                      fixture_corpus, **kw)
    assert alone.rows["noise"] == second.rows["noise"]
    # and each row sees the same draws: two copies of one generator score identically
    twice = evaluate({"a": noise, "b": noise}, fixture_corpus, **kw)
    assert twice.rows["a"] == twice.rows["b"] == alone.rows["noise"]


def test_interval_below_means_apart():
    assert Interval(1.0, 0.2).below(Interval(1.5, 0.2))
    assert not Interval(1.0, 0.3).below(Interval(1.5, 0.3))  # overlapping: no order
    assert not Interval(1.5, 0.1).below(Interval(1.0, 0.1))


def test_identity_reconstruction_scores_like_the_real_row(fixture_corpus, evaluator):
    identity = Reconstruction(lambda motions: motions)
    result = evaluate({"identity": identity}, fixture_corpus, repeats=2, evaluator=evaluator,
                      mm_prompts=2, mm_samples=10, progress=False)
    identity_row = dict(result.rows["identity"])
    # Smoothness ratios to real motion exist only for generated rows; the identity's are 1.
    assert identity_row.pop("yaw_travel_ratio") == [1.0, 1.0]
    assert identity_row.pop("jerk_ratio") == [1.0, 1.0]
    assert identity_row == result.rows[REAL_ROW]
    assert "MultiModality" not in result.rows["identity"]
    with pytest.raises(ValueError, match="needs the real motions"):
        identity(["a"], np.array([40]), 0)


class _HalvingTokenizer:
    """Stands in for a FrozenTokenizer: halves features, zeroes frames past the length."""

    downsample = 4

    def reconstruct(self, features, lengths):
        out = features * 0.5
        for i, n in enumerate(lengths.tolist()):
            out[i, n:] = 0
        return out


def test_tokenizer_reconstruction_batches_and_cuts_to_lengths():
    rng = np.random.default_rng(0)
    motions = [rng.normal(size=(n, 263)).astype(np.float32) for n in (40, 47, 196)]
    rebuilt = tokenizer_reconstruction(_HalvingTokenizer(), batch_size=2)(
        ["a", "b", "c"], np.array([40, 47, 196]), 0, motions=motions)
    assert [r.shape[0] for r in rebuilt] == [40, 44, 196]
    for m, r in zip(motions, rebuilt, strict=True):
        np.testing.assert_allclose(r, 0.5 * m[:len(r)], rtol=1e-6)


def test_protocol_json_records_everything(fixture_corpus, evaluator, tmp_path):
    result = evaluate(noise_generator(fixture_corpus), fixture_corpus, repeats=2, seed=5,
                      evaluator=evaluator, mm_prompts=0, progress=False, name="noise")
    path = result.save(tmp_path / "r.json")
    data = json.loads(path.read_text())
    p = data["protocol"]
    assert p["split"] == "test" and p["batch_size"] == 32 and p["repeats"] == 2
    assert p["seed"] == 5 and p["repeat_seeds"] == [repeat_seed(5, 0), repeat_seed(5, 1)]
    assert p["samples_in_split"] == 72 and p["samples_per_repeat"] == 64
    assert p["dataset"]["fingerprint"] == fixture_corpus.fingerprint
    assert p["evaluator"]["fingerprint"] == evaluator.fingerprint
    assert p["diversity_pairs"] == 64
    assert any("left out" in n for n in data["notes"])
    # The corpus's "xqzzy" is not a GloVe word: counted once per encoded caption.
    assert set(p["missing_words"]) == {"xqzzy"} and p["missing_words"]["xqzzy"] > 0
    assert any("xqzzy" in n and "'unk'" in n for n in data["notes"])
    fid = data["per_repeat"]["noise"]["FID"]
    assert data["summary"]["noise"]["FID"]["half_width"] == pytest.approx(
        1.96 * np.std(fid) / np.sqrt(2))
    table = result.table()
    assert table.splitlines()[0].startswith("| row | R@1 | R@2 | R@3 | FID")
    assert "| noise |" in table and "±" in table


def test_interval_half_width():
    iv = interval([1.0, 2.0, 3.0, 4.0])
    assert iv.mean == 2.5
    assert iv.half_width == pytest.approx(1.96 * np.sqrt(1.25) / 2)


def test_protocol_refuses_another_dataset_unless_allowed(fixture_corpus):
    torch.manual_seed(0)
    other = TextMotionEvaluator(
        EvaluatorConfig(movement_hidden=8, movement_latent=8, text_hidden=8, motion_hidden=8,
                        embed_dim=8), WordVectors.glove_6b_50d(), fixture_corpus.mean,
        fixture_corpus.std, dataset_fingerprint="f" * 64).freeze()
    with pytest.raises(FingerprintMismatch, match="allow_mismatch"):
        evaluate(None, fixture_corpus, repeats=1, evaluator=other, progress=False)
    result = evaluate(None, fixture_corpus, repeats=1, evaluator=other, progress=False,
                      allow_mismatch=True)
    assert result.protocol["evaluator"]["allow_mismatch"] is True


@pytest.mark.parametrize("bad, message", [
    (lambda c, n, s: [np.zeros((int(k), 10), np.float32) for k in n], "expected \\(T, 263\\)"),
    (lambda c, n, s: [np.zeros((int(k), 263), np.float32) for k in n][:-1], "returned 31"),
    (lambda c, n, s: [np.full((int(k), 263), np.nan, np.float32) for k in n], "NaN"),
])
def test_protocol_rejects_bad_generator_output(fixture_corpus, evaluator, bad, message):
    with pytest.raises(ValueError, match=message):
        evaluate(bad, fixture_corpus, repeats=1, evaluator=evaluator, mm_prompts=0,
                 progress=False)
