"""The flow-recipe ablation in one table: every lever tried, from the benchmarks' own results.

    python bench/recipe_table.py

Reads, from bench/results:
- flow_recipe_800.json  training levers, one factor each, 800 steps (`bench/flow_recipe.py`);
- flow_recipe_3000_plateau.json  levers on the cpu recipe at 3000 steps on the 6000-step
                        PartVQ (`bench/flow_recipe.py --steps 3000 --tag plateau ...`);
- flow_recipe_3000_plateau_lr.json, flow_recipe_3000_plateau_masked_lr.json  the peak lr of
                        both priors (`--levers lr1e-3 ... --masked-levers lr1e-3 ...`);
- flow_recipe_3000_plateau_shape.json  depth 6 and depth 2 at the cpu preset's parameters
                        (`--levers endpoint_code_ce deep6 wide2 --no-masked`), and depth 6
                        again with 10 repeats (`_confirm`);
- flow_recipe_3000_temporal4.json  both priors on the weight-4 frame-difference PartVQ, with
                        `_masked_lr5e-4` and `_masked_lr2e-3` the categorical prior's lr on it
                        and `_seed1` both priors on a second weight-4 tokenizer run (seed 1);
- training_steps.json   both priors at several optimiser step counts (`bench/training_steps.py`),
                        and `_temporal4` both at 6000 steps on the weight-4 PartVQ (the
                        shipped tokenizer, `--steps 6000 --tag temporal4`);
- quality_cpu.json      the final recipe at 3000 steps against both baselines
                        (`bench/quality.py --preset cpu --partvq ... --rvq ...`, the 6000-step
                        weight-4 PartVQ and its matched ResidualVQ, every prior reading clip
                        positions), `_no_clip_position` the same before clip_position became
                        the cpu preset's default (quality_cpu.json until then),
                        `_masked_no_dropout` the
                        same before the categorical prior took its tuned dropout, and
                        `_temporal0` the same on the 6000-step tokenizers of the reference's
                        loss, `_temporal4_10000` on the weight-4 tokenizers trained 10000
                        steps (`--partvq ... --rvq ... --tag temporal4_10000`), and
                        `_temporal4_10000_rvq16000` with the ResidualVQ trained 16000 steps;
- quality_cpu_plateau.json  the same before the lr sweep (`--tag plateau`, every prior at 1e-3);
- quality_cpu_partvq_only_temporal1.json  the PartVQ rows on the frame-difference tokenizer
                        (`--partvq ... --no-rvq --tag temporal1`, every prior at 1e-3), and
                        `_temporal1_rerun` on the same command retrained, each prior at its
                        tuned lr, `_temporal0.5` at weight 0.5 and `_temporal4` at weight 4;
- flow_recipe_6000_temporal4_dropout.json  residual dropout 0.1 in the field at 6000 steps on
                        the weight-4 PartVQ (`--levers endpoint_code_ce dropout0.1 --no-masked`),
                        and `_masked` in the categorical prior's body (`--levers --masked-levers
                        endpoint_code_ce dropout0.1`);
- flow_recipe_3000_temporal4_dropout_both.json  dropout 0.1 in both priors at 3000 steps
                        (`--levers dropout0.1 --masked-levers dropout0.1`), gathered beside
                        the rows without it (`quality_cpu_masked_no_dropout`);
- flow_recipe_3000_clip_position.json  both priors reading each frame's position in its clip
                        (`--levers clip_position --masked-levers clip_position`), gathered
                        beside the headline rows without it
                        (`quality_cpu_no_clip_position`),
                        `_guidance` both at s = 1.5 and 3 (`--guidance 1.5 3 --repeats 5`), and
                        `_seed1` / `_seed2` both trained from seed 1 / 2 (`--seed N`);
- flow_recipe_3000_clip_length.json  both priors also reading their clip's length
                        (`--levers clip_length --masked-levers clip_length --tag clip_length`),
                        gathered beside the headline's rows (`quality_cpu`, same draws), and
                        `_seed1` both trained from seed 1 (`--seed 1`);
- geometry_control*.json  MoGeFlow on the shuffled codebook beside the real one
                        (`bench/geometry_control.py`, per lever and training seed);
- flow_recipe_3000_flow_levers.json  the flow's own levers on the cpu preset (`--levers
                        cpu_logit_normal code_ce3 code_ce_geometric --no-masked --tag
                        flow_levers`), gathered beside the headline's rows;
- guidance.json         guidance scale and interval on the shipped prior (`bench/guidance.py`),
                        `_temporal4_6000` the scale on the 6000-step MoGeFlow (`--tag`), and
                        `_shipped_low` s <= 1 on the shipped 3000-step one;
- solvers.json          solver and step budget on the shipped prior (`bench/solvers.py`).
Each section compares its rows with its own baseline on FID and R@3: "better" / "worse" when
the 95% intervals are apart, "same" when they overlap. Writes bench/results/flow_recipe.{json,md}.
A missing result file is named in the table, not skipped silently.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import RESULTS, write_result  # noqa: E402
from mogeflow.eval.protocol import Interval  # noqa: E402

METRICS = ("R@3", "FID", "jerk_ratio")
REFERENCE_ROWS = {"real motion"}  # and every "... reconstruction" row: floors, not levers


# the headline pair's rows in a flow_recipe result (`--levers clip_position --masked-levers
# clip_position`)
SEED_ROWS = ("clip_position s=2", "categorical_clip_position s=2")


def headline_result(steps: int, seed: int) -> str:
    """The name of the flow_recipe result of the headline pair (the cpu preset with clip
    positions) trained `steps` optimiser steps from `seed`."""
    return f"flow_recipe_{steps}_clip_position" + (f"_seed{seed}" if seed else "")


def test_table(result: dict) -> dict:
    """The test-split table of a scored result: a quality result's `splits.test`, a flow_recipe
    result's `table`."""
    return result["splits"]["test"] if "splits" in result else result["table"]


