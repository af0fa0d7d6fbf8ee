"""MoGeFlow against the categorical prior over independent trainings of the headline pair, and
how many trainings it would take to resolve the margin the paper itself reports.

    python bench/training_spread.py [--steps 6000]

Reads the committed results of the headline pair (the cpu preset with clip positions, the
shipped PartVQ, the shipped evaluator, the headline's draws) trained `--steps` optimiser steps
(3000, the comparison's budget, by default): `flow_recipe_<steps>_clip_position` (seed 0; at
3000 steps trained on the machine before, beside `quality_cpu`, seed 0 here) and every
`flow_recipe_<steps>_clip_position_seed<N>` (`python bench/flow_recipe.py --steps <steps> ...
--levers clip_position --masked-levers clip_position --tag clip_position --seed N`). Within
one result the two priors share their draws, so MoGeFlow - categorical is paired repeat by
repeat; across results each training gives one paired mean, and the spread of those means is
what a retraining moves. The t interval over trainings is the comparison's honest interval; it
is also given as a share of the categorical prior's mean FID, the bound on how far ahead or
behind MoGeFlow can be.

The paper's own comparison (Table "Key ablations", HumanML3D validation, best FID over
checkpoints): MoGeFlow-S 0.081 at 173M parameters against Discrete Diffusion 0.083 at 121M,
2.4% lower. Trainings needed to resolve a gap of that relative size here, at a two-sided 5%
test with 80% power: n = ((z_0.975 + z_0.8) s / delta)^2 with s the spread of the per-training
differences and delta 2.4% of the categorical prior's mean FID. R@3 is set beside real
motion's, here and in the paper's main HumanML3D table (real 0.797, MoGeFlow 0.873). Results:
bench/results/training_spread.{json,md} (training_spread_<steps> for another step count).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import RESULTS, write_result  # noqa: E402
from bench.recipe_table import (  # noqa: E402
    SEED_ROWS,
    headline_result,
    headline_retrainings,
    paired_fid,
    test_table,
)

# Table "Key ablations" of the paper: (parameters, best R@3, best FID)
PAPER = {"MoGeFlow-S": (173e6, 0.860, 0.081), "Discrete Diffusion": (121e6, 0.826, 0.083)}
# the paper's main HumanML3D table, test split: R@3 of real motion and of two generators
PAPER_R3 = {"real motion": 0.797, "MoGeFlow": 0.873, "MoMask": 0.807}


def trainings(steps: int = 3000) -> list[dict]:
    """One entry per independent training of the headline pair at `steps` found in
    bench/results."""
    seed0 = (("quality_cpu", 0, "here", ("MoGeFlow nearest", "categorical prior")),
             (headline_result(steps, 0), 0, "the machine before", SEED_ROWS))
    found = list(seed0) if steps == 3000 else [(seed0[1][0], 0, "here", SEED_ROWS)]
    found += [(headline_result(steps, seed), seed, "here", SEED_ROWS)
              for seed in headline_retrainings(steps)]
    out = []
    for name, seed, machine, (flow, categorical) in found:
        path = RESULTS / f"{name}.json"
        if not path.is_file():
            continue
        record = json.loads(path.read_text())
        table = test_table(record)
        out.append({"result": name, "seed": seed, "machine": machine,
                    "repeat_seeds": table["protocol"]["repeat_seeds"],
                    "real": table["per_repeat"]["real motion"],
                    "MoGeFlow": table["per_repeat"][flow],
                    "categorical": table["per_repeat"][categorical]})
    return out


def summarize(runs: list[dict]) -> dict:
    """Per-training paired differences, their spread over trainings, and the trainings needed
    to resolve the paper's relative FID margin."""
    import numpy as np
    from scipy import stats

    if len(runs) < 2:
        raise SystemExit(f"{len(runs)} training(s) of the headline pair found in {RESULTS}; the "
                         "spread over trainings needs at least 2 (train more with "
                         "bench/flow_recipe.py --seed N)")
    if len({tuple(r["repeat_seeds"]) for r in runs}) != 1:
        raise SystemExit("the results drew different samples; they do not compare")
    rows = []
    for r in runs:
        m, c = (np.asarray(r[k]["FID"]) for k in ("MoGeFlow", "categorical"))
        rows.append({"result": r["result"], "seed": r["seed"], "machine": r["machine"],
                     "MoGeFlow_FID": float(m.mean()), "categorical_FID": float(c.mean()),
                     "MoGeFlow_R@3": float(np.mean(r["MoGeFlow"]["R@3"])),
                     "categorical_R@3": float(np.mean(r["categorical"]["R@3"])),
                     "real_R@3": float(np.mean(r["real"]["R@3"])),
                     "paired": paired_fid({k: r[k] for k in ("MoGeFlow", "categorical")},
                                          "categorical")["MoGeFlow"],
                     "MoGeFlow_lower_in": int((m < c).sum()), "repeats": len(m)})

    def over(values):
        v = np.asarray(values)
        half = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v)))
        return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)), "half_width": half}

    diffs = [r["paired"][0] for r in rows]
    spread = over(diffs)
    # few trainings estimate the spread itself poorly: its chi-square 95% interval says how much
    df = len(diffs) - 1
    spread["sd_interval"] = [float(spread["sd"] * np.sqrt(df / stats.chi2.ppf(q, df)))
                             for q in (0.975, 0.025)]
    paper_gap = 1 - PAPER["MoGeFlow-S"][2] / PAPER["Discrete Diffusion"][2]
    categorical = over([r["categorical_FID"] for r in rows])
    delta = paper_gap * categorical["mean"]
    z = stats.norm.ppf(0.975) + stats.norm.ppf(0.8)
    low, high = spread["mean"] - spread["half_width"], spread["mean"] + spread["half_width"]
    relative = {"mean": spread["mean"] / categorical["mean"],
                "low": low / categorical["mean"], "high": high / categorical["mean"]}
    return {"trainings": rows, "MoGeFlow_minus_categorical": spread,
            "relative_to_categorical": relative,
            "MoGeFlow_FID": over([r["MoGeFlow_FID"] for r in rows]),
            "categorical_FID": categorical,
            "R@3_difference": over([r["MoGeFlow_R@3"] - r["categorical_R@3"] for r in rows]),
            "R@3_above_real": over([r["MoGeFlow_R@3"] - r["real_R@3"] for r in rows]),
            "paper_R@3": PAPER_R3,
            "paper": {k: {"parameters": v[0], "R@3": v[1], "FID": v[2]} for k, v in PAPER.items()},
            "paper_relative_gap": paper_gap, "paper_gap_here": delta,
            "trainings_needed": int(np.ceil((z * spread["sd"] / delta) ** 2))}


