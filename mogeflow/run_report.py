"""The run report of the notebook chain: a one-screen summary above a collapsible appendix.

`write_report(result)` writes RUN/report.md and RUN/report.html. The summary at the top is
derived only from what the notebooks write into the run folder:

- what ran: preset, dataset (00_data/data.json), each notebook's status and seconds, the total;
- the headline: MoGeFlow beside real motion and the PartVQ reconstruction (the tokenizer
  floor) in R@3, FID, attribute accuracy and smoothness ratios (06_evaluation/protocol.json,
  attributes.json);
- the geometry verdict in one sentence (02_geometry_diagnostics/geometry_SPLIT.json);
- the generated sample animations (05_skeleton_visualization);
- what did not reproduce: each claim the paper (and, for the demo preset, README) states,
  beside the value this run measured;
- what is missing: every artifact a stopped or failed run did not write, named, instead of a
  section that silently disappears.

Below it, one collapsed <details> block per notebook holds its raw tables and figures.
"""

from __future__ import annotations

import html
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from mogeflow.eval.attributes import saved_accuracy
from mogeflow.eval.protocol import Interval

DATA, TOKENIZER, GEOMETRY, EVALUATION, ABLATIONS, VISUALS = (
    "00_data", "01_tokenizer_freezing", "02_geometry_diagnostics", "06_evaluation",
    "07_ablations", "05_skeleton_visualization")
MOGEFLOW, REAL, RECONSTRUCTION = "MoGeFlow", "real motion", "tokenizer reconstruction"
HEADLINE_ROWS = ((MOGEFLOW, "MoGeFlow"), (REAL, "real motion"),
                 (RECONSTRUCTION, "PartVQ reconstruction (tokenizer floor)"))
# What the paper reports (HumanML3D, the paper's evaluator): Table 1, Table 3, Table 5.
PAPER = {"R@3": 0.835, "real R@3": 0.797, "rho": 0.821, "shuffled rho": -0.026,
         "S R@3": 0.860, "S FID": 0.081, "masked R@3": 0.826, "masked FID": 0.083,
         "RVQ R@3": 0.838, "RVQ FID": 0.169}
# README.md, "make demo's own protocol row": MoGeFlow under the demo preset (a test keeps
# these equal to the README's sentence).
README_DEMO = {"R@3": 0.981, "FID": 0.375, "attribute accuracy": 0.823}
WITHIN_HALF_WIDTHS = 2.0  # a README number reproduces within this many 95% half-widths
STAMP = ".chain_stamp.json"
APPENDIX_ROWS = 40  # values per JSON file in the appendix (the file has them all)
SAMPLE_HEIGHT = 260  # pixels: the animations side by side fit one screen's width


class Unavailable(Exception):
    """An artifact the summary needs is absent or unreadable; the message names it."""


@dataclass(frozen=True)
class Claim:
    """One stated result beside what this run measured.

    reproduced: True / False, or None when the run has no measurement of it.
    """

    claim: str
    stated: str
    measured: str
    reproduced: bool | None


@dataclass(frozen=True)
class Sample:
    """An animation of the run, `path` relative to the run folder."""

    path: str
    caption: str