def verdict(row: dict, base: dict, metric: str) -> str:
    """better / worse / same for `metric` of row against base ([mean, half-width] each)."""
    ours, theirs = Interval(*row[metric]), Interval(*base[metric])
    if not (ours.below(theirs) or theirs.below(ours)):
        return "same"
    lower_is_better = metric == "FID"
    return "better" if ours.below(theirs) == lower_is_better else "worse"


def _pairs(summary: dict) -> dict:
    """{row: {metric: {mean, half_width}}} -> {row: {metric: [mean, half_width]}}."""
    return {row: {m: [v["mean"], v["half_width"]] for m, v in metrics.items()}
            for row, metrics in summary.items()}


def headline_retrainings(steps: int = 3000) -> list[int]:
    """The training seeds of the committed `flow_recipe_<steps>_clip_position_seed<N>` results
    (the headline pair retrained), in order."""
    prefix = f"{headline_result(steps, 0)}_seed"
    stems = (p.stem.removeprefix(prefix) for p in RESULTS.glob(f"{prefix}*.json"))
    return sorted(int(seed) for seed in stems if seed.isdigit())


def paired_fid(per_repeat: dict, baseline: str) -> dict:
    """{row: [mean, 95% half-width]} of each row's FID minus the baseline's, repeat by repeat:
    the rows of one scoring run share their draws (real crops, captions, lengths), so the
    difference is measured on the same samples and its interval is the tighter, paired one."""
    import numpy as np

    base = per_repeat.get(baseline, {}).get("FID")
    out = {}
    for row, metrics in per_repeat.items():
        ours = metrics.get("FID")
        if row == baseline or base is None or ours is None or len(ours) != len(base) \
                or len(base) < 2:
            continue
        d = np.asarray(ours) - np.asarray(base)
        out[row] = [float(d.mean()), float(1.96 * d.std(ddof=1) / np.sqrt(len(d)))]
    return out


def _recipe_context(record: dict) -> str:
    """A flow_recipe result's tokenizer, evaluator and repeats, as its section states them."""
    tokenizer = (f"({record['tokenizer_steps']} steps)" if record["tokenizer_steps"]
                 else f"({record['tokenizer']})")
    return (f"tokenizer {record['tokenizer_fingerprint'][:12]} {tokenizer}, evaluator "
            f"{record['evaluator_fingerprint'][:12]}, {record['repeats']} repeats")


