"""A generated corpus keeps its identity across machines (`mogeflow.data.signature`).

The same generator, size and seed write the same clips everywhere but not the same bits: the
regeneration here runs under another OpenBLAS kernel, as another CPU would, and must still be
recognised as the reference corpus, while a real change to one clip must not be.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from mogeflow.data import MotionDataset, load_dataset
from mogeflow.data.problems import DataWarning
from mogeflow.data.signature import TOLERANCE, CorpusReference, CorpusSignature
from mogeflow.pretrained import provenance

BUILD = ("import sys; from mogeflow.data import load_dataset; "
         "load_dataset('builtin', size='tiny', seed=0, root=sys.argv[1], progress=False)")


@pytest.fixture(scope="module")
def other_machine(builtin_tiny, tmp_path_factory):
    """The tiny corpus regenerated in a process on another BLAS kernel."""
    root = tmp_path_factory.mktemp("other_machine") / "data"
    env = dict(os.environ, OPENBLAS_CORETYPE="Prescott")
    subprocess.run([sys.executable, "-c", BUILD, str(root)], check=True, env=env,
                   capture_output=True)
    return MotionDataset(root, progress=False)


def test_another_kernel_changes_the_bits_but_not_the_signature(builtin_tiny, other_machine):
    if other_machine.content_fingerprint == builtin_tiny.content_fingerprint:
        # A numpy whose bundled OpenBLAS writes the same bits under both kernels has no noise
        # to show here; test_one_ulp_in_one_percent_of_values_is_the_same_corpus writes that
        # noise in, on every machine.
        pytest.skip("this numpy's OpenBLAS wrote identical bits under both kernels")
    ours, theirs = CorpusSignature.of(builtin_tiny), CorpusSignature.of(other_machine)
    assert ours.structure == theirs.structure
    assert ours.differences(theirs) == [] and theirs.differences(ours) == []
    # the bits differ by float noise only: far inside the tolerance
    for split, (mean, std) in ours.statistics.items():
        scale = np.maximum(std, 1e-6)
        assert np.abs(theirs.statistics[split][0] - mean).max() / scale.max() < 1e-8
        assert np.abs(theirs.clips[split] - ours.clips[split]).max() < TOLERANCE * 1e-3


def test_one_ulp_in_one_percent_of_values_is_the_same_corpus(builtin_tiny, tmp_path):
    """The noise measured between two machines, written into a copy: every 100th value of
    every clip one float32 ulp up."""
    copy = tmp_path / "ulp"
    shutil.copytree(builtin_tiny.path, copy)
    for path in (copy / "new_joint_vecs").glob("*.npy"):
        features = np.load(path)
        flat = features.reshape(-1)
        flat[::100] = np.nextafter(flat[::100], np.float32(np.inf))
        np.save(path, features)
    noisy = MotionDataset(copy, progress=False, use_cache=False,
                          reference=_reference(builtin_tiny))
    assert noisy.content_fingerprint != builtin_tiny.content_fingerprint
    assert noisy.fingerprint == builtin_tiny.content_fingerprint


def _reference(dataset) -> CorpusReference:
    return CorpusReference("builtin-tiny-0", dataset.content_fingerprint,
                           CorpusSignature.of(dataset), source="this test")


def test_a_regeneration_takes_the_reference_fingerprint(builtin_tiny, other_machine):
    again = MotionDataset(other_machine.path, progress=False, reference=_reference(builtin_tiny))
    assert again.fingerprint == builtin_tiny.content_fingerprint
    card = again.summary()
    assert (card.fingerprint, card.reference) == (builtin_tiny.content_fingerprint,
                                                  "builtin-tiny-0")
    assert f"these bytes hash to {other_machine.content_fingerprint[:12]}" in str(card)
    assert builtin_tiny.summary().content_fingerprint == ""
    assert MotionDataset(other_machine.path, progress=False).fingerprint == \
        other_machine.content_fingerprint


def _edited_copy(dataset, tmp_path, edit) -> MotionDataset:
    copy = tmp_path / "edited"
    shutil.copytree(dataset.path, copy)
    name = dataset.clips("train").names[3]
    path = copy / "new_joint_vecs" / f"{name}.npy"
    np.save(path, edit(np.load(path)))
    return MotionDataset(copy, progress=False, use_cache=False)


@pytest.mark.parametrize("edit", [
    pytest.param(lambda f: f * np.where(np.arange(f.shape[1]) == 40, 1.01, 1.0).astype(f.dtype),
                 id="one feature of one clip 1% larger"),
    pytest.param(lambda f: f[:-1], id="one clip a frame shorter"),
])
def test_a_changed_clip_keeps_its_own_fingerprint_and_says_why(builtin_tiny, tmp_path, edit):
    edited = _edited_copy(builtin_tiny, tmp_path, edit)
    edited.reference = _reference(builtin_tiny)
    with pytest.warns(DataWarning, match="was generated as builtin-tiny-0 but is not that "
                                         "corpus: .*train.*retrain them on it"):
        assert edited.fingerprint == edited.content_fingerprint != builtin_tiny.content_fingerprint


def test_a_signature_survives_json(builtin_tiny):
    signature = CorpusSignature.of(builtin_tiny)
    again = CorpusSignature.from_dict(json.loads(json.dumps(signature.to_dict())))
    assert again.structure == signature.structure
    for split, (mean, std) in signature.statistics.items():
        np.testing.assert_array_equal(again.statistics[split][0], mean)
        np.testing.assert_array_equal(again.statistics[split][1], std)
        np.testing.assert_array_equal(again.clips[split], signature.clips[split])


def _with_val_mean(signature, mean, std):
    return replace(signature, statistics={**signature.statistics, "val": (mean, std)})


def test_a_constant_feature_is_measured_against_the_smallest_scale(builtin_tiny):
    from mogeflow.data.signature import MIN_SCALE

    signature = CorpusSignature.of(builtin_tiny)
    mean, std = signature.statistics["val"]
    std = np.where(np.arange(len(std)) == 0, 0.0, std)  # feature 0 constant
    reference = _with_val_mean(signature, mean, std)
    for step, differs in ((0.5, False), (2.0, True)):
        moved = mean.copy()
        moved[0] += step * TOLERANCE * MIN_SCALE
        found = reference.differences(_with_val_mean(signature, moved, std))
        assert any("val: mean of feature 0" in d for d in found) == differs, (step, found)


def test_only_the_shipped_corpus_recipe_has_a_reference(builtin_tiny):
    from mogeflow.pretrained import corpus_reference

    corpus = provenance()["corpus"]
    manifest = json.loads((builtin_tiny.path / "manifest.json").read_text())
    assert corpus_reference(manifest) is None  # the tiny corpus: no artifacts trained on it
    assert builtin_tiny.reference is None
    small = dict(manifest, size="small")
    if manifest["real_subset"] == corpus["real_subset"]:
        reference = corpus_reference(small)
        assert reference.fingerprint == corpus["fingerprint"]
        assert reference.name == "builtin-small-0"
    assert corpus_reference(dict(small, version="0")) is None
    assert corpus_reference(dict(small, real_subset="not requested")) is None


def test_a_plain_folder_has_no_reference(tmp_path):
    from mogeflow.data.loading import generated_reference

    assert generated_reference(tmp_path) is None
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(ValueError, match="manifest.json is corrupt"):
        generated_reference(tmp_path)


def test_load_dataset_of_a_copied_folder_finds_its_reference(builtin_tiny, tmp_path,
                                                             monkeypatch):
    from mogeflow import pretrained

    copy = tmp_path / "copy"
    shutil.copytree(builtin_tiny.path, copy)
    reference = _reference(builtin_tiny)
    monkeypatch.setattr(pretrained, "corpus_reference", lambda manifest: reference)
    assert load_dataset(copy, progress=False).reference is reference
