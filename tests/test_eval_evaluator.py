"""The evaluator: published module names/shapes, safe loading, GloVe lookup, training, refusal."""

import json
import pickle
from collections import OrderedDict

import numpy as np
import pytest
import torch
from eval_corpus import fixture_corpus as fixture_corpus_fixture
from eval_corpus import one_thread as one_thread_fixture

from mogeflow.eval.evaluator import (
    EvaluatorConfig,
    TextMotionEvaluator,
    load_official_evaluator,
)
from mogeflow.eval.train_evaluator import (
    EvaluatorTrainConfig,
    contrastive_loss,
    load_evaluator,
    main,
    train_evaluator,
)
from mogeflow.eval.words import POS_CLASSES, POS_INDEX, WordVectors, load_plain_pickle, pos_class
from mogeflow.fingerprint import FingerprintMismatch
from mogeflow.training import Progress

fixture_corpus = fixture_corpus_fixture
one_thread = one_thread_fixture

# The published checkpoint's parameter shapes (HumanML3D, D = 263), written out by hand.
PUBLISHED_SHAPES = {
    "movement_encoder": {
        "main.0.weight": (512, 259, 4), "main.0.bias": (512,),
        "main.3.weight": (512, 512, 4), "main.3.bias": (512,),
        "out_net.weight": (512, 512), "out_net.bias": (512,),
    },
    "text_encoder": {
        "pos_emb.weight": (300, 15), "pos_emb.bias": (300,),
        "input_emb.weight": (512, 300), "input_emb.bias": (512,),
        **{f"gru.{k}_l0{d}": s for d in ("", "_reverse")
           for k, s in (("weight_ih", (1536, 512)), ("weight_hh", (1536, 512)),
                        ("bias_ih", (1536,)), ("bias_hh", (1536,)))},
        "output_net.0.weight": (512, 1024), "output_net.0.bias": (512,),
        "output_net.1.weight": (512,), "output_net.1.bias": (512,),
        "output_net.3.weight": (512, 512), "output_net.3.bias": (512,),
        "hidden": (2, 1, 512),
    },
    "motion_encoder": {
        "input_emb.weight": (1024, 512), "input_emb.bias": (1024,),
        **{f"gru.{k}_l0{d}": s for d in ("", "_reverse")
           for k, s in (("weight_ih", (3072, 1024)), ("weight_hh", (3072, 1024)),
                        ("bias_ih", (3072,)), ("bias_hh", (3072,)))},
        "output_net.0.weight": (1024, 2048), "output_net.0.bias": (1024,),
        "output_net.1.weight": (1024,), "output_net.1.bias": (1024,),
        "output_net.3.weight": (512, 1024), "output_net.3.bias": (512,),
        "hidden": (2, 1, 1024),
    },
}


def write_official_glove(folder, words, dim=300, seed=0):
    folder.mkdir(parents=True, exist_ok=True)
    vocab = ["sos", "eos", "unk", *words]
    np.save(folder / "our_vab_data.npy",
            np.random.default_rng(seed).normal(size=(len(vocab), dim)).astype(np.float32))
    (folder / "our_vab_words.pkl").write_bytes(pickle.dumps(vocab))
    (folder / "our_vab_idx.pkl").write_bytes(pickle.dumps({w: i for i, w in enumerate(vocab)}))
    return folder


def write_official_checkpoint(path, seed=0):
    g = torch.Generator().manual_seed(seed)
    state = {key: OrderedDict((k, torch.randn(s, generator=g)) for k, s in shapes.items())
             for key, shapes in PUBLISHED_SHAPES.items()}
    # Training checkpoints also carry optimiser states and counters: plain data, still loadable.
    weights = [torch.nn.Parameter(t) for t in state["text_encoder"].values()]
    adam = torch.optim.Adam(weights)
    sum(w.sum() for w in weights).backward()
    adam.step()
    state.update(epoch=27, iter=1000, opt_text_encoder=adam.state_dict())
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(state, path)
    return state


def test_module_names_and_shapes_match_the_published_checkpoint():
    config = EvaluatorConfig.official("t2m")
    words = WordVectors(np.zeros((3, 300)), {"sos": 0, "eos": 1, "unk": 2}, source="t",
                        fingerprint="t")
    model = TextMotionEvaluator(config, words, np.zeros(263), np.ones(263),
                                dataset_fingerprint="x")
    for key, shapes in PUBLISHED_SHAPES.items():
        got = {k: tuple(v.shape) for k, v in getattr(model, key).state_dict().items()}
        assert got == shapes, key
    kit = EvaluatorConfig.official("kit")
    assert (kit.feature_dim, kit.skeleton) == (251, "kit")
    with pytest.raises(ValueError, match="must be one of"):
        EvaluatorConfig.official("humanml")