def categorical_lr_weight4() -> list[dict]:
    """One section of the categorical prior's lr on the weight-4 PartVQ, gathered from the
    runs that trained it: its default (1e-3, `categorical s=2` of flow_recipe_3000_temporal4)
    and `--masked-levers lr5e-4` / `lr2e-3`, each its own file."""
    rows, sources, context = {}, [], None
    for suffix in ("", "_masked_lr5e-4", "_masked_lr2e-3"):
        path = RESULTS / f"flow_recipe_3000_temporal4{suffix}.json"
        if not path.is_file():
            continue
        record = json.loads(path.read_text())
        rows.update({r: v for r, v in _pairs(record["table"]["summary"]).items()
                     if r.startswith("categorical")})
        sources.append(path.name)
        context = context or _recipe_context(record)
    if len(sources) < 2:
        return []
    return [{"name": "the categorical prior's peak lr on the weight-4 PartVQ (3000 steps; "
                     "categorical s=2 is its default, 1e-3)", "source": ", ".join(sources),
             "baseline": "categorical s=2", "rows": rows, "context": context, "departs": []}]


def both_priors_with_dropout() -> list[dict]:
    """One section of both priors with residual dropout 0.1 at 6000 steps, gathered from the
    two runs that trained them; paired across the files only when their repeats drew the same
    samples (the same protocol seeds)."""
    names = ("flow_recipe_6000_temporal4_dropout", "flow_recipe_6000_temporal4_dropout_masked")
    paths = [RESULTS / f"{n}.json" for n in names]
    if not all(p.is_file() for p in paths):
        return []
    flow, masked = (json.loads(p.read_text()) for p in paths)
    rows, per_repeat = {}, {}
    for record, row in ((flow, "dropout0.1 s=2"), (masked, "categorical_dropout0.1 s=2")):
        rows[row] = _pairs(record["table"]["summary"])[row]
        per_repeat[row] = record["table"]["per_repeat"][row]
    same_draws = (flow["table"]["protocol"]["repeat_seeds"]
                  == masked["table"]["protocol"]["repeat_seeds"])
    baseline = "categorical_dropout0.1 s=2"
    return [{"name": "both priors with residual dropout 0.1 (6000 steps, the weight-4 PartVQ)",
             "source": ", ".join(p.name for p in paths), "baseline": baseline,
             "rows": {"real motion": _pairs(flow["table"]["summary"])["real motion"], **rows},
             "paired_fid": paired_fid(per_repeat, baseline) if same_draws else {},
             "context": _recipe_context(flow), "departs": ["dropout0.1 s=2"]}]


def beside_quality_rows(recipe: str, quality: str, ours: dict[str, str], baseline: str,
                        title: str) -> list[dict]:
    """One section of a flow_recipe result's rows beside rows of a quality (or another
    flow_recipe) result (`ours`: section row -> its row), on the same tokenizer and evaluator;
    paired when the protocol seeds match (the same draws)."""
    paths = [RESULTS / f"{recipe}.json", RESULTS / f"{quality}.json"]
    if not all(p.is_file() for p in paths):
        return []
    record, result = (json.loads(p.read_text()) for p in paths)
    test = test_table(result)
    rows = _pairs(record["table"]["summary"])
    per_repeat = dict(record["table"]["per_repeat"])
    for row, theirs in ours.items():
        rows[row] = _pairs(test["summary"])[theirs]
        per_repeat[row] = test["per_repeat"][theirs]
    same_draws = record["table"]["protocol"]["repeat_seeds"] == test["protocol"]["repeat_seeds"]
    return [{"name": title, "source": ", ".join(p.name for p in paths), "baseline": baseline,
             "rows": rows, "paired_fid": paired_fid(per_repeat, baseline) if same_draws else {},
             "context": _recipe_context(record),
             "departs": [r for r in rows if r.split(" ")[0] in record["departs_from_paper"]]}]


def dropout_at_3000() -> list[dict]:
    """Both priors with residual dropout 0.1 at the comparison's 3000 steps (one scoring run,
    `flow_recipe_3000_temporal4_dropout_both`) beside the MoGeFlow and categorical rows without
    it (`quality_cpu_masked_no_dropout`, quality_cpu as it was before the categorical prior took
    its tuned dropout)."""
    return beside_quality_rows(
        "flow_recipe_3000_temporal4_dropout_both", "quality_cpu_masked_no_dropout",
        {"MoGeFlow (no dropout)": "MoGeFlow nearest",
         "categorical (no dropout)": "categorical prior"}, "categorical_dropout0.1 s=2",
        "both priors with residual dropout 0.1 at 3000 steps (the weight-4 PartVQ), beside the "
        "rows without it (quality_cpu before the categorical prior's dropout)")


