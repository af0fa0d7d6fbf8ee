"""The pretrained artifacts that ship with the package (mogeflow/pretrained/builtin)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from mogeflow import pretrained
from mogeflow.cli import main
from mogeflow.eval.train_evaluator import evaluator_for
from mogeflow.motion import Motion
from mogeflow.pipeline import MoGeFlowPipeline
from mogeflow.pretrained import (
    PretrainedOutdated,
    check_generator,
    pretrained_evaluator,
    pretrained_folder,
    provenance,
)
from mogeflow.tokenizer.train import tokenizer_for

PROMPT = "a person jumps twice"


@pytest.fixture(scope="module")
def builtin_pipe():
    return MoGeFlowPipeline.from_pretrained("builtin")


def test_the_artifacts_were_trained_on_the_corpus_this_generator_writes(builtin_tiny):
    """A generator change that invalidates the artifacts fails here (rebuild them with
    `python -m mogeflow.pretrained pack`)."""
    check_generator("builtin", builtin_tiny)
    record = provenance()
    assert record["corpus"]["name"] == "builtin-small-0"
    assert record["reproduce"]["train"] and record["reproduce"]["pack"].startswith(
        "python -m mogeflow.pretrained pack")


def test_the_check_passes_on_a_corpus_built_without_the_fixtures(builtin_tiny, tmp_path,
                                                                 monkeypatch):
    """A clone without ../shared/fixtures builds the tiny corpus without its real subset; the
    check hashes the synthetic clips only, so it passes there too."""
    from mogeflow.data import load_dataset

    monkeypatch.setenv("MOGEFLOW_FIXTURES", str(tmp_path / "no-fixtures"))
    with pytest.warns(UserWarning, match="without its real subset"):
        bare = load_dataset("builtin", size="tiny", seed=0, root=tmp_path / "tiny",
                            progress=False)
    assert bare.folder.real_names == []
    check_generator("builtin", bare)
    assert pretrained.synthetic_signature(bare).differences(
        pretrained.synthetic_signature(builtin_tiny)) == []


def test_the_check_fails_for_another_generator(builtin_tiny, monkeypatch):
    from mogeflow.data import corpora

    builder = corpora.corpus_builder("builtin")
    monkeypatch.setattr(corpora, "corpus_builder",
                        lambda name: replace(builder, version=builder.version + "-changed"))
    with pytest.raises(PretrainedOutdated, match="corpus generator version"):
        check_generator("builtin")
    with pytest.warns(UserWarning, match="corpus generator version"):
        pretrained.pipeline_folder("builtin")


def test_the_check_fails_for_a_corpus_the_generator_did_not_write(builtin_tiny, monkeypatch):
    from mogeflow.data.signature import TOLERANCE

    written = pretrained.synthetic_signature(builtin_tiny)
    mean, std = written.statistics["train"]
    moved = mean + np.where(np.arange(len(mean)) == 7, 3 * TOLERANCE * std, 0.0)
    other = replace(written, statistics={**written.statistics, "train": (moved, std)})
    monkeypatch.setattr(pretrained, "synthetic_signature", lambda dataset: other)
    with pytest.raises(PretrainedOutdated, match="different tiny corpus: train: mean of "
                                                 r"feature 7 is .*\(0.0003 std apart"):
        check_generator("builtin", builtin_tiny)
    renamed = replace(written, structure="0" * 64)
    monkeypatch.setattr(pretrained, "synthetic_signature", lambda dataset: renamed)
    with pytest.raises(PretrainedOutdated, match="clip names, captions or lengths differ"):
        check_generator("builtin", builtin_tiny)


def test_the_small_corpus_generated_here_is_the_one_the_artifacts_record():
    """The shipped evaluator and tokenizer load against this machine's regeneration of their
    corpus (its bits may differ from the packing machine's; its signature may not)."""
    from conftest import FIXTURES

    from mogeflow.data import load_dataset

    record = provenance()["corpus"]
    if record["real_subset"] == "included" and not FIXTURES.is_dir():
        # Without ../shared/fixtures the corpus is another recipe (no real subset), which no
        # shipped artifact was trained on, so there is nothing to match.
        pytest.skip(f"real-data fixtures not found at {FIXTURES}: the small corpus would be "
                    "built without the real subset the artifacts were trained with")
    dataset = load_dataset("builtin", size=record["size"], seed=record["seed"],
                           progress=False)
    assert dataset.reference is not None and dataset.fingerprint == record["fingerprint"]
    shipped = pretrained_evaluator("builtin")
    shipped.check_dataset(dataset.fingerprint, source="this machine")
    # so the demo's 06_evaluation scores with the shipped file instead of training one
    assert evaluator_for(dataset, "builtin").fingerprint == shipped.fingerprint
    # and its 01_tokenizer_freezing takes the shipped tokenizer instead of training one
    import tempfile

    from mogeflow.tokenizer.config import train_preset
    from mogeflow.tokenizer.frozen import FrozenTokenizer

    shipped_tokenizer = FrozenTokenizer.load(pretrained.pretrained_tokenizer_folder())
    with tempfile.TemporaryDirectory() as out:
        result = tokenizer_for(dataset, "builtin", train_preset("cpu", steps=5), out)
        assert result.tokenizer.fingerprint == shipped_tokenizer.fingerprint
        assert FrozenTokenizer.load(Path(out) / "tokenizer").fingerprint == \
            shipped_tokenizer.fingerprint
        assert result.tokenizer.dataset_fingerprint == dataset.fingerprint
    assert result.history == pretrained.pretrained_tokenizer_history()


def test_the_shipped_tokenizer_history_is_the_bench_record_of_that_tokenizer():
    """Notebook 01 plots this curve for the shipped tokenizer: it must be that tokenizer's."""
    import json

    record = json.loads((Path(__file__).parents[1] / "bench" / "results" /
                         "tokenizer_plateau_temporal4.json").read_text())
    shipped = provenance()["artifacts"]["tokenizer"]["fingerprint"]
    assert record["tokenizers"]["partvq"]["fingerprint"] == shipped
    history = pretrained.pretrained_tokenizer_history()
    assert history == record["curves"]["partvq"]
    assert history[-1]["step"] == record["steps"]
    assert all("val_mpjpe_root_aligned_mm" in row for row in history)


def test_another_corpus_or_kind_trains_its_own_tokenizer(builtin_tiny, monkeypatch, capsys,
                                                         tmp_path):
    from mogeflow.tokenizer import train
    from mogeflow.tokenizer.config import train_preset

    calls = []
    monkeypatch.setattr(train, "train_tokenizer",
                        lambda dataset, config, out, **kw: calls.append((dataset, config))
                        or "its own")
    config = train_preset("tiny", steps=7)
    assert tokenizer_for(builtin_tiny, "builtin", config, tmp_path) == "its own"
    assert calls[0] == (builtin_tiny, config)
    said = capsys.readouterr().out
    assert f"not on {builtin_tiny.name} ({builtin_tiny.fingerprint[:12]})" in said
    assert "training this dataset's own (7 steps)" in said
    # the right corpus but another model: trained, not swapped for the shipped one
    monkeypatch.setattr(builtin_tiny, "fingerprint", provenance()["corpus"]["fingerprint"])
    rvq = train_preset("cpu", kind="rvq", steps=7)
    assert tokenizer_for(builtin_tiny, "builtin", rvq, tmp_path) == "its own"
    assert "another model than the configured one (kind 'partvq' against 'rvq')" in \
        capsys.readouterr().out
    wide = train_preset("paper", steps=7)
    assert tokenizer_for(builtin_tiny, "builtin", wide, tmp_path) == "its own"
    assert "width 64 against 512" in capsys.readouterr().out
    assert tokenizer_for(builtin_tiny, None, config, tmp_path) == "its own" and len(calls) == 4
    assert not (tmp_path / "tokenizer").exists()


def test_another_corpus_gets_its_own_evaluator_not_the_shipped_one(builtin_tiny, monkeypatch,
                                                                    capsys):
    from mogeflow.eval import train_evaluator

    config = train_evaluator.EvaluatorTrainConfig(steps=7)
    calls = []
    monkeypatch.setattr(train_evaluator, "load_evaluator",
                        lambda dataset, **kw: calls.append((dataset, kw)) or "its own")
    assert evaluator_for(builtin_tiny, "builtin", config=config) == "its own"
    assert calls[0][0] is builtin_tiny and calls[0][1]["config"] is config
    said = capsys.readouterr().out
    assert f"not on {builtin_tiny.name} ({builtin_tiny.fingerprint[:12]})" in said
    assert evaluator_for(builtin_tiny, None, config=config) == "its own" and len(calls) == 2


def test_the_artifacts_are_small_and_the_prior_is_stored_in_half_precision():
    folder = pretrained_folder("builtin")
    total = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
    assert total < 15 * 2**20, total
    weights = load_file(folder / "pipeline" / "prior" / "model.safetensors")
    network = {k: v for k, v in weights.items() if not k.startswith("code_space.")}
    assert {v.dtype for v in network.values() if v.is_floating_point()} == {torch.float16}
    assert {v.dtype for k, v in weights.items() if k.startswith("code_space.")} == {
        torch.float32}


def test_half_precision_changes_no_measured_metric_beyond_its_interval():
    rows = provenance()["protocol"]["rows"]
    full, half = rows["prior float32"], rows["prior float16 (shipped)"]
    for metric in ("R@3", "FID", "MM-Dist", "Diversity"):
        (m32, h32), (m16, h16) = full[metric], half[metric]
        assert abs(m32 - m16) <= h32 + h16, (metric, full[metric], half[metric])


def test_from_pretrained_builtin_samples_with_its_defaults(builtin_pipe):
    pipe = builtin_pipe
    assert (pipe.defaults.steps, pipe.defaults.guidance) == (10, 2.0)
    assert next(pipe.prior.parameters()).dtype == torch.float32
    first = pipe([PROMPT], seed=3)[0]
    again = pipe([PROMPT], seed=3)[0]
    assert first.skeleton == "humanml3d" and 40 <= first.num_frames <= 196
    assert np.isfinite(first.joints).all()
    np.testing.assert_array_equal(first.codes, again.codes)
    assert pipe.tokenizer.fingerprint == provenance()["artifacts"]["tokenizer"]["fingerprint"]


def test_the_evaluator_is_the_corpus_one():
    evaluator = pretrained_evaluator("builtin")
    record = provenance()
    assert evaluator.dataset_fingerprint == record["corpus"]["fingerprint"]
    assert evaluator.fingerprint == record["artifacts"]["evaluator"]["fingerprint"]


def test_mogeflow_sample_needs_no_prior(tmp_path, capsys):
    out = tmp_path / "jump.npz"
    assert main(["sample", PROMPT, "--out", str(out), "--frames", "80"]) == 0
    motion = Motion.load(out)
    assert motion.joints.shape == (80, 22, 3) and motion.text == PROMPT
    assert (motion.meta["steps"], motion.meta["guidance"]) == (10, 2.0)
    assert f"wrote {out}" in capsys.readouterr().out


def test_an_unknown_pretrained_name_is_refused():
    with pytest.raises(ValueError, match="unknown pretrained artifacts 'kit'"):
        pretrained_folder("kit")
    assert not Path("builtin").exists()  # "builtin" is a name, never a folder looked up


def test_the_prompt_sampler_opens_on_the_pretrained_pipeline_by_default():
    import nbformat

    from mogeflow.viz import SampleRequest, open_source

    notebook = Path(__file__).parents[1] / "notebooks" / "05_skeleton_visualization.ipynb"
    parameters = next(c for c in nbformat.read(notebook, as_version=4).cells
                      if "parameters" in c.metadata.get("tags", []))
    declared = {}
    exec(parameters.source, {}, declared)
    assert declared["prior_dir"] == "builtin"
    source = open_source(declared["prior_dir"])
    assert source.name.startswith("the pretrained 'builtin' pipeline shipped with mogeflow")
    motions = source.sample(SampleRequest(prompt=PROMPT, num_samples=2, length=60, seed=1))
    assert [m.num_frames for m in motions] == [60, 60]


def test_the_sampler_app_starts_at_the_pipelines_own_settings(builtin_pipe):
    from mogeflow.viz import SamplerApp
    from mogeflow.viz.generators import pipeline_source

    app = SamplerApp(pipeline_source(builtin_pipe))
    assert (app.steps.value, app.guidance.value, app.terminal.value) == (10, 2.0, "nearest")


def test_show_prints_the_provenance_with_signatures_cut_to_their_sizes(capsys):
    import json

    assert pretrained.main(["show"]) == 0
    shown = json.loads(capsys.readouterr().out)
    corpus = shown["corpus"]
    assert corpus["fingerprint"] == provenance()["corpus"]["fingerprint"]
    assert corpus["signature"]["clips"] == {"train": 2400, "val": 150, "test": 474}
    assert corpus["generator_check"]["signature"]["features"] == 263
    assert shown["protocol"] == provenance()["protocol"]


def test_an_unknown_pretrained_tokenizer_name_is_refused(builtin_tiny, tmp_path):
    from mogeflow.tokenizer.config import train_preset

    with pytest.raises(ValueError, match="unknown pretrained artifacts 'nope'"):
        tokenizer_for(builtin_tiny, "nope", train_preset("tiny", steps=7), tmp_path)