def test_load_official_evaluator_from_published_layout(tmp_path):
    ckpt_dir = tmp_path / "checkpoints"
    state = write_official_checkpoint(ckpt_dir / "t2m" / "text_mot_match" / "model" / "finest.tar")
    glove = write_official_glove(tmp_path / "glove", ["person", "walk", "forward"])
    with pytest.raises(FileNotFoundError, match="mean=/std="):
        load_official_evaluator(ckpt_dir, glove, "t2m")
    meta = ckpt_dir / "t2m" / "Comp_v6_KLD005" / "meta"
    meta.mkdir(parents=True)
    np.save(meta / "mean.npy", np.zeros(263, np.float32))
    np.save(meta / "std.npy", np.full(263, 2.0, np.float32))
    model = load_official_evaluator(ckpt_dir, glove, "t2m")
    assert torch.equal(model.text_encoder.hidden, state["text_encoder"]["hidden"])
    assert torch.equal(model.motion_encoder.gru.weight_hh_l0_reverse,
                       state["motion_encoder"]["gru.weight_hh_l0_reverse"])
    assert float(model.std[0]) == 2.0 and not model.training
    rng = np.random.default_rng(0)
    motion = model.encode_motions([rng.normal(size=(64, 263)).astype(np.float32)])
    text = model.encode_texts([["a/DET", "person/NOUN", "walk/VERB", "forward/ADV"]])
    assert motion.shape == (1, 512) and text.shape == (1, 512)
    assert np.isfinite(motion).all() and np.isfinite(text).all()
    assert model.words.missing == {"a": 1}


def test_official_loader_names_missing_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="finest.tar"):
        load_official_evaluator(tmp_path, tmp_path, "kit")
    write_official_checkpoint(tmp_path / "kit" / "text_mot_match" / "model" / "finest.tar")
    with pytest.raises(FileNotFoundError, match="our_vab_words.pkl"):
        load_official_evaluator(tmp_path, tmp_path / "glove", "kit")


class _NotATensor:
    pass


def test_official_loader_refuses_files_that_need_unpickling(tmp_path):
    path = tmp_path / "t2m" / "text_mot_match" / "model" / "finest.tar"
    path.parent.mkdir(parents=True)
    torch.save({"movement_encoder": _NotATensor()}, path)
    glove = write_official_glove(tmp_path / "glove", ["walk"])
    with pytest.raises(ValueError, match="Unsupported global.*_NotATensor.*does not unpickle"):
        load_official_evaluator(tmp_path, glove, "t2m", mean=np.zeros(263), std=np.ones(263))


def test_plain_pickle_reader_refuses_code(tmp_path):
    ok = tmp_path / "ok.pkl"
    ok.write_bytes(pickle.dumps({"walk": 3, "run": [1, 2.5, "x"]}))
    assert load_plain_pickle(ok) == {"walk": 3, "run": [1, 2.5, "x"]}
    bad = tmp_path / "bad.pkl"
    bad.write_bytes(pickle.dumps(OrderedDict(a=1)))  # needs a global: collections.OrderedDict
    with pytest.raises(ValueError, match="refusing to load collections.OrderedDict"):
        load_plain_pickle(bad)


def test_glove_lookup_pos_classes_and_missing_words():
    words = WordVectors.glove_6b_50d()
    assert words.dim == 50 and len(words.index) == 400_000
    np.testing.assert_allclose(words.vector("the")[:3], [0.418, 0.24968, -0.41242], rtol=1e-5)
    tokens = ["a/DET", "person/NOUN", "kick/VERB", "left/ADJ", "quickly/ADV", "zzqxv/NOUN",
              "with/ADP", "xxyyq/VERB", "hand/NOUN", "cat/INTJ"]
    emb, pos, length = words.encode(tokens)
    assert emb.shape == (22, 50) and pos.shape == (22, 15) and length == len(tokens) + 2
    assert pos.sum(1).tolist() == [1.0] * 22
    classes = [POS_CLASSES[i] for i in pos.argmax(1)[:length]]
    assert classes == ["OTHER", "DET", "NOUN", "Act_VIP", "Loc_VIP", "Desc_VIP", "OTHER", "ADP",
                       "OTHER", "Body_VIP", "OTHER", "OTHER"]
    np.testing.assert_array_equal(emb[6], words.vector("unk"))  # missing word -> unk
    np.testing.assert_array_equal(emb[0], words.vector("sos"))
    np.testing.assert_array_equal(emb[length - 1], words.vector("eos"))
    np.testing.assert_array_equal(emb[length:], np.tile(words.vector("unk"), (22 - length, 1)))
    assert words.missing == {"zzqxv": 1, "xxyyq": 1}
    assert "2 token(s) of 2 distinct word(s) missing" in words.missing_report()
    long_emb, _, long_len = words.encode(["walk/VERB"] * 30)
    assert long_len == 22 and long_emb.shape == (22, 50)
    assert pos_class("walk", "NOUN") == POS_INDEX["Act_VIP"]
    assert pos_class("person", "XYZ") == POS_INDEX["OTHER"]