def dropout_at_6000_on_the_10000_step_partvq() -> list[dict]:
    """MoGeFlow at 6000 steps with and without residual dropout on the PartVQ trained 10000
    steps (`flow_recipe_6000_temporal4_10000_dropout`) beside both priors at the comparison's
    3000 steps on it (`quality_cpu_temporal4_10000`)."""
    return beside_quality_rows(
        "flow_recipe_6000_temporal4_10000_dropout", "quality_cpu_temporal4_10000",
        {"MoGeFlow 3000": "MoGeFlow nearest", "categorical 3000": "categorical prior"},
        "MoGeFlow 3000", "MoGeFlow at 6000 steps with and without residual dropout on the "
        "10000-step weight-4 PartVQ, beside both priors at 3000 steps on it")


def clip_position_at_3000() -> list[dict]:
    """Both priors reading each frame's position in its clip (`clip_position`, one scoring
    run, `flow_recipe_3000_clip_position`) beside both without it
    (`quality_cpu_no_clip_position`, the headline comparison before clip positions, same
    tokenizer, evaluator and draws)."""
    return beside_quality_rows(
        "flow_recipe_3000_clip_position", "quality_cpu_no_clip_position",
        {"MoGeFlow": "MoGeFlow nearest", "categorical": "categorical prior"}, "MoGeFlow",
        "both priors reading how far into its clip each frame is (clip_position, 3000 steps, "
        "the shipped weight-4 PartVQ), beside the headline rows without it")


def clip_position_across_seeds() -> list[dict]:
    """Both clip_position priors trained from seed 1 (`flow_recipe_3000_clip_position_seed1`)
    beside the same priors from seed 0 (the headline, `quality_cpu`), on the same
    draws: how far a retraining from another seed moves each prior."""
    return beside_quality_rows(
        "flow_recipe_3000_clip_position_seed1", "quality_cpu",
        {"MoGeFlow seed 0": "MoGeFlow nearest", "categorical seed 0": "categorical prior"},
        "MoGeFlow seed 0", "both clip_position priors from training seed 1 (the rows named "
        "clip_position) beside the headline's from seed 0, on the same draws")


def clip_length_at_3000() -> list[dict]:
    """Both priors reading their clip's length on top of the positions (`clip_length`, one
    scoring run, `flow_recipe_3000_clip_length`) beside the headline's priors with positions
    only (`quality_cpu`, same tokenizer, evaluator, seed and draws)."""
    return beside_quality_rows(
        "flow_recipe_3000_clip_length", "quality_cpu",
        {"MoGeFlow (positions only)": "MoGeFlow nearest",
         "categorical (positions only)": "categorical prior"}, "categorical_clip_length s=2",
        "both priors reading their clip's length on top of each frame's position (clip_length, "
        "3000 steps, the shipped weight-4 PartVQ), beside the headline's positions-only rows "
        "on the same draws")


def flow_levers_at_3000() -> list[dict]:
    """Levers of the flow's own training on the cpu preset (`flow_recipe_3000_flow_levers`:
    logit-normal time sampling, the code cross-entropy at weight 3, its geometric target),
    beside the headline's MoGeFlow and categorical rows (`quality_cpu`, same draws)."""
    return beside_quality_rows(
        "flow_recipe_3000_flow_levers", "quality_cpu",
        {"MoGeFlow (cpu preset)": "MoGeFlow nearest", "categorical": "categorical prior"},
        "MoGeFlow (cpu preset)", "the flow's own training levers on the cpu preset (3000 "
        "steps, seed 0, the shipped weight-4 PartVQ), beside the headline's rows on the same "
        "draws")


def twice_the_steps() -> list[dict]:
    """Both headline priors trained 6000 steps (`flow_recipe_6000_clip_position[_seed<N>]`)
    beside the same priors of the same seed at the comparison's 3000 (`quality_cpu` for seed 0,
    `flow_recipe_3000_clip_position_seed<N>` otherwise), on the headline's draws: whether the
    comparison was cut short of either prior's plateau."""
    out = []
    for seed in [0, *headline_retrainings(6000)]:
        shorter, rows = ((headline_result(3000, seed), SEED_ROWS) if seed else
                         ("quality_cpu", ("MoGeFlow nearest", "categorical prior")))
        out += beside_quality_rows(
            headline_result(6000, seed), shorter,
            dict(zip(("MoGeFlow 3000", "categorical 3000"), rows, strict=True)), SEED_ROWS[1],
            f"both headline priors at 6000 steps and at 3000, training seed {seed} (the shipped "
            "weight-4 PartVQ, the headline's draws)")
    return out


