"""Pretrained artifacts that ship with the package: sampling with no training first.

    pipe = MoGeFlowPipeline.from_pretrained("builtin")    # frozen PartVQ + MoGeFlow prior
    evaluator = pretrained_evaluator("builtin")            # the corpus's text-motion evaluator
    $ mogeflow sample "a person jumps twice"               # no --prior: the same pipeline

`mogeflow/pretrained/builtin/` holds
  pipeline/         a `save_pretrained` folder (prior/, with its network in half precision,
                    and tokenizer/), sampling defaults included;
  evaluator/        the evaluator of the corpus the artifacts were trained on;
  tokenizer_history.jsonl
                    the validation rows of the pipeline's tokenizer's training run (from
                    bench/results/tokenizer_plateau_temporal4.json), which notebook 01 plots
                    when it uses that tokenizer instead of training one (`pack` does not
                    write it: packing another tokenizer means replacing it by hand, and
                    tests/test_pretrained.py fails until then);
  provenance.json   the corpus (name, generator version, fingerprint and `CorpusSignature`:
                    a regeneration on another machine matching it within float noise takes
                    its fingerprint), a generator check (the signature of the tiny corpus's
                    synthetic splits: CI regenerates that corpus and fails when the generator
                    changed),
                    the command that reproduces each artifact, and the protocol measured with
                    the full- and the half-precision prior.

Rebuild them (after a generator change, or from a better run):
    python -m mogeflow.pretrained pack --prior PRIOR_DIR --evaluator EVALUATOR_DIR \\
        --reproduce "the command that trained them"
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent
NAMES = ("builtin",)
PIPELINE, EVALUATOR, PROVENANCE = "pipeline", "evaluator", "provenance.json"
TOKENIZER_HISTORY = "tokenizer_history.jsonl"
SYNTHETIC_SPLITS = ("train", "val", "test")
"""The generator's own splits; the real subset depends on the fixtures beside a checkout."""
SAMPLING = {"steps": 10, "guidance": 2.0}
"""The shipped pipeline's defaults: the cpu recipe's best setting (bench/results/
flow_recipe_800)."""


class PretrainedOutdated(ValueError):
    """The installed corpus generator is not the one the pretrained artifacts were trained on."""


def is_pretrained_name(source) -> bool:
    return isinstance(source, str) and source in NAMES


def pretrained_folder(name: str = "builtin") -> Path:
    """The folder of the pretrained artifacts `name` (see the module docstring)."""
    if name not in NAMES:
        raise ValueError(f"unknown pretrained artifacts {name!r}; this package ships {NAMES}")
    folder = ROOT / name
    if not (folder / PROVENANCE).is_file():
        raise FileNotFoundError(f"the pretrained {name!r} artifacts are missing from {folder} "
                                "(an incomplete install?); rebuild them with `python -m "
                                "mogeflow.pretrained pack` or pass a prior folder")
    return folder


def provenance(name: str = "builtin") -> dict:
    """What `provenance.json` of the pretrained artifacts `name` records."""
    path = pretrained_folder(name) / PROVENANCE
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is corrupt ({err}); reinstall the package") from None


def describe(name: str = "builtin") -> str:
    """One line saying what the pretrained pipeline `name` is and what it was trained on."""
    record = provenance(name)
    train, corpus = record["artifacts"]["prior"]["train"], record["corpus"]
    return (f"the pretrained {name!r} pipeline shipped with mogeflow (MoGeFlow prior, "
            f"{train.get('steps', '?')} steps of the {train.get('preset', '?')} preset on "
            f"{corpus['name']}, corpus generator version {corpus['generator_version']})")


def pipeline_folder(name: str = "builtin") -> Path:
    """The `save_pretrained` folder of the pretrained pipeline `name`, after checking that the
    installed corpus generator is the one it was trained on (a warning when it is not: the
    pipeline still samples, but its numbers no longer describe this corpus)."""
    folder = pretrained_folder(name)
    try:
        check_generator(name)
    except PretrainedOutdated as err:
        warnings.warn(str(err), stacklevel=3)
    return folder / PIPELINE


def pretrained_evaluator(name: str = "builtin", device: str | torch.device = "cpu"):
    """The frozen evaluator shipped with the pretrained artifacts `name`."""
    from mogeflow.eval.evaluator import TextMotionEvaluator

    return TextMotionEvaluator.load(pretrained_folder(name) / EVALUATOR, device=device)


def pretrained_tokenizer_folder(name: str = "builtin") -> Path:
    """The frozen tokenizer folder of the pretrained pipeline `name`."""
    from mogeflow.pipeline import TOKENIZER_SUBDIR

    return pretrained_folder(name) / PIPELINE / TOKENIZER_SUBDIR


