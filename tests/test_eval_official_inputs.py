"""The evaluator's inputs match the official evaluation wrapper's, checked against a second,
independent reading of it written here from the protocol's description: motions cut to a
multiple of 4 frames, normalised, zero-padded to 196 frames, the motion GRU reading length // 4
latents; captions cut to 20 ``word/POS`` tokens, wrapped in sos/eos, padded with unk to 22, the
text GRU reading the count including sos and eos, out-of-vocabulary words as unk/OTHER.

Weights are random but of the published shapes (300-d words, 512/1024 widths), on the official
HumanML3D sample clip 012314 (170 frames) and MoMask's 199-frame example.
"""

import json

import numpy as np
import pytest
import torch
from conftest import fixture_path
from eval_corpus import one_thread as one_thread_fixture

from mogeflow.eval.evaluator import EvaluatorConfig, TextMotionEvaluator

one_thread = one_thread_fixture

PAD_TO, UNIT, MAX_TOKENS = 196, 4, 20
CLASSES = ["VERB", "NOUN", "DET", "ADP", "NUM", "AUX", "PRON", "ADJ", "ADV", "Loc_VIP",
           "Body_VIP", "Obj_VIP", "Act_VIP", "Desc_VIP", "OTHER"]
VIP = {"Loc_VIP": "left right clockwise counterclockwise anticlockwise forward back backward "
                  "up down straight curve",
       "Body_VIP": "arm chin foot feet face hand mouth leg waist eye knee shoulder thigh",
       "Obj_VIP": "stair dumbbell chair window floor car ball handrail baseball basketball",
       "Act_VIP": "walk run swing pick bring kick put squat throw hop dance jump turn stumble "
                  "stop sit lift lower raise wash stand kneel stroll rub bend balance flap jog "
                  "shuffle lean rotate spin spread climb",
       "Desc_VIP": "slowly carefully fast careful slow quickly happy angry sad happily angrily "
                   "sadly"}
VOCAB = ("sos eos unk a the person man walk walks forward left turn slowly arm raise his "
         "chair sit on then and steps back quickly circle").split()
CAPTIONS = [
    "a/DET person/NOUN walk/VERB forward/ADV".split(),
    "a/DET man/NOUN raise/VERB his/PRON left/ADJ arm/NOUN slowly/ADV".split(),
    "the/DET person/NOUN zorbify/VERB on/ADP a/DET chair/NOUN".split(),     # unknown word
    ("a/DET person/NOUN walk/VERB forward/ADV then/ADV turn/VERB left/ADV and/CCONJ walk/VERB "
     "back/ADV quickly/ADV then/ADV sit/VERB on/ADP the/DET chair/NOUN and/CCONJ raise/VERB "
     "his/PRON arm/NOUN slowly/ADV in/ADP a/DET circle/NOUN").split(),       # 24 tokens
    [],
]


class _Words:
    """A 300-d vocabulary with random vectors, in the shape `WordVectors` takes."""

    def __init__(self):
        from mogeflow.eval.words import WordVectors
        rng = np.random.default_rng(1)
        self.vectors = rng.normal(size=(len(VOCAB), 300)).astype(np.float32)
        self.index = {w: i for i, w in enumerate(VOCAB)}
        self.model_words = WordVectors(self.vectors, dict(self.index), source="test vocabulary",
                                       fingerprint="test")


@pytest.fixture(scope="module")
def official_shaped():
    mean = np.load(fixture_path("humanml3d_sample/Mean.npy"))
    std = np.load(fixture_path("humanml3d_sample/Std.npy"))
    words = _Words()
    torch.manual_seed(0)
    model = TextMotionEvaluator(EvaluatorConfig.official("t2m"), words.model_words, mean, std,
                                dataset_fingerprint="test").freeze()
    clip = np.load(fixture_path("humanml3d_sample/new_joint_vecs/012314.npy"))
    long_clip = np.load(fixture_path("momask_example/000612.npy")).astype(np.float32)
    return model, words, mean, std, clip, long_clip