def scored_section(path: Path, title: str, baseline: str) -> dict:
    """The section of one result that scored its rows together at one guidance (training_steps,
    geometry_control): every row paired against `baseline`."""
    record = json.loads(path.read_text())
    return {"name": title, "source": path.name, "baseline": baseline,
            "rows": _pairs(record["table"]["summary"]),
            "paired_fid": paired_fid(record["table"]["per_repeat"], baseline),
            "context": f"tokenizer {record['tokenizer_fingerprint'][:12]} "
                       f"({record['tokenizer']}), evaluator "
                       f"{record['evaluator_fingerprint'][:12]}, guidance "
                       f"{record['guidance']:g}, {record['repeats']} repeats",
            "departs": []}


def geometry_controls() -> list[dict]:
    """MoGeFlow trained on the shuffled codebook (`bench/geometry_control.py`, one result per
    lever and training seed) beside the same recipe on the real codebook and the headline's
    categorical prior, scored together."""
    out = []
    for path in sorted(RESULTS.glob("geometry_control*.json")):
        record = json.loads(path.read_text())
        recipe = ("the headline's recipe" if record["lever"] == "clip_position" else
                  f"lever {record['lever']} on both MoGeFlow rows")
        out.append(scored_section(
            path, f"MoGeFlow on a shuffled codebook: does the flow use the geometry? ({recipe}, "
                  f"3000 steps, training seed {record['seed']}, the shipped weight-4 PartVQ, the "
                  "headline's draws)", "MoGeFlow"))
    return out


def temperature_runs() -> list[tuple[str, str, str]]:
    """(result name, section title, baseline) of every `bench/head_temperature.py` result."""
    runs = []
    for path in sorted(RESULTS.glob("head_temperature*.json")):
        tag = path.stem.removeprefix("head_temperature").strip("_") or "untagged"
        runs.append((path.stem, f"the codebook head's temperature at sampling ({tag}; "
                                "sampling only)", "T1"))
    return runs


