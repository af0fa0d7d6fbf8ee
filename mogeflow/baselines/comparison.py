"""The paper's Table 5 comparison on a dataset, as one call: `run_comparison(preset)`.

Trains (or reuses, keyed by fingerprints) a PartVQ and a parameter-matched ResidualVQ, the
frozen evaluator, the MoGeFlow prior on each tokenizer and the masked categorical prior on the
PartVQ, all priors under ONE budget (the flow preset's `FlowTrainConfig`: steps, batch,
optimiser, schedule, EMA, condition dropout; body size of the same preset; each prior at its
own tuned peak lr and body dropout, `mogeflow.baselines.masked.TUNED_LR` and `TUNED_DROPOUT`),
then scores every
row through `mogeflow.eval.protocol.evaluate` on the same draws (and attribute checks):

    real motion | PartVQ / RVQ reconstruction | MoGeFlow nearest | MoGeFlow continuous |
    categorical prior | RVQ + flow

and, on the `real` subset (motion capture, never trained on), the reconstruction rows.
`comparison_table(result)` renders the markdown table.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from mogeflow.baselines.masked import MaskedPriorPipeline, MaskedTrainConfig, train_masked
from mogeflow.baselines.rvq_flow import rvq_flow_pipeline
from mogeflow.configs import config_to_dict
from mogeflow.eval.attributes import attribute_accuracy, no_ground_truth_note, saved_accuracy
from mogeflow.eval.evaluator import TextMotionEvaluator
from mogeflow.eval.protocol import REAL_ROW, Reconstruction, evaluate, tokenizer_reconstruction
from mogeflow.eval.train_evaluator import EvaluatorTrainConfig, load_evaluator
from mogeflow.fingerprint import FINGERPRINT_FILE, fingerprint_json, short
from mogeflow.flow.code_captions import code_caption_sets
from mogeflow.flow.model import count_parameters
from mogeflow.flow.train import FlowTrainConfig, train_flow
from mogeflow.pipeline import MoGeFlowPipeline
from mogeflow.tokenizer.config import TrainConfig, train_preset
from mogeflow.tokenizer.frozen import FrozenTokenizer
from mogeflow.tokenizer.residual_vq import ResidualVQ
from mogeflow.tokenizer.train import FROZEN_DIR, train_tokenizer

ROWS = {"partvq_reconstruction": "PartVQ reconstruction",
        "rvq_reconstruction": "RVQ reconstruction",
        "flow_nearest": "MoGeFlow nearest", "flow_continuous": "MoGeFlow continuous",
        "categorical": "categorical prior", "rvq_flow": "RVQ + flow"}
TABLE_METRICS = (("R@1", "R@1"), ("R@2", "R@2"), ("R@3", "R@3"), ("FID", "FID"),
                 ("MM-Dist", "MM-Dist"), ("Diversity", "Diversity"),
                 ("MModality", "MultiModality"), ("yaw travel / real", "yaw_travel_ratio"),
                 ("jitter deg/s", "jitter"), ("jerk / real", "jerk_ratio"))


@dataclass(frozen=True)
class ComparisonPreset:
    """Sizes of one comparison run.

    Attributes:
        size: built-in corpus size; tokenizer / flow: presets of those parts, with their
            step counts (None = the preset's own); evaluator_steps: None = the default
            evaluator (shared cache); repeats, mm_prompts, mm_samples: the protocol;
            sample_steps, guidance: Euler steps of the flow and decoding steps of the masked
            prior (equal network evaluations), and the guidance scale of both.
    """

    name: str
    size: str
    tokenizer: str
    tokenizer_steps: int | None
    flow: str
    flow_steps: int | None
    evaluator_steps: int | None
    repeats: int
    mm_prompts: int
    mm_samples: int
    sample_steps: int = 10
    guidance: float = 4.0


PRESETS = {
    # CI and the notebook chain: plumbing on the tiny corpus, no quality implied
    "tiny": ComparisonPreset("tiny", size="tiny", tokenizer="tiny", tokenizer_steps=30,
                             flow="tiny", flow_steps=30, evaluator_steps=30, repeats=2,
                             mm_prompts=2, mm_samples=10, sample_steps=4),
    # the benchmark: the small corpus at the cpu sizes (hours on 2 idle cores)
    # guidance 2: the cpu recipe's best scale for both priors (flow_quality, flow_recipe_800)
    "cpu": ComparisonPreset("cpu", size="small", tokenizer="cpu", tokenizer_steps=None,
                            flow="cpu", flow_steps=None, evaluator_steps=None, repeats=10,
                            mm_prompts=16, mm_samples=10, guidance=2.0),
    # the small corpus and cpu tokenizers with tiny priors: what a busy shared CPU finishes
    # in about an hour
    "small_tiny_prior": ComparisonPreset("small_tiny_prior", size="small", tokenizer="cpu",
                                         tokenizer_steps=None, flow="tiny", flow_steps=1000,
                                         evaluator_steps=None, repeats=3, mm_prompts=8,
                                         mm_samples=10),
}
ALIASES = {"demo": "small_tiny_prior", "bench": "cpu"}
"""Chain presets (`mogeflow.pipeline_runner`) that run the `cpu` comparison."""


def get_preset(name: str) -> ComparisonPreset:
    key = ALIASES.get(name, name)
    if key not in PRESETS:
        raise ValueError(f"unknown comparison preset {name!r}; choose one of "
                         f"{sorted(PRESETS) + sorted(ALIASES)}")
    return PRESETS[key]


def matched_rvq_width(partvq_params: int, config: TrainConfig) -> int:
    """The ResidualVQ width whose parameter count is closest to `partvq_params`."""
    def count(width: int) -> int:
        return count_parameters(ResidualVQ(dataclasses.replace(config.tokenizer, kind="rvq",
                                                               width=width)))
    return min(range(8, 4 * config.tokenizer.width + 1, 4),
               key=lambda w: abs(count(w) - partvq_params))


def matched_rvq_config(config: TrainConfig, partvq_params: int) -> TrainConfig:
    """`config` (a PartVQ's) for the ResidualVQ whose parameter count matches `partvq_params`."""
    width = matched_rvq_width(partvq_params, config)
    return dataclasses.replace(config, tokenizer=dataclasses.replace(config.tokenizer,
                                                                     kind="rvq", width=width))


def cached_tokenizer(dataset, config: TrainConfig, root: Path, *, progress: bool = True
                     ) -> Path:
    """The frozen folder of `config`'s tokenizer on `dataset`, `root/tokenizer-<kind>-<key>/
    tokenizer`: trained there first when missing."""
    key = short(fingerprint_json({"dataset": dataset.fingerprint,
                                  "config": config_to_dict(config)}))
    out = root / f"tokenizer-{config.tokenizer.kind}-{key}"
    if not (out / FROZEN_DIR / FINGERPRINT_FILE).is_file():
        train_tokenizer(dataset, config, out, progress=progress)
    return out / FROZEN_DIR


def _code_sets(tokenizer: FrozenTokenizer, dataset, root: Path, progress: bool):
    """Train and val code sets of `tokenizer`, exports cached per tokenizer under `root`."""
    return code_caption_sets(tokenizer, dataset, root / f"codes-{short(tokenizer.fingerprint)}",
                             progress=progress)


def _run_dir(root: Path, what: str, tokenizer: FrozenTokenizer, config) -> Path:
    key = short(fingerprint_json({"tokenizer": tokenizer.fingerprint,
                                  "config": config_to_dict(config)}))
    return root / f"{what}-{key}"


class TimedGenerator:
    """A `GenerateFn` that counts the wall time it spends per generated motion."""

    def __init__(self, fn) -> None:
        self.fn, self.seconds, self.motions = fn, 0.0, 0

    def __call__(self, captions, lengths, seed):
        start = time.perf_counter()
        out = self.fn(captions, lengths, seed)
        self.seconds += time.perf_counter() - start
        self.motions += len(out)
        return out

    @property
    def ms_per_motion(self) -> float:
        return 1000 * self.seconds / max(self.motions, 1)


def timed_reconstruction(tokenizer) -> tuple[Reconstruction, TimedGenerator]:
    """A tokenizer round trip as a `Reconstruction`, with its timer."""
    inner = tokenizer_reconstruction(tokenizer)
    # the timer's "captions" slot carries the motions: it only counts and times the call
    timer = TimedGenerator(lambda motions, _lengths, _seed: inner.reconstruct(motions))
    return Reconstruction(lambda motions: timer(motions, None, 0)), timer


def run_comparison(preset: str | ComparisonPreset = "tiny", *, dataset=None,
                   work_dir: str | Path = "runs/comparison", seed: int = 0,
                   tokenizer_dirs: dict[str, str | Path] | None = None,
                   include_rvq: bool = True, evaluator_dir: str | Path | None = None,
                   device: str = "cpu", progress: bool = True) -> dict:
    """Train-or-reuse every artifact of `preset` and score all rows (see module docstring).

    Args:
        dataset: a `MotionDataset`; default the built-in corpus of the preset's size.
        work_dir: artifact cache; every folder is keyed by the fingerprints of its inputs,
            so a rerun reuses what is up to date and interrupted prior runs resume.
        tokenizer_dirs: frozen tokenizer folders to use instead of training, by kind
            ("partvq", "rvq"), e.g. those of `python -m bench tokenizer`; the RVQ folder is
            read only after the PartVQ priors are trained.
        include_rvq: False leaves out the ResidualVQ and its prior (the PartVQ rows only:
            MoGeFlow against the categorical prior on the same tokenizer).
        evaluator_dir: a frozen evaluator folder to score with instead of the preset's own
            (e.g. the shipped one, so that rows scored on other machines stay comparable:
            retraining the evaluator elsewhere gives other weights); refused unless it was
            trained on `dataset`.

    Returns:
        A JSON-ready dict: preset, dataset, artifacts (fingerprints, folders), parameters,
        budget, sampling, per split ("test", "real") the protocol summary, per-repeat values
        and notes, attribute accuracy (test) and ms/motion per row, and timings.
    """
    from mogeflow.data import load_dataset

    p = get_preset(preset) if isinstance(preset, str) else preset
    root = Path(work_dir)  # every folder in it is keyed by its inputs, so presets share it
    started = time.perf_counter()
    seconds = {}
    dataset = dataset or load_dataset("builtin", size=p.size, seed=seed, progress=progress)

    folders: dict[str, Path] = {}

    def tokenizer(kind: str, config: TrainConfig) -> FrozenTokenizer:
        folders[kind] = given.get(kind) or cached_tokenizer(dataset, config, root,
                                                            progress=progress)
        return FrozenTokenizer.load(folders[kind])

    def lap(name: str) -> None:
        seconds[name] = time.perf_counter() - started - sum(seconds.values())

    # 1. the PartVQ, and the frozen evaluator
    given = {k: Path(v) for k, v in (tokenizer_dirs or {}).items()}
    part_config = train_preset(p.tokenizer, **({"steps": p.tokenizer_steps}
                                               if p.tokenizer_steps else {}), seed=seed,
                               skeleton=dataset.skeleton)
    partvq = tokenizer("partvq", part_config)
    lap("partvq")
    if evaluator_dir is not None:
        evaluator = TextMotionEvaluator.load(evaluator_dir, device=device)
        evaluator.check_dataset(dataset.fingerprint, source=f"dataset {dataset.path}")
    else:
        eval_config = (EvaluatorTrainConfig(steps=p.evaluator_steps, seed=seed)
                       if p.evaluator_steps else None)
        evaluator = load_evaluator(dataset, cache_dir=root / "evaluators" if eval_config
                                   else None, config=eval_config, progress=progress)
    lap("evaluator")

    # 2. priors on the PartVQ under one budget
    flow_config = FlowTrainConfig.for_preset(p.flow, seed=seed, **(
        {"steps": p.flow_steps} if p.flow_steps else {}))
    masked_config = MaskedTrainConfig.matching(flow_config)
    text_cache = root / "text_cache"

    def flow_prior(kind: str, tok: FrozenTokenizer) -> Path:
        run = _run_dir(root, f"flow-{kind}", tok, flow_config)
        if (run / "prior" / "config.json").is_file():
            return run / "prior"
        # the folder records its tokenizer: MoGeFlowPipeline.from_pretrained(prior) opens it
        return train_flow(tok, *_code_sets(tok, dataset, root, progress), flow_config, run,
                          cache_dir=text_cache, device=device, progress=progress,
                          tokenizer_dir=folders[kind])

    priors = {"partvq": flow_prior("partvq", partvq)}
    run = _run_dir(root, "masked", partvq, masked_config)
    masked_dir = (run / "prior" if (run / "prior" / "config.json").is_file() else
                  train_masked(partvq, *_code_sets(partvq, dataset, root, progress),
                               masked_config, run, cache_dir=text_cache, device=device,
                               progress=progress))
    lap("priors_partvq")

    # 3. a ResidualVQ matched to the PartVQ's parameter count, and its flow prior
    part_params = count_parameters(partvq.model)
    if include_rvq:
        rvq = tokenizer("rvq", matched_rvq_config(part_config, part_params))
        priors["rvq"] = flow_prior("rvq", rvq)
        lap("rvq_and_prior")

    # 4. generate_fns, all scored by one code path
    flow = MoGeFlowPipeline.from_pretrained(priors["partvq"], tokenizer=partvq, device=device)
    masked = MaskedPriorPipeline.from_pretrained(masked_dir, partvq, device=device)
    sampling = {"steps": p.sample_steps, "guidance": p.guidance}
    generators = {
        "flow_nearest": TimedGenerator(lambda c, n, s: flow.generate_fn(
            c, n, s, terminal="nearest", **sampling)),
        "flow_continuous": TimedGenerator(lambda c, n, s: flow.generate_fn(
            c, n, s, terminal="continuous", **sampling)),
        "categorical": TimedGenerator(lambda c, n, s: masked.generate_fn(c, n, s, **sampling)),
    }
    reconstructions = {"partvq_reconstruction": timed_reconstruction(partvq)}
    if include_rvq:
        rvq_flow = rvq_flow_pipeline(priors["rvq"], rvq, device=device)
        generators["rvq_flow"] = TimedGenerator(lambda c, n, s: rvq_flow.generate_fn(
            c, n, s, terminal="nearest", **sampling))
        reconstructions["rvq_reconstruction"] = timed_reconstruction(rvq)
    timers = {**{k: v[1] for k, v in reconstructions.items()}, **generators}

    # 5. score: test split (every row), real subset (reconstruction rows)
    fns = {ROWS[k]: v[0] for k, v in reconstructions.items()}
    fns.update({ROWS[k]: v for k, v in generators.items()})
    test = evaluate(fns, dataset, split="test", repeats=p.repeats, seed=seed,
                    evaluator=evaluator, mm_prompts=p.mm_prompts, mm_samples=p.mm_samples,
                    progress=progress)
    ms = {ROWS[k]: t.ms_per_motion for k, t in timers.items()}
    attributes = {REAL_ROW: attribute_accuracy(dataset, "test", None, seed)}
    for key, fn in fns.items():
        attributes[key] = attribute_accuracy(dataset, "test", fn, seed)
    splits = {"test": {**test.to_dict(), "attributes": attributes, "ms_per_motion": ms}}
    if not attributes[REAL_ROW]["checks"]:
        splits["test"]["notes"].append(no_ground_truth_note(dataset, "test"))
    if "real" not in dataset.splits:
        splits["test"]["notes"].append(f"{dataset.name} has no real subset (real.txt, which "
                                       "only the built-in corpus has): no real-mocap rows")
    else:
        n_real = len(dataset.split("real"))
        batch = min(32, n_real)
        real = evaluate({ROWS[k]: v[0] for k, v in reconstructions.items()}, dataset,
                        split="real", repeats=p.repeats, seed=seed, evaluator=evaluator,
                        batch_size=batch, mm_prompts=0, progress=progress)
        if batch < 32:
            real.notes.append(f"R-Precision over batches of {batch} (the real subset has "
                              f"{n_real} samples), not 32: not comparable to the test rows")
        splits["real"] = real.to_dict()
    lap("scoring")

    flow_params = count_parameters(flow.prior.field)
    masked_params = count_parameters(masked.model)
    artifacts = {"partvq": {"fingerprint": partvq.fingerprint, "parameters": part_params},
                 "given_tokenizers": {k: str(v) for k, v in given.items()},
                 "evaluator": evaluator.fingerprint, "flow_partvq": str(priors["partvq"]),
                 "masked": str(masked_dir)}
    parameters = {"flow_field_partvq": flow_params,
                  "flow_length_predictor": count_parameters(flow.prior.length),
                  "masked_transformer": masked_params,
                  "masked_vs_flow": masked_params / flow_params - 1.0}
    if include_rvq:
        artifacts.update(rvq={"fingerprint": rvq.fingerprint, "width": rvq.config.width,
                              "parameters": count_parameters(rvq.model)},
                         flow_rvq=str(priors["rvq"]))
        parameters["flow_field_rvq"] = count_parameters(rvq_flow.prior.field)
    return {
        "preset": asdict(p),
        "dataset": {"name": dataset.name, "fingerprint": dataset.fingerprint},
        "artifacts": artifacts,
        "parameters": parameters,
        "budget": {"flow": config_to_dict(flow_config), "masked": config_to_dict(masked_config)},
        "sampling": {**sampling, "flow_solver": "euler", "masked_temperature":
                     masked.defaults.temperature},
        "splits": splits,
        "seconds": {**seconds, "total": time.perf_counter() - started},
        "torch_threads": torch.get_num_threads(),
    }


def interval_cell(entry: dict | None, digits: int = 3) -> str:
    """The "mean ± half-width" cell of a summary entry; "-" when missing or not finite."""
    if entry is None or entry.get("mean") is None or not np.isfinite(entry["mean"]):
        return "-"
    return f"{entry['mean']:.{digits}f} ± {entry['half_width']:.{digits}f}"


def comparison_table(result: dict, split: str = "test") -> str:
    """Markdown: | row | R@1 | R@2 | R@3 | FID | MM-Dist | Diversity | MModality |
    yaw travel / real | jitter deg/s | jerk / real | attribute acc. | ms/motion |, mean ± 95%
    half-width (smoothness: see `mogeflow.eval.smoothness`; attributes: binomial interval over
    the checks; ms/motion: wall time per generated motion on this machine)."""
    part = result["splits"][split]
    head = ["row", *[label for label, _ in TABLE_METRICS], "attribute acc.", "ms/motion"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row, values in part["summary"].items():
        cells = [interval_cell(values.get(metric)) for _, metric in TABLE_METRICS]
        cells.append(interval_cell(part.get("attributes", {}).get(row)))
        ms = part.get("ms_per_motion", {}).get(row)
        cells.append(f"{ms:.1f}" if ms is not None else "-")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# the budget fields both priors take from the flow preset (the lr: each its own tuned one)
BUDGET_FIELDS = ("steps", "batch_size", "lr", "warmup_steps", "betas", "weight_decay",
                 "ema_decay")


def budget_pairs(result: dict) -> dict[str, tuple]:
    """(flow, categorical prior) of each of `BUDGET_FIELDS` in a saved comparison `result`, and
    of the transformer body's residual dropout (0 where a result written before the
    categorical prior had its own records no resolved body)."""
    flow, masked = result["budget"]["flow"], result["budget"]["masked"]
    pairs = {k: (flow[k], masked[k]) for k in BUDGET_FIELDS}
    pairs["dropout"] = ((flow.get("field_config") or {}).get("dropout", 0.0),
                        (masked.get("model") or {}).get("dropout", 0.0))
    return pairs


def with_run_rows(result: dict, evaluation_dir: str | Path, *,
                  suffix: str = " (this run)") -> tuple[dict, str]:
    """A saved comparison `result` (e.g. bench/results/quality_cpu.json) with the generated
    and reconstruction rows of one run's evaluation added to its test split as `row + suffix`,
    and a sentence saying where they come from. The result comes back unchanged, with the
    reason, when that evaluation does not exist or was scored through another evaluator or on
    another corpus (its numbers would not compare).

    Args:
        evaluation_dir: the run's 06_evaluation folder (protocol.json, the saved
            `ProtocolResult`; attributes.json, the attribute reports per row).
    """
    folder = Path(evaluation_dir)
    if not (folder / "protocol.json").is_file():
        return result, (f"This run's rows are not shown: {folder / 'protocol.json'} does not "
                        "exist (run 06_evaluation first).")
    protocol = json.loads((folder / "protocol.json").read_text())
    attributes = (json.loads((folder / "attributes.json").read_text())
                  if (folder / "attributes.json").is_file() else {})
    evaluator = protocol["protocol"]["evaluator"]["fingerprint"]
    corpus = protocol["protocol"]["dataset"]["fingerprint"]
    theirs = result["artifacts"]["evaluator"], result["dataset"]["fingerprint"]
    if (evaluator, corpus) != theirs:
        return result, (f"This run's rows are not shown: it was scored by evaluator "
                        f"{short(evaluator)} on corpus {short(corpus)}, the comparison by "
                        f"{short(theirs[0])} on {short(theirs[1])}, so they do not compare.")
    test = dict(result["splits"]["test"])
    summary, cells = dict(test["summary"]), dict(test.get("attributes", {}))
    added = [row for row in protocol["summary"] if row != REAL_ROW]
    for row in added:
        summary[row + suffix] = protocol["summary"][row]
        cell = saved_accuracy(attributes.get(row, {}))
        if cell is not None:
            cells[row + suffix] = cell
    test.update(summary=summary, attributes=cells)
    note = (f"Rows marked{suffix} ({', '.join(added)}) come from this run's own evaluation, "
            f"scored through the same evaluator file ({short(evaluator)}) on the same corpus, "
            f"over {protocol['protocol']['repeats']} repeats against the comparison's "
            f"{result['preset']['repeats']}; the other rows are the committed run's.")
    return {**result, "splits": {**result["splits"], "test": test}}, note