@dataclass
class RunSummary:
    """The summary section of a run report (see the module docstring)."""

    preset: str
    dataset: str
    timings: list[tuple[str, str, float]]  # (notebook, status, seconds)
    headline: list[dict[str, str]]         # display row name -> column -> formatted cell
    geometry: str
    samples: list[Sample]
    claims: list[Claim]
    missing: list[str] = field(default_factory=list)

    def to_markdown(self) -> str:
        ran = sum(s for _, status, s in self.timings if status in ("ran", "failed"))
        lines = [f"# mogeflow run: preset `{self.preset}`", "", f"**Dataset:** {self.dataset}",
                 "", _timing_line(self.timings, ran), "", "## Headline", ""]
        if self.headline:
            cols = list(self.headline[0])
            lines += ["| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
            lines += ["| " + " | ".join(row[c] for c in cols) + " |" for row in self.headline]
            lines += ["", "R@3 and FID: mean ± 95% half-width over repeats; attribute accuracy "
                      "± binomial 95% half-width; yaw travel and jerk as multiples of real "
                      "motion's (1 = as smooth as real motion)."]
        else:
            lines.append("No headline numbers: see *Missing* below.")
        lines += ["", f"**Geometry:** {self.geometry}", "", "## Samples", ""]
        if self.samples:
            lines.append("<p>" + " ".join(_figure(s) for s in self.samples) + "</p>")
        else:
            lines.append("No sample animations: see *Missing* below.")
        failed = [c for c in self.claims if c.reproduced is False]
        held = [c for c in self.claims if c.reproduced]
        unmeasured = [c for c in self.claims if c.reproduced is None]
        lines += ["", "## Did not reproduce", ""]
        lines += [f"- {c.claim}: stated {c.stated}; measured {c.measured}" for c in failed] or [
            "Nothing that this run measured."]
        if held:
            lines += ["", "Reproduced: " + "; ".join(f"{c.claim} ({c.measured})" for c in held)
                      + "."]
        if unmeasured:
            lines += ["", "Not measured in this run: " + "; ".join(
                f"{c.claim} ({c.measured})" for c in unmeasured) + "."]
        if self.missing:
            lines += ["", "## Missing", ""] + [f"- {m}" for m in self.missing]
        return "\n".join(lines)


def _timing_line(timings: list[tuple[str, str, float]], ran: float) -> str:
    cells = [f"{name} {status} {seconds:.0f} s" if status != "skipped" else f"{name} skipped"
             for name, status, seconds in timings]
    reused = [s for _, status, s in timings if status == "reused"]
    note = f" ({len(reused)} reused, {sum(reused):.0f} s when they ran)" if reused else ""
    return (f"**Ran:** {len(timings)} notebooks, {ran:.0f} s ({ran / 60:.1f} min) in this "
            f"run{note}: " + ", ".join(cells) + ".")


def _figure(sample: Sample) -> str:
    src, caption = html.escape(sample.path), html.escape(sample.caption)
    if sample.path.endswith(".mp4"):
        media = f'<video src="{src}" height="{SAMPLE_HEIGHT}" controls loop muted></video>'
    else:
        media = f'<img src="{src}" height="{SAMPLE_HEIGHT}" alt="{caption}">'
    return (f'<span style="display:inline-block;vertical-align:top;margin:4px">{media}'
            f"<br><small>{caption}</small></span>")


def _read_json(run_dir: Path, relative: str) -> dict:
    path = run_dir / relative
    if not path.exists():
        raise Unavailable(f"{relative} is missing")
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise Unavailable(f"{relative} could not be read ({err})") from err


def notebook_parameters(run_dir: Path, name: str) -> dict:
    """The papermill parameters recorded in RUN/NAME/NAME.ipynb ({} when it is absent)."""
    executed = run_dir / name / f"{name}.ipynb"
    if not executed.exists():
        return {}
    try:
        return json.loads(executed.read_text())["metadata"]["papermill"]["parameters"]
    except (OSError, ValueError, KeyError) as err:
        raise Unavailable(f"{name}/{name}.ipynb has no readable papermill parameters "
                          f"({err})") from err


def _interval(summary: dict, row: str, metric: str) -> tuple[float, float]:
    cell = summary[row][metric]
    return float(cell["mean"]), float(cell["half_width"])


def _pm(mean: float, half_width: float, digits: int = 3) -> str:
    return f"{mean:.{digits}f} ± {half_width:.{digits}f}"


def attribute_interval(row: dict) -> tuple[float, float, int] | None:
    """(accuracy, binomial 95% half-width, checks) of one attributes.json row; None when the
    dataset has no attribute ground truth."""
    cell = saved_accuracy(row)
    return None if cell is None else (cell["mean"], cell["half_width"], cell["checks"])


def headline_rows(run_dir: Path) -> list[dict[str, str]]:
    """The headline table: one dict per row (MoGeFlow, real motion, PartVQ reconstruction)."""
    protocol = _read_json(run_dir, f"{EVALUATION}/protocol.json")["summary"]
    try:
        attributes = _read_json(run_dir, f"{EVALUATION}/attributes.json")
    except Unavailable:
        attributes = {}
    rows = []
    for key, label in HEADLINE_ROWS:
        if key not in protocol:
            rows.append({"row": f"{label} (no '{key}' row in protocol.json)", "R@3": "-",
                         "FID": "-", "attribute accuracy": "-", "yaw travel / real": "-",
                         "jerk / real": "-"})
            continue
        values = protocol[key]
        attribute = attribute_interval(attributes[key]) if key in attributes else None
        row = {"row": label, "R@3": _pm(*_interval(protocol, key, "R@3")),
               "FID": _pm(*_interval(protocol, key, "FID")),
               "attribute accuracy": (_pm(*attribute[:2]) + f" ({attribute[2]} checks)"
                                      if attribute else "-")}
        for metric, column in (("yaw_travel_ratio", "yaw travel / real"),
                               ("jerk_ratio", "jerk / real")):
            row[column] = (_pm(values[metric]["mean"], values[metric]["half_width"])
                           if metric in values else "1 (reference)" if key == REAL else "-")
        rows.append(row)
    if not any(key in protocol for key, _ in HEADLINE_ROWS):
        raise Unavailable(f"{EVALUATION}/protocol.json has none of the rows "
                          f"{[k for k, _ in HEADLINE_ROWS]}")
    return rows


def _geometry_record(run_dir: Path) -> tuple[str, dict]:
    split = notebook_parameters(run_dir, GEOMETRY).get("split", "test")
    relative = f"{GEOMETRY}/geometry_{split}.json"
    return relative, _read_json(run_dir, relative)


def _aligned_groups(record: dict) -> tuple[int, int]:
    """(groups whose rho's 95% CI lies above the shuffled control's 95% range, groups)."""
    rows = [r for r in record["alignment"]["rows"] if math.isfinite(r["rho"])]
    above = sum(r["rho_ci95"][0] > r["shuffled_rho_mean"] + 1.96 * r["shuffled_rho_std"]
                for r in rows)
    return above, len(rows)


def geometry_verdict(run_dir: Path) -> str:
    """One sentence: alignment against its shuffled and untrained controls, and replacement."""
    _, record = _geometry_record(run_dir)
    above, groups = _aligned_groups(record)
    monotone = record["replacement_monotone"]
    separated = [c.removesuffix("_change") for c, ok in monotone.items() if ok]
    holds = above == groups and len(separated) == len(monotone)
    verdict = "holds" if holds else "does not hold" if above == 0 else "holds only in part"
    sentence = (f"the codebook geometry {verdict}: code distances follow motion-prototype "
                f"distances with mean Spearman ρ {record['mean_rho']:.3f} against "
                f"{record['mean_shuffled_rho']:.3f} for shuffled codes ({above} of {groups} "
                f"groups above their shuffled range; paper {PAPER['rho']:.3f} against "
                f"{PAPER['shuffled rho']:.3f}), and near < middle < far replacements change "
                f"the decoded motion with separated intervals in {len(separated)} of "
                f"{len(monotone)} measures")
    sentence += f" ({', '.join(separated)})." if separated else "."
    untrained = record.get("untrained_mean_rho")
    if untrained is not None and untrained >= record["mean_rho"]:
        sentence += (f" An untrained tokenizer of the same architecture aligns as well "
                     f"(ρ {untrained:.3f}), so this alignment is not the training's doing.")
    elif untrained is not None:
        sentence += f" Untrained control: ρ {untrained:.3f}."
    return sentence[0].upper() + sentence[1:]


def _geometry_claims(run_dir: Path) -> list[Claim]:
    _, record = _geometry_record(run_dir)
    above, groups = _aligned_groups(record)
    monotone = record["replacement_monotone"]
    return [
        Claim("every group's code distances track motion-prototype distances",
              f"mean ρ {PAPER['rho']:.3f}, shuffled {PAPER['shuffled rho']:.3f}, all six "
              "groups (Table 3)",
              f"mean ρ {record['mean_rho']:.3f}, shuffled {record['mean_shuffled_rho']:.3f}, "
              f"{above} of {groups} groups above the shuffled range", above == groups),
        Claim("the geometry is decoder-causal (near < middle < far replacement)",
              "larger body, group and window change for farther codes (Table 4b)",
              f"separated intervals in {sum(monotone.values())} of {len(monotone)} measures",
              all(monotone.values())),
    ]


def _evaluation_claims(run_dir: Path, preset: str) -> list[Claim]:
    protocol = _read_json(run_dir, f"{EVALUATION}/protocol.json")["summary"]
    if MOGEFLOW not in protocol or REAL not in protocol:
        raise Unavailable(f"{EVALUATION}/protocol.json has no '{MOGEFLOW}' and "
                          f"'{REAL}' rows")
    r3, r3_hw = _interval(protocol, MOGEFLOW, "R@3")
    real, real_hw = _interval(protocol, REAL, "R@3")
    claims = [Claim("R@3 at or above real motion's",
                    f"{PAPER['R@3']:.3f} against real {PAPER['real R@3']:.3f} (Table 1)",
                    f"{_pm(r3, r3_hw)} against real {_pm(real, real_hw)}",
                    r3 + r3_hw >= real - real_hw)]
    if preset != "demo":
        return claims
    fid, fid_hw = _interval(protocol, MOGEFLOW, "FID")
    measured = {"R@3": (r3, r3_hw), "FID": (fid, fid_hw)}
    try:
        attributes = _read_json(run_dir, f"{EVALUATION}/attributes.json")
        attribute = attribute_interval(attributes.get(MOGEFLOW, {}))
    except Unavailable:
        attribute = None
    if attribute is not None:
        measured["attribute accuracy"] = attribute[:2]
    within = all(abs(measured[k][0] - v) <= WITHIN_HALF_WIDTHS * measured[k][1]
                 for k, v in README_DEMO.items() if k in measured)
    claims.append(Claim(
        "README's demo row",
        ", ".join(f"{k} {v}" for k, v in README_DEMO.items())
        + f" (to within {WITHIN_HALF_WIDTHS:g} half-widths)",
        ", ".join(f"{k} {_pm(*measured[k])}" for k in README_DEMO if k in measured),
        within if len(measured) == len(README_DEMO) else None))
    return claims


def _ablation_record(run_dir: Path) -> tuple[dict, str]:
    """quality.json of 07, or the committed benchmark it displayed, and where it came from."""
    committed = notebook_parameters(run_dir, ABLATIONS).get("results_path")
    if committed:
        path = Path(committed)
        if not path.exists():
            raise Unavailable(f"{ABLATIONS} showed {committed}, which no longer exists")
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise Unavailable(f"{committed} could not be read ({err})") from err
        return record, f"the committed benchmark {committed}, not this run"
    return _read_json(run_dir, f"{ABLATIONS}/quality.json"), "this run"


def _ablation_claims(run_dir: Path) -> list[Claim]:
    record, source = _ablation_record(run_dir)
    summary = record["splits"]["test"]["summary"]
    flow = "MoGeFlow nearest"
    claims = []
    for rival, label, paper in (("categorical prior", "the categorical (masked) prior", "masked"),
                                ("RVQ + flow", "the generic RVQ + flow", "RVQ")):
        claim = f"MoGeFlow beats {label} on R@3 and FID (95% intervals apart)"
        stated = (f"{PAPER['S R@3']:.3f} / {PAPER['S FID']:.3f} against "
                  f"{PAPER[f'{paper} R@3']:.3f} / {PAPER[f'{paper} FID']:.3f} (Table 5)")
        absent = [row for row in (flow, rival) if row not in summary]
        if absent:
            claims.append(Claim(claim, stated, f"no {absent} row in {source}", None))
            continue
        ours = {m: Interval(*_interval(summary, flow, m)) for m in ("R@3", "FID")}
        theirs = {m: Interval(*_interval(summary, rival, m)) for m in ("R@3", "FID")}
        claims.append(Claim(
            claim, stated,
            f"{ours['R@3']} / {ours['FID']} against {theirs['R@3']} / {theirs['FID']} "
            f"({source})",
            theirs["R@3"].below(ours["R@3"]) and ours["FID"].below(theirs["FID"])))
    return claims


def sample_animations(run_dir: Path) -> list[Sample]:
    """Notebook 05's generated and real animations that exist in the run folder."""
    params = notebook_parameters(run_dir, VISUALS)
    prompts = params.get("prompts") or []
    seeds = params.get("num_seeds", 3)
    candidates = [
        ("samples_0.gif", f"MoGeFlow, {seeds} seeds: “{prompts[0]}”" if prompts
         else "MoGeFlow samples"),
        ("generated.mp4", "MoGeFlow at the first test clip's length and caption"),
        ("real.gif", "real motion: the first test clip"),
    ]
    return [Sample(f"{VISUALS}/{file}", caption) for file, caption in candidates
            if (run_dir / VISUALS / file).exists()]


def _recorded_seconds(run_dir: Path, name: str) -> float:
    """Seconds a reused notebook took when it ran (recorded in its stamp)."""
    try:
        return float(json.loads((run_dir / name / STAMP).read_text()).get("seconds", 0.0))
    except (OSError, ValueError):
        return 0.0


def _dataset_line(run_dir: Path) -> str:
    """Name, size and splits from data.json, and where the lists of left-out clips are."""
    data = _read_json(run_dir, f"{DATA}/data.json")
    splits = data.get("splits", {})
    line = (f"{data['name']} ({data.get('source', '?')}), {data['clips']} clips, "
            f"{data['hours']:.2f} h, {data['captions']} captions; clips per split: "
            + ", ".join(f"{s} {v['clips']}" for s, v in splits.items()))
    skipped = sum(v.get("skipped_clips", 0) + v.get("skipped_samples", 0)
                  for v in splits.values())
    if skipped:
        line += f"; {skipped} clips or samples left out (every one in {DATA}/skipped.json)"
    windows = run_dir / TOKENIZER / "skipped_clips.json"
    if windows.exists():
        line += (f"; the tokenizer did not train on {len(json.loads(windows.read_text()))} "
                 f"clips shorter than its window ({TOKENIZER}/skipped_clips.json)")
    return line


def summarise_run(run_dir: str | Path, preset: str, notebooks: list) -> RunSummary:
    """The summary of a run folder.

    Args:
        run_dir: the chain's run folder.
        preset: the preset's name.
        notebooks: the chain's `NotebookRun`s (name, status, seconds, error), in order.
    Every section whose artifact is missing or unreadable says so in `missing` (with the
    notebook's status when it did not run or failed) instead of raising.
    """
    run_dir = Path(run_dir)
    status = {nb.name: nb.status for nb in notebooks}
    missing: list[str] = []

    def attempt(section: str, notebook: str, build, default):
        try:
            return build()
        except Unavailable as err:
            why = status.get(notebook, "not part of this run")
            state = f"; {notebook} {why}" if why != "ran" and why != "reused" else ""
            missing.append(f"{section}: {err}{state}")
            return default
        except (KeyError, TypeError, ValueError) as err:  # an artifact of another layout
            missing.append(f"{section}: {notebook}'s artifacts lack what the summary reads "
                           f"({type(err).__name__}: {err})")
            return default

    timings = [(nb.name, nb.status, nb.seconds if nb.status != "reused"
                else _recorded_seconds(run_dir, nb.name)) for nb in notebooks]
    for nb in notebooks:
        if nb.status == "failed":
            missing.append(f"{nb.name} failed: {nb.error}")
    dataset = attempt("dataset", DATA, lambda: _dataset_line(run_dir), "not recorded")
    headline = attempt("headline", EVALUATION, lambda: headline_rows(run_dir), [])
    geometry = attempt("geometry verdict", GEOMETRY, lambda: geometry_verdict(run_dir),
                       "not available (see Missing).")
    samples = attempt("samples", VISUALS, lambda: sample_animations(run_dir), [])
    if not samples and not any(m.startswith("samples") for m in missing):
        state = status.get(VISUALS, "not part of this run")
        missing.append(f"samples: no animation in {VISUALS}/ ({VISUALS} {state})")
    claims = []
    for section, notebook, build in (
            ("geometry claims", GEOMETRY, lambda: _geometry_claims(run_dir)),
            ("evaluation claims", EVALUATION, lambda: _evaluation_claims(run_dir, preset)),
            ("ablation claims", ABLATIONS, lambda: _ablation_claims(run_dir))):
        claims += attempt(section, notebook, build, [])
    return RunSummary(preset, dataset, timings, headline, geometry, samples, claims, missing)


def _json_rows(data, prefix: str = "") -> list[tuple[str, str]]:
    rows = []
    if isinstance(data, dict):
        for key, value in data.items():
            rows += _json_rows(value, f"{prefix}{key}.")
    elif isinstance(data, (int, float, str, bool)) or data is None:
        text = f"{data:.4g}" if isinstance(data, float) else str(data)
        rows.append((prefix.rstrip("."), text))
    return rows


def appendix(run_dir: Path, notebooks: list) -> list[str]:
    """Markdown lines: per notebook a collapsed <details> with its tables, JSON and figures."""
    lines = ["", "## Appendix: every table and figure, per notebook", ""]
    for nb in notebooks:
        out_dir = Path(nb.executed).parent
        if not out_dir.exists():
            continue
        rel = os.path.relpath(nb.executed, run_dir)
        lines += [f"<details><summary><b>{nb.name}</b> ({nb.status}; executed notebook "
                  f"{rel})</summary>", "", f"[{rel}]({rel})", ""]
        if nb.error:
            lines += [f"**Failed:** {nb.error}", ""]
        for table in sorted(out_dir.glob("*.md")):
            lines += [table.read_text().strip(), ""]
        for path in sorted(out_dir.glob("*.json")):
            rows = _json_rows(json.loads(path.read_text()))
            if rows and not path.name.startswith("."):
                shown = f" (the first {APPENDIX_ROWS} of {len(rows)} values)" \
                    if len(rows) > APPENDIX_ROWS else ""
                lines += [f"`{path.name}`{shown}", "", "| key | value |", "| --- | --- |"]
                lines += [f"| {k} | {v} |" for k, v in rows[:APPENDIX_ROWS]] + [""]
        for figure in sorted([*out_dir.glob("*.png"), *out_dir.glob("*.gif")]):
            rel = os.path.relpath(figure, run_dir)
            lines += [f"![{figure.stem}]({rel})", ""]
        lines += ["</details>", ""]
    return lines


def write_report(result) -> Path:
    """Write RUN/report.md (and report.html): the summary, then the collapsed appendix.

    `result` is the chain's `ChainResult` (preset, run_dir, notebooks).
    """
    run_dir = Path(result.run_dir)
    summary = summarise_run(run_dir, result.preset, result.notebooks)
    report = run_dir / "report.md"
    report.write_text(summary.to_markdown() + "\n" +
                      "\n".join(appendix(run_dir, result.notebooks)) + "\n")
    try:
        from markdown_it import MarkdownIt

        body = MarkdownIt("commonmark").enable("table").render(report.read_text())
        (run_dir / "report.html").write_text(
            "<!doctype html><meta charset='utf-8'><title>mogeflow run</title>"
            "<style>body{font-family:sans-serif;max-width:72em;margin:auto}"
            "img{max-width:100%}td,th{border:1px solid #ccc;padding:2px 6px}"
            "details{margin:0.5em 0}</style>" + body)
    except ImportError:
        pass
    return report