def sections() -> list[dict]:
    out = []
    for name, title, baseline in (
            ("flow_recipe_800", "training levers, one factor each (800 steps)", "paper s=2"),
            ("flow_recipe_3000_plateau", "training levers on the cpu recipe, one factor each "
             "(3000 steps, the 6000-step PartVQ, lr 1e-3)", "endpoint_code_ce s=2"),
            ("flow_recipe_3000_plateau_lr", "peak learning rate of both priors (3000 steps, "
             "the 6000-step PartVQ; endpoint_code_ce is lr 1e-3)", "endpoint_code_ce s=2"),
            ("flow_recipe_3000_plateau_masked_lr", "the categorical prior's peak lr below its "
             "default (3000 steps, the 6000-step PartVQ)", "categorical_lr1e-3 s=2"),
            ("flow_recipe_3000_plateau_shape", "depth against width at the cpu preset's "
             "parameter count (3000 steps, the 6000-step PartVQ, lr 2e-3)",
             "endpoint_code_ce s=2"),
            ("flow_recipe_3000_plateau_shape_confirm", "depth 6 confirmed with 10 repeats "
             "(3000 steps, the 6000-step PartVQ, lr 2e-3)", "endpoint_code_ce s=2"),
            ("flow_recipe_3000_temporal4", "both priors on the frame-difference weight-4 "
             "PartVQ (3000 steps, each prior at its tuned lr)", "categorical s=2"),
            ("flow_recipe_3000_temporal4_seed1", "both priors on a second weight-4 PartVQ run "
             "(tokenizer seed 1; 3000 steps, each prior at its tuned lr)", "categorical s=2"),
            ("flow_recipe_6000_temporal4_dropout", "residual dropout in the field (6000 steps, "
             "the weight-4 PartVQ; endpoint_code_ce is training_steps_temporal4's MoGeFlow "
             "6000)", "endpoint_code_ce s=2"),
            ("flow_recipe_6000_temporal4_dropout_masked", "residual dropout in the categorical "
             "prior's body (6000 steps, the weight-4 PartVQ; categorical is "
             "training_steps_temporal4's categorical 6000)", "categorical s=2"),
            ("flow_recipe_3000_clip_position_guidance", "guidance scale of both priors with "
             "clip_position (3000 steps, the shipped weight-4 PartVQ; their s = 2 rows are in "
             "the clip_position section, whose first 5 repeats are these draws)",
             "categorical_clip_position s=1.5"),
            *((f"flow_recipe_3000_clip_position_seed{seed}", "both priors with clip_position "
               f"from training seed {seed} (3000 steps, the shipped weight-4 PartVQ, the "
               "headline's draws)", "categorical_clip_position s=2")
              for seed in headline_retrainings()),
            ("flow_recipe_3000_clip_length_seed1", "both priors with clip_length from "
             "training seed 1 (3000 steps, the shipped weight-4 PartVQ, the headline's draws)",
             "categorical_clip_length s=2")):
        path = RESULTS / f"{name}.json"
        if not path.is_file():
            continue
        record = json.loads(path.read_text())
        rows = _pairs(record["table"]["summary"])
        out.append({"name": title, "source": path.name, "baseline": baseline, "rows": rows,
                    "paired_fid": paired_fid(record["table"]["per_repeat"], baseline),
                    "context": _recipe_context(record),
                    "departs": [r for r in rows if r.split(" ")[0] in
                                record["departs_from_paper"]]})
    out += categorical_lr_weight4()
    out += both_priors_with_dropout()
    out += dropout_at_3000()
    out += dropout_at_6000_on_the_10000_step_partvq()
    out += clip_position_at_3000()
    out += clip_position_across_seeds()
    out += twice_the_steps()
    out += clip_length_at_3000()
    out += flow_levers_at_3000()
    out += geometry_controls()
    for name, title, baseline in (
            ("training_steps", "optimiser steps, both priors (one complete run per count)",
             "MoGeFlow 3000"),
            ("training_steps_temporal4", "optimiser steps, both priors on the weight-4 PartVQ "
             "(one complete run per count)", "categorical 6000")):
        path = RESULTS / f"{name}.json"
        if not path.is_file():
            continue
        out.append(scored_section(path, title, baseline))
    for name, title in (("quality_cpu", "the final recipe at the comparison's "
                         "budget: the cpu preset with clip_position (the 6000-step weight-4 "
                         "PartVQ and its matched ResidualVQ, each prior at its tuned lr and "
                         "dropout)"),
                        ("quality_cpu_no_clip_position", "the same before clip_position "
                         "became the cpu preset's default (the 6000-step weight-4 PartVQ and "
                         "its matched ResidualVQ)"),
                        ("quality_cpu_masked_no_dropout", "the same before the categorical "
                         "prior took its tuned dropout (neither prior with dropout)"),
                        ("quality_cpu_temporal4_10000", "the same comparison on the weight-4 "
                         "tokenizers trained 10000 steps (the PartVQ flat on validation MPJPE, "
                         "the ResidualVQ still falling), each prior at its tuned lr and "
                         "dropout"),
                        ("quality_cpu_temporal4_10000_rvq16000", "the same comparison with the "
                         "ResidualVQ trained 16000 steps (both tokenizers flat on validation "
                         "MPJPE: the PartVQ at 10000 steps, the ResidualVQ at 16000)"),
                        ("quality_cpu_temporal0", "the same comparison on the 6000-step "
                         "tokenizers of the reference's loss (weight 0), each prior at its "
                         "tuned lr"),
                        ("quality_cpu_plateau", "the same comparison before the lr sweep "
                                                "(6000-step tokenizers, every prior at 1e-3)"),
                        ("quality_cpu_partvq_only_temporal1", "the same comparison on the "
                         "6000-step frame-difference PartVQ (temporal_weight 1, every prior at "
                         "1e-3)"),
                        ("quality_cpu_partvq_only_temporal1_rerun", "the same command retrained "
                         "from scratch (temporal_weight 1, another tokenizer run), each prior "
                         "at its tuned lr"),
                        ("quality_cpu_partvq_only_temporal0.5", "the same comparison on the "
                         "6000-step PartVQ with temporal_weight 0.5, each prior at its tuned "
                         "lr"),
                        ("quality_cpu_partvq_only_temporal4", "the same comparison on the "
                         "6000-step PartVQ with temporal_weight 4, each prior at its tuned "
                         "lr")):
        path = RESULTS / f"{name}.json"
        if path.is_file():
            record = json.loads(path.read_text())
            out.append({"name": title, "source": path.name, "baseline": "categorical prior",
                        "rows": _pairs(record["splits"]["test"]["summary"]),
                        "paired_fid": paired_fid(record["splits"]["test"]["per_repeat"],
                                                 "categorical prior"),
                        "context": f"{record['budget']['flow']['steps']} steps, guidance "
                                   f"{record['sampling']['guidance']}, evaluator "
                                   f"{record['artifacts']['evaluator'][:12]}, "
                                   f"{record['preset']['repeats']} repeats", "departs": []})
    for name, title, baseline in (("guidance", "guidance scale and interval (sampling only)",
                                   "s2"),
                                  ("guidance_temporal4_6000", "guidance scale on the 6000-step "
                                   "MoGeFlow of the weight-4 PartVQ (sampling only)", "s2"),
                                  ("guidance_shipped_low", "guidance at and below 1 on the "
                                   "shipped 3000-step MoGeFlow (sampling only)", "s2"),
                                  ("solvers", "solver and steps (sampling only)", "euler96"),
                                  *temperature_runs()):
        path = RESULTS / f"{name}.json"
        if path.is_file():
            record = json.loads(path.read_text())
            out.append({"name": title, "source": path.name, "baseline": baseline,
                        "rows": {r: v["metrics"] for r, v in record["rows"].items()},
                        "paired_fid": record.get("paired_fid", {}),
                        "context": f"prior {record['prior']}, tokenizer {record['tokenizer']}, "
                                   f"evaluator {record['evaluator']}, "
                                   f"{record['repeats']} repeats", "departs": []})
    return out