def markdown(s: dict, steps: int = 3000) -> str:
    a = s["MoGeFlow_minus_categorical"]
    lines = ["# MoGeFlow against the categorical prior over independent trainings "
             f"({steps} steps, "
             "the shipped PartVQ, the shipped evaluator, the headline's draws, guidance 2, "
             "10 repeats each)", "",
             "| result | seed | trained on | MoGeFlow FID | categorical FID | MoGeFlow - "
             "categorical, paired | MoGeFlow lower in | R@3 MoGeFlow / categorical |",
             "|---|---|---|---|---|---|---|---|"]
    for r in s["trainings"]:
        lines.append(f"| {r['result']} | {r['seed']} | {r['machine']} | {r['MoGeFlow_FID']:.3f} "
                     f"| {r['categorical_FID']:.3f} | {r['paired'][0]:+.3f} ± "
                     f"{r['paired'][1]:.3f} | {r['MoGeFlow_lower_in']}/{r['repeats']} | "
                     f"{r['MoGeFlow_R@3']:.3f} / {r['categorical_R@3']:.3f} |")
    m, c, r3, up = (s["MoGeFlow_FID"], s["categorical_FID"], s["R@3_difference"],
                    s["R@3_above_real"])
    pr3, rel = s["paper_R@3"], s["relative_to_categorical"]
    low, high = 100 * rel["low"], 100 * rel["high"]
    if low < 0 < high:
        bound = (f"at 95% these trainings rule out MoGeFlow being more than {-low:.1f}% ahead "
                 f"or more than {high:.1f}% behind.")
    else:
        side, near, far = ("behind", low, high) if low >= 0 else ("ahead of", -high, -low)
        bound = (f"at 95% these trainings put MoGeFlow {side} the categorical prior, by "
                 f"{near:.1f}% to {far:.1f}% of its FID.")
    n = len(s["trainings"])
    lines += ["", f"Over the {n} trainings (t intervals): MoGeFlow - categorical FID "
              f"{a['mean']:+.3f} ± {a['half_width']:.3f} (sd {a['sd']:.3f}); MoGeFlow FID "
              f"{m['mean']:.3f} (sd {m['sd']:.3f}), categorical {c['mean']:.3f} (sd "
              f"{c['sd']:.3f}); R@3 difference {r3['mean']:+.4f} ± {r3['half_width']:.4f}.", "",
              f"As a share of the categorical prior's FID the difference is "
              f"{100 * rel['mean']:+.1f}% ({100 * rel['low']:+.1f}% to "
              f"{100 * rel['high']:+.1f}%): " + bound, "",
              f"The paper's margin (MoGeFlow-S {s['paper']['MoGeFlow-S']['FID']} at 173M against "
              f"Discrete Diffusion {s['paper']['Discrete Diffusion']['FID']} at 121M, best FID "
              f"over checkpoints) is {100 * s['paper_relative_gap']:.1f}% of FID, "
              f"{s['paper_gap_here']:.4f} at this scale's FID: resolving it at a two-sided 5% "
              f"test with 80% power takes about {s['trainings_needed']} trainings of each prior "
              f"(the spread above, whose sd from {n} trainings lies between "
              f"{a['sd_interval'][0]:.3f} and {a['sd_interval'][1]:.3f} at 95%).", "",
              f"MoGeFlow's R@3 lies {up['mean']:+.3f} ± {up['half_width']:.3f} from real "
              f"motion's over the trainings; in the paper's HumanML3D table MoGeFlow's R@3 "
              f"{pr3['MoGeFlow']} lies {pr3['MoGeFlow'] - pr3['real motion']:+.3f} from real "
              f"motion's {pr3['real motion']} (MoMask's {pr3['MoMask']}: "
              f"{pr3['MoMask'] - pr3['real motion']:+.3f})."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000,
                        help="optimiser steps of the trainings to compare")
    args = parser.parse_args(argv if argv is not None else [])
    summary = {"steps": args.steps, **summarize(trainings(args.steps))}
    name = "training_spread" + ("" if args.steps == 3000 else f"_{args.steps}")
    write_result(name, summary)
    (RESULTS / f"{name}.md").write_text(markdown(summary, args.steps))
    print(markdown(summary, args.steps))


if __name__ == "__main__":
    main(sys.argv[1:])