def reference_motion_embedding(model, mean, std, features, pad_to=PAD_TO):
    """One clip the official way: crop to whole units, normalise, zero-pad, length // 4."""
    n = features.shape[0] // UNIT * UNIT
    x = np.zeros((pad_to, features.shape[1]), np.float32)
    x[:n] = (features[:n] - mean) / std
    with torch.no_grad():
        movements = model.movement_encoder(torch.from_numpy(x[None, :, :-4]))
        return model.motion_encoder(movements, torch.tensor([n // UNIT]))[0].numpy()


def reference_text_inputs(words, tokens):
    """One caption the official way: word vectors (22, 300), POS one-hots (22, 15), length."""
    tokens = list(tokens[:MAX_TOKENS])
    tokens = ["sos/OTHER"] + tokens + ["eos/OTHER"]
    length = len(tokens)
    tokens += ["unk/OTHER"] * (MAX_TOKENS + 2 - length)
    vecs, onehots = [], []
    for token in tokens:
        word, pos = token.split("/")
        onehot = np.zeros(len(CLASSES), np.float32)
        if word in words.index:
            vecs.append(words.vectors[words.index[word]])
            vip = [name for name, listed in VIP.items() if word in listed.split()]
            onehot[CLASSES.index(vip[0] if vip else pos if pos in CLASSES else "OTHER")] = 1
        else:
            vecs.append(words.vectors[words.index["unk"]])
            onehot[CLASSES.index("OTHER")] = 1
        onehots.append(onehot)
    return np.stack(vecs), np.stack(onehots), length


@pytest.mark.parametrize("company", ["alone", "longest", "with_196", "mixed_order"])
def test_motion_embedding_matches_official_padding(official_shaped, one_thread, company):
    model, _, mean, std, clip, long_clip = official_shaped
    batches = {"alone": [clip],
               "longest": [clip, clip[:101], clip[40:100]],
               "with_196": [long_clip, clip, clip[:57]],
               "mixed_order": [clip[:64], long_clip, clip[10:], clip]}
    motions = batches[company]
    got = model.encode_motions(motions, batch_size=3)
    want = np.stack([reference_motion_embedding(model, mean, std, m) for m in motions])
    assert np.abs(want).max() > 0.5            # embeddings of real scale, not near zero
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)


def test_padding_to_the_clip_itself_is_what_the_check_catches(official_shaped, one_thread):
    """The comparison is sensitive: the old padding (to the longest clip, here the clip itself)
    embeds the 170-frame sample differently by far more than the tolerance."""
    model, _, mean, std, clip, _ = official_shaped
    official = reference_motion_embedding(model, mean, std, clip)
    own_length = reference_motion_embedding(model, mean, std, clip, pad_to=168)
    assert np.abs(official - own_length).max() > 1e-2


def test_text_embedding_matches_official_inputs(official_shaped, one_thread):
    model, words, *_ = official_shaped
    ref = [reference_text_inputs(words, c) for c in CAPTIONS]
    word_emb, pos, lengths = model.text_inputs(CAPTIONS)
    np.testing.assert_array_equal(lengths.numpy(), [6, 9, 8, 22, 2])
    np.testing.assert_array_equal(word_emb.numpy(), np.stack([r[0] for r in ref]))
    np.testing.assert_array_equal(pos.numpy(), np.stack([r[1] for r in ref]))
    with torch.no_grad():
        want = model.text_encoder(torch.from_numpy(np.stack([r[0] for r in ref])),
                                  torch.from_numpy(np.stack([r[1] for r in ref])),
                                  torch.tensor([r[2] for r in ref])).numpy()
        alone = np.concatenate([model.encode_texts([c]) for c in CAPTIONS])
    np.testing.assert_allclose(model.encode_texts(CAPTIONS), want, atol=1e-5, rtol=0)
    np.testing.assert_allclose(alone, want, atol=1e-5, rtol=0)


def test_clip_longer_than_196_frames_is_refused(official_shaped):
    model, *_, long_clip = official_shaped
    longer = np.concatenate([long_clip, long_clip[:8]])
    with pytest.raises(ValueError, match="max_motion_length=196"):
        model.motion_inputs([longer])


def test_evaluator_saved_with_old_padding_is_refused(tmp_path, one_thread):
    """An evaluator trained on batch-longest padding must not be reused as if it were this one."""
    words = _Words().model_words
    config = EvaluatorConfig(word_dim=300, movement_hidden=8, movement_latent=8, text_hidden=8,
                             motion_hidden=8, embed_dim=8)
    model = TextMotionEvaluator(config, words, np.zeros(263), np.ones(263),
                                dataset_fingerprint="test")
    folder = model.save(tmp_path / "ev")
    TextMotionEvaluator.load(folder, words=words)
    meta = json.loads((folder / "evaluator.json").read_text())
    del meta["input_handling"]
    # an intact artifact of the old handling: re-sealed, so only the handling is refused
    from mogeflow.eval.evaluator import EVALUATOR_FORMAT, EVALUATOR_KIND
    from mogeflow.fingerprint import write_artifact

    write_artifact(folder, {"evaluator.safetensors": (folder / "evaluator.safetensors")
                            .read_bytes(), "evaluator.json": json.dumps(meta).encode()},
                   kind=EVALUATOR_KIND, format=EVALUATOR_FORMAT)
    with pytest.raises(ValueError, match="pads to 196 frames"):
        TextMotionEvaluator.load(folder, words=words)