def pretrained_tokenizer_history(name: str = "builtin") -> list[dict]:
    """The validation rows (`step`, `val_*`) of the training run of `name`'s tokenizer."""
    path = pretrained_folder(name) / TOKENIZER_HISTORY
    try:
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path} is missing or corrupt ({err}); reinstall the package"
                         ) from None


def synthetic_signature(dataset):
    """`CorpusSignature` of a built-in corpus's synthetic clips: the real subset, in the test
    split only where the fixtures are, is left out, so a clone with and one without
    ../shared/fixtures regenerate the same one."""
    from mogeflow.data.signature import CorpusSignature

    return CorpusSignature.of(dataset, leave_out=set(dataset.folder.real_names))


RECIPE = ("generator", "size", "seed", "real_subset")
"""The manifest.json fields of a generated folder that name the corpus the artifacts record,
beside the generator version."""


def corpus_reference(manifest: dict, names: tuple[str, ...] = NAMES):
    """The `CorpusReference` of the corpus some shipped artifacts were trained on, when a
    generated folder's `manifest` (its manifest.json) names that corpus; else None."""
    from mogeflow.data.signature import CorpusReference, CorpusSignature

    for name in names:
        record = provenance(name)["corpus"]
        if (all(manifest.get(k) == record.get(k) for k in RECIPE)
                and manifest.get("version") == record["generator_version"]):
            return CorpusReference(record["name"], record["fingerprint"],
                                   CorpusSignature.from_dict(record["signature"]),
                                   source=str(pretrained_folder(name) / PROVENANCE))
    return None


def check_generator(name: str = "builtin", tiny_dataset=None) -> None:
    """Raise `PretrainedOutdated` when the installed corpus generator differs from the one
    the artifacts `name` were trained on: by version, and, given the regenerated tiny corpus
    (`load_dataset("builtin", size="tiny", seed=0)`), by content (its synthetic clips'
    `CorpusSignature`: same clips and captions, feature statistics within float noise)."""
    from mogeflow.data.corpora import corpus_builder
    from mogeflow.data.signature import CorpusSignature

    record = provenance(name)["corpus"]
    rebuild = "; rebuild the artifacts with `python -m mogeflow.pretrained pack` (see README)"
    installed = corpus_builder("builtin").version
    if installed != record["generator_version"]:
        raise PretrainedOutdated(
            f"the pretrained {name!r} artifacts were trained on corpus generator version "
            f"{record['generator_version']}, this install generates version {installed}"
            + rebuild)
    if tiny_dataset is not None:
        expected = CorpusSignature.from_dict(record["generator_check"]["signature"])
        differences = expected.differences(synthetic_signature(tiny_dataset))
        if differences:
            raise PretrainedOutdated(
                "the built-in generator now writes a different tiny corpus: "
                + "; ".join(differences[:3]) + rebuild)


def _interval_rows(result) -> dict:
    return {row: {m: [round(iv.mean, 4), round(iv.half_width, 4)] for m, iv in values.items()}
            for row, values in result.summary().items()}