def markdown(found: list[dict], missing: list[str]) -> str:
    lines = ["# Flow recipe: every lever tried", "",
             "Verdicts against each section's baseline: better / worse when the 95% intervals "
             "are apart, same when they overlap. Rows marked * add a loss the paper does not "
             "have. The paired column is the row's FID minus the baseline's repeat by repeat "
             "(the rows of one scoring run share their draws), with its 95% interval; '-' where "
             "the result keeps no per-repeat values or the rows were scored apart.", ""]
    for sec in found:
        lines += [f"## {sec['name']}", "", f"`{sec['source']}`: {sec['context']}; baseline "
                  f"`{sec['baseline']}`.", "",
                  "| row | " + " | ".join(METRICS) + " | FID vs baseline | R@3 vs baseline | "
                  "FID - baseline, paired |",
                  "|---" * (len(METRICS) + 4) + "|"]
        base = sec["rows"].get(sec["baseline"])
        for row, metrics in sec["rows"].items():
            cells = [f"{metrics[m][0]:.3f} ± {metrics[m][1]:.3f}" if m in metrics else "-"
                     for m in METRICS]
            judged = (["baseline"] * 2 if row == sec["baseline"] else ["reference"] * 2
                      if row in REFERENCE_ROWS or "reconstruction" in row else [
                          verdict(metrics, base, m) if base and m in metrics and m in base
                          else "-" for m in ("FID", "R@3")])
            star = "*" if row in sec["departs"] else ""
            reference = row in REFERENCE_ROWS or "reconstruction" in row
            paired = None if reference else sec.get("paired_fid", {}).get(row)
            paired_cell = f"{paired[0]:+.3f} ± {paired[1]:.3f}" if paired else "-"
            lines.append(f"| {row}{star} | " + " | ".join(cells) + " | " + " | ".join(judged)
                         + f" | {paired_cell} |")
        lines.append("")
    for name in missing:
        lines.append(f"- not measured: `{name}` is not in bench/results")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    found = sections()
    expected = ("flow_recipe_800.json", "quality_cpu.json", "guidance.json", "solvers.json")
    missing = [n for n in expected if n not in {s["source"] for s in found}]
    write_result("flow_recipe", {"sections": found, "missing": missing})
    (RESULTS / "flow_recipe.md").write_text(markdown(found, missing))


if __name__ == "__main__":
    main(sys.argv[1:])