def test_contrastive_loss_prefers_matched_pairs_and_masks_duplicate_captions():
    t = torch.eye(4) * 3
    ids = torch.arange(4)
    good = contrastive_loss(t, t.clone(), ids, temperature=1.0)
    bad = contrastive_loss(t, t.roll(1, 0), ids, temperature=1.0)
    assert good < 0.01 < bad
    # Samples 0 and 1 share a caption (same text embedding) and move alike: as negatives of
    # each other they would cost log(2) per row; masked as duplicates they cost nothing.
    pair = t.clone()
    pair[1] = pair[0]
    unmasked = contrastive_loss(pair, pair, ids, temperature=1.0)
    masked = contrastive_loss(pair, pair, torch.tensor([0, 0, 1, 2]), temperature=1.0)
    assert masked < 0.01
    assert unmasked == pytest.approx(0.5 * np.log(2), abs=0.01)


TINY = EvaluatorTrainConfig(
    model=EvaluatorConfig(movement_hidden=32, movement_latent=32, text_hidden=32,
                          motion_hidden=32, embed_dim=32),
    steps=40, batch_size=16, val_every=20, checkpoint_every=20, warmup_steps=5, lr=3e-3)


def test_train_save_load_roundtrip_and_dataset_refusal(fixture_corpus, tmp_path, one_thread):
    model = train_evaluator(fixture_corpus, TINY, out_dir=tmp_path / "ev", progress=False)
    report = model.training_report
    assert report["missing_words"]["train_tokens"] > 0 and "xqzzy" in report["missing_words"][
        "report"]
    history = (tmp_path / "ev" / "history.jsonl").read_text().splitlines()
    assert len(history) == TINY.steps
    loaded = TextMotionEvaluator.load(tmp_path / "ev")
    assert loaded.fingerprint == model.fingerprint
    clips = [s.features for s in fixture_corpus.split("test")[:5]]
    np.testing.assert_allclose(loaded.encode_motions(clips), model.encode_motions(clips),
                               rtol=1e-5, atol=1e-5)
    loaded.check_dataset(fixture_corpus.fingerprint)
    with pytest.raises(FingerprintMismatch, match="allow_mismatch=True"):
        loaded.check_dataset("0" * 64, source="another dataset")
    loaded.check_dataset("0" * 64, allow_mismatch=True)
    # Altered weights no longer match the recorded fingerprint.
    from safetensors.torch import load_file, save_file

    state = load_file(str(tmp_path / "ev" / "evaluator.safetensors"))
    state["text_encoder.hidden"] += 1.0
    save_file(state, str(tmp_path / "ev" / "evaluator.safetensors"))
    with pytest.raises(FingerprintMismatch, match="evaluator fingerprint"):
        TextMotionEvaluator.load(tmp_path / "ev")


def test_training_resumes_bit_identically(fixture_corpus, tmp_path, one_thread, monkeypatch):
    short_run = EvaluatorTrainConfig(**{**TINY.__dict__, "steps": 20})
    full = train_evaluator(fixture_corpus, short_run, out_dir=tmp_path / "a", progress=False)
    # The same schedule with a checkpoint every 10 steps, interrupted at step 12.
    cfg = EvaluatorTrainConfig(**{**TINY.__dict__, "steps": 20, "checkpoint_every": 10})
    part = tmp_path / "b"
    original = Progress.step
    calls = {"n": 0}

    def interrupt(self, n=1, **stats):
        calls["n"] += 1
        original(self, n, **stats)
        if calls["n"] == 12:
            raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(Progress, "step", interrupt)
        with pytest.raises(KeyboardInterrupt):
            train_evaluator(fixture_corpus, cfg, out_dir=part, progress=False)
    assert (part / "checkpoint.pt").is_file()
    resumed = train_evaluator(fixture_corpus, cfg, out_dir=part, progress=False)
    for (k, a), b in zip(full.state_dict().items(), resumed.state_dict().values(), strict=True):
        assert torch.equal(a, b), k


def test_load_evaluator_trains_once_then_loads_from_cache(fixture_corpus, tmp_path, one_thread):
    first = load_evaluator(fixture_corpus, cache_dir=tmp_path, config=TINY, progress=False)
    folders = list(tmp_path.iterdir())
    assert len(folders) == 1 and (folders[0] / "evaluator.safetensors").is_file()
    mtime = (folders[0] / "evaluator.safetensors").stat().st_mtime_ns
    second = load_evaluator(fixture_corpus, cache_dir=tmp_path, config=TINY, progress=False)
    assert second.fingerprint == first.fingerprint
    assert (folders[0] / "evaluator.safetensors").stat().st_mtime_ns == mtime
    assert second.training_report["train_samples"] == 96


def test_training_script(fixture_corpus, tmp_path, one_thread, capsys):
    main(["--dataset", str(fixture_corpus.path), "--out", str(tmp_path / "ev"), "--steps", "3",
          "--batch-size", "16"])
    out = capsys.readouterr().out
    assert out.startswith("step 3: R@1")  # the validation line, then the JSON report
    printed = json.loads(out[out.index("{"):])
    assert printed["training"]["steps"] == 3
    assert TextMotionEvaluator.load(tmp_path / "ev").fingerprint == printed["fingerprint"]