def pack(prior_dir: str | Path, evaluator_dir: str | Path, *, reproduce: str,
         name: str = "builtin", size: str = "small", seed: int = 0, repeats: int = 5,
         out: str | Path | None = None, progress: bool = True) -> Path:
    """Write the pretrained artifacts `name` from a trained prior folder (it records its
    tokenizer) and an evaluator folder, all trained on the built-in corpus (size, seed).

    The prior's network is stored in half precision; the protocol (test split, `repeats`)
    scores the full- and the half-precision prior on the same draws, and both rows go into
    provenance.json (beside real motion and the tokenizer's reconstruction, the floor), so the
    storage is measured, not assumed, to change no metric.
    """
    from mogeflow.data import load_dataset
    from mogeflow.data.corpora import corpus_builder
    from mogeflow.data.loading import read_manifest
    from mogeflow.data.signature import CorpusSignature
    from mogeflow.eval.evaluator import TextMotionEvaluator
    from mogeflow.eval.protocol import evaluate, tokenizer_reconstruction
    from mogeflow.fingerprint import check_fingerprint
    from mogeflow.pipeline import MoGeFlowPipeline, SamplingSettings

    out = Path(out) if out is not None else ROOT / name
    dataset = load_dataset("builtin", size=size, seed=seed, progress=progress)
    full = MoGeFlowPipeline.from_pretrained(prior_dir)
    full.defaults = SamplingSettings(**SAMPLING)
    check_fingerprint(full.tokenizer.dataset_fingerprint, dataset.fingerprint, what="dataset",
                      expected_from=f"the tokenizer of {prior_dir}",
                      actual_from=f"the built-in {size} corpus, seed {seed}")
    evaluator = TextMotionEvaluator.load(evaluator_dir)
    evaluator.check_dataset(dataset.fingerprint, source=f"the built-in {size} corpus")
    started = time.perf_counter()
    full.save_pretrained(out / PIPELINE, weights_dtype=torch.float16)
    evaluator.save(out / EVALUATOR, extra={"report": evaluator.training_report})
    half = MoGeFlowPipeline.from_pretrained(out / PIPELINE)
    result = evaluate({"prior float32": full.generate_fn, "prior float16 (shipped)":
                       half.generate_fn,
                       "PartVQ reconstruction": tokenizer_reconstruction(half.tokenizer)},
                      dataset, split="test", repeats=repeats,
                      evaluator=TextMotionEvaluator.load(out / EVALUATOR), mm_prompts=0,
                      progress=progress)
    tiny = load_dataset("builtin", size="tiny", seed=0, progress=progress)
    manifest = read_manifest(dataset.path)
    if manifest is None:
        raise FileNotFoundError(f"{dataset.path} has no manifest.json: not a corpus the "
                                "built-in generator wrote; delete it to regenerate it")
    record = {
        "name": name,
        "corpus": {"name": f"builtin-{size}-{seed}",
                   **{k: manifest[k] for k in RECIPE},
                   "generator_version": corpus_builder("builtin").version,
                   "fingerprint": dataset.fingerprint,
                   "signature": CorpusSignature.of(dataset).to_dict(),
                   "generator_check": {"corpus": "builtin-tiny-0, synthetic clips of "
                                                 + "/".join(SYNTHETIC_SPLITS),
                                       "signature": synthetic_signature(tiny).to_dict()}},
        "artifacts": {
            "tokenizer": {"fingerprint": half.tokenizer.fingerprint,
                          "folder": f"{PIPELINE}/tokenizer"},
            "prior": {"fingerprint": half.info.fingerprint, "folder": f"{PIPELINE}/prior",
                      "weights": "float16", "train": half.info.train},
            "evaluator": {"fingerprint": evaluator.fingerprint, "folder": EVALUATOR}},
        "sampling": SAMPLING,
        "reproduce": {"train": reproduce,
                      "pack": f"python -m mogeflow.pretrained pack --prior {prior_dir} "
                              f"--evaluator {evaluator_dir} --size {size} --seed {seed} "
                              f"--repeats {repeats} --reproduce '...'"},
        "protocol": {"split": "test", "repeats": repeats, "rows": _interval_rows(result),
                     "seconds": round(time.perf_counter() - started, 1)},
    }
    (out / PROVENANCE).write_text(json.dumps(record, indent=2) + "\n")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mogeflow.pretrained",
                                     description="Write the pretrained artifacts that ship "
                                                 "with the package.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("pack", help="pack a trained prior and evaluator as the shipped ones")
    p.add_argument("--prior", required=True, help="a trained prior folder (records its tokenizer)")
    p.add_argument("--evaluator", required=True, help="an evaluator folder")
    p.add_argument("--reproduce", required=True, help="the command that trained them")
    p.add_argument("--size", default="small")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default=None, help="default: the package's own folder")
    sub.add_parser("show", help="print the shipped artifacts' provenance")
    args = parser.parse_args(argv)
    if args.command == "show":
        print(json.dumps(shown(provenance()), indent=2))
        return 0
    out = pack(args.prior, args.evaluator, reproduce=args.reproduce, size=args.size,
               seed=args.seed, repeats=args.repeats, out=args.out)
    rows = provenance_rows(json.loads((out / PROVENANCE).read_text()))
    print(f"wrote {out}\n{rows}")
    return 0


def shown(record: dict) -> dict:
    """`record` with each `CorpusSignature` cut to its structure hash and sizes: the full
    statistics are thousands of numbers nobody reads."""
    def cut(value):
        if isinstance(value, dict) and {"structure", "statistics", "clips"} <= set(value):
            return {"structure": value["structure"],
                    "clips": {s: len(c) for s, c in value["clips"].items()},
                    "features": len(next(iter(value["statistics"].values()))["mean"])}
        if isinstance(value, dict):
            return {k: cut(v) for k, v in value.items()}
        return value
    return cut(record)


def provenance_rows(record: dict) -> str:
    """The measured protocol rows of a provenance record, one line each."""
    return "\n".join(f"  {row}: " + ", ".join(f"{m} {v[0]:.3f} ± {v[1]:.3f}"
                                               for m, v in metrics.items())
                     for row, metrics in record["protocol"]["rows"].items())
