"""End to end on the real tokenizer: tiny PartVQ on a real clip folder -> exported codes ->
prior training -> pipeline saved, reloaded and sampled."""

import numpy as np
import pytest
import torch
from conftest import fixture_path
from data_folders import write_folder

from mogeflow.data import MotionDataset
from mogeflow.fingerprint import FingerprintMismatch
from mogeflow.flow.code_captions import CodeCaptionSet
from mogeflow.flow.train import FlowTrainConfig, train_flow
from mogeflow.pipeline import MoGeFlowPipeline
from mogeflow.text import MiniLMTextEncoder
from mogeflow.tokenizer.config import train_preset
from mogeflow.tokenizer.train import train_tokenizer

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_real_tokenizer_end_to_end(tmp_path):
    fixtures = fixture_path("humanml3d_sample/new_joint_vecs/012314.npy").parents[1]
    folder = write_folder(tmp_path / "data", fixtures)
    dataset = MotionDataset(folder, cache_dir=tmp_path / "cache", progress=False)
    tok = train_tokenizer(dataset, train_preset("tiny", num_groups=3, steps=4), tmp_path / "tok",
                          device="cpu", progress=False).tokenizer
    codes = {s: tok.export_codes(dataset, s, tmp_path / f"{s}.npz", progress=False)
             for s in ("train", "val")}
    train = CodeCaptionSet.from_export(codes["train"], dataset, tok)
    val = CodeCaptionSet.from_export(codes["val"], dataset, tok)
    assert len(train) == len(dataset.split("train"))
    config = FlowTrainConfig.for_preset("tiny", steps=4, batch_size=4, val_every=4,
                                        val_batches=1)
    prior_dir = train_flow(tok, train, val, config, tmp_path / "flow",
                           text_encoder=MiniLMTextEncoder(), progress=False,
                           tokenizer_dir=tmp_path / "tok" / "tokenizer")
    pipe = MoGeFlowPipeline.from_pretrained(prior_dir)  # finds the recorded tokenizer folder
    pipe.save_pretrained(tmp_path / "pipe")
    again = MoGeFlowPipeline.from_pretrained(tmp_path / "pipe")
    a = pipe(["a person walks forward", ""], [64, 41], steps=3, guidance=3.0, seed=0)
    b = again(["a person walks forward", ""], [64, 41], steps=3, guidance=3.0, seed=0)
    assert [m.num_frames for m in a] == [64, 40]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.features, y.features)
        assert x.codes.shape == (x.num_frames // 4, tok.num_groups)
        assert 0 <= x.codes.min() and x.codes.max() < tok.num_codes
        # nearest terminal: the features are exactly the decoded codes
        decoded = tok.decode(torch.from_numpy(x.codes)[None])[0].numpy()
        np.testing.assert_allclose(x.features, decoded, atol=1e-5)
    with pytest.raises(FingerprintMismatch):
        CodeCaptionSet.from_export(codes["train"], dataset,
                                   train_tokenizer(dataset, train_preset("tiny", num_groups=3,
                                                                         steps=1, seed=1),
                                                   tmp_path / "tok2", device="cpu",
                                                   progress=False).tokenizer)


def test_training_reports_quick_r3_and_fid_with_the_frozen_evaluator(tmp_path):
    from flow_fakes import FakeTextEncoder

    from mogeflow.data import load_dataset
    from mogeflow.eval.evaluator import EvaluatorConfig
    from mogeflow.eval.train_evaluator import EvaluatorTrainConfig, train_evaluator
    from mogeflow.eval.training_hook import evaluation_hook
    from mogeflow.training import read_jsonl

    dataset = load_dataset("builtin", size="tiny", progress=False)
    evaluator = train_evaluator(dataset, EvaluatorTrainConfig(
        model=EvaluatorConfig(movement_hidden=16, movement_latent=16, text_hidden=16,
                              motion_hidden=16, embed_dim=16),
        steps=2, batch_size=8, warmup_steps=1, val_every=2, checkpoint_every=2),
        progress=False)
    tok = train_tokenizer(dataset, train_preset("tiny", steps=2), tmp_path / "tok",
                          device="cpu", progress=False).tokenizer
    sets = [CodeCaptionSet.from_export(tok.export_codes(dataset, s, tmp_path / f"{s}.npz",
                                                        progress=False), dataset, tok)
            for s in ("train", "val")]
    encoder = FakeTextEncoder()  # cheap text: this test is about the evaluator hand-off
    hook = evaluation_hook(tok, encoder, dataset, split="test", evaluator=evaluator, steps=2)
    train_flow(tok, *sets, FlowTrainConfig.for_preset("tiny", steps=2, batch_size=4,
                                                      val_batches=1),
               tmp_path / "flow", text_encoder=encoder, evaluate=hook, progress=False)
    last = read_jsonl(tmp_path / "flow" / "history.jsonl")[-1]
    assert 0.0 <= last["val_R@3"] <= 1.0 and np.isfinite(last["val_FID"]) and last["val_FID"] > 0
