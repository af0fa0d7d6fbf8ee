"""The notebook chain: run the papermill-parameterised notebooks in order, under one run folder.

    00_data -> 01_tokenizer_freezing -> 02_geometry_diagnostics -> 03_flow_training ->
    04_sampling -> 05_skeleton_visualization -> 06_evaluation -> 07_ablations -> 08_editing

A preset fixes the parameters of every notebook at once. Each notebook writes into
`RUN/NN_name/` and receives the folders of earlier notebooks as parameters. A notebook whose
parameters, source and upstream results are unchanged since its last successful run is
reused, not rerun. Executed notebooks are kept beside their outputs; `RUN/report.md` (plus
`report.html`, `mogeflow.run_report`) opens with a one-screen summary above every table and
figure. The console shows one line per notebook and each warning once (`mogeflow.chain_console`).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mogeflow.chain_console import KERNEL_LOGS, ChainConsole, logged_kernel_manager
from mogeflow.fingerprint import fingerprint_bytes, fingerprint_json
from mogeflow.run_report import write_report

REPO = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = REPO / "notebooks"
NOTEBOOKS = (
    "00_data",
    "01_tokenizer_freezing",
    "02_geometry_diagnostics",
    "03_flow_training",
    "04_sampling",
    "05_skeleton_visualization",
    "06_evaluation",
    "07_ablations",
    "08_editing",
)
STAMP = ".chain_stamp.json"


@dataclass(frozen=True)
class Preset:
    """Everything that sizes one run of the chain."""

    name: str
    dataset_size: str
    tokenizer_preset: str
    tokenizer_steps: int
    flow_preset: str
    flow_steps: int
    evaluator_steps: int
    repeats: int
    n_perm: int
    sample_steps: int
    guidance: float
    n_min: int
    n_replacements: int
    mm_prompts: int
    ablation_preset: str
    ablation_results: str | None = None
    # a pretrained name whose evaluator scores the corpus it was trained on (06_evaluation then
    # trains none, and its rows compare with bench/results'); any other corpus trains its own
    evaluator: str | None = None
    # likewise a pretrained name whose tokenizer 01_tokenizer_freezing takes instead of
    # training `tokenizer_steps` of its own, on the corpus it was trained on
    pretrained_tokenizer: str | None = None
    eval_steps: int = 10
    prompts: tuple[str, ...] = (
        "a person walks forward and waves the right hand",
        "a person jumps in place two times",
        "a person turns left",
    )
    seed: int = 0
    notebooks: tuple[str, ...] = NOTEBOOKS


PRESETS: dict[str, Preset] = {
    # CI: every notebook once, minimal sizes; checks plumbing, not quality.
    "tiny": Preset("tiny", dataset_size="tiny", tokenizer_preset="tiny", tokenizer_steps=30,
                   flow_preset="tiny", flow_steps=30, evaluator_steps=60, repeats=2, n_perm=20,
                   sample_steps=4, guidance=2.5, n_min=3, n_replacements=20, mm_prompts=2,
                   ablation_preset="tiny", eval_steps=4, evaluator="builtin",
                   pretrained_tokenizer="builtin"),
    # `make demo`: the whole method on the small built-in corpus within 20 minutes on 2 idle
    # cores, .venv included. The prior's steps set both its quality and the run time (fresh
    # clones, lr 1e-3, a 1000-step tokenizer): 800 steps R@3 0.773 / FID 2.47 in 9 min 3 s;
    # 1600 steps 0.897 / 1.23 in 15 min 58 s; 2000 steps 0.952 / 0.710 in 20 min 42 s. With
    # the shipped tokenizer and evaluator (no training in 01 and 06; other corpora train
    # their own) and the cpu preset's lr 2e-3, 1600 steps: R@3 0.968 / FID 0.682 (its floor
    # 0.174) in 16 min 35 s and 17 min 10 s (bench/demo_run.py). With the cpu preset's clip
    # positions (2026-12-24): R@3 0.981 / FID 0.375 in 9 min 40 s on a faster 2-core machine.
    # Guidance 2: with the cpu recipe at 800 steps FID 2.66 at s = 2 against 4.34 at s = 4
    # (flow_recipe_800.md).
    "demo": Preset("demo", dataset_size="small", tokenizer_preset="cpu", tokenizer_steps=1000,
                   flow_preset="cpu", flow_steps=1600, evaluator_steps=800, repeats=3,
                   n_perm=200, sample_steps=25, guidance=2.0, n_min=20, n_replacements=100,
                   mm_prompts=4, ablation_preset="tiny",
                   ablation_results="bench/results/quality_cpu.json", evaluator="builtin",
                   pretrained_tokenizer="builtin"),
    # Benchmark-quality numbers on CPU (hours).
    "bench": Preset("bench", dataset_size="small", tokenizer_preset="cpu", tokenizer_steps=6000,
                    flow_preset="cpu", flow_steps=8000, evaluator_steps=4000, repeats=20,
                    n_perm=1000, sample_steps=50, guidance=4.0, n_min=20, n_replacements=400,
                    mm_prompts=96, ablation_preset="cpu", eval_steps=50),
    # The paper's sizes; for GPUs and a full HumanML3D-layout folder, never run in CI.
    "paper": Preset("paper", dataset_size="full", tokenizer_preset="paper",
                    tokenizer_steps=300_000, flow_preset="L", flow_steps=500_000,
                    evaluator_steps=100_000, repeats=20, n_perm=1000, sample_steps=96,
                    guidance=6.0, n_min=20, n_replacements=1000, mm_prompts=96,
                    ablation_preset="cpu", eval_steps=96),
}


def get_preset(name: str) -> Preset:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]


def notebook_parameters(preset: Preset, run_dir: Path, dataset: str = "builtin"
                        ) -> dict[str, dict]:
    """The papermill parameters of every notebook for `preset`, wired through `run_dir`."""
    out = {name: str(run_dir / name) for name in NOTEBOOKS}
    tokenizer_dir = str(Path(out["01_tokenizer_freezing"]) / "tokenizer")
    prior_dir = str(Path(out["03_flow_training"]) / "prior")
    common = {"dataset": dataset, "size": preset.dataset_size, "seed": preset.seed}
    return {
        "00_data": {**common, "out_dir": out["00_data"]},
        "01_tokenizer_freezing": {**common, "preset": preset.tokenizer_preset, "kind": "partvq",
                                  "steps": preset.tokenizer_steps,
                                  "pretrained": preset.pretrained_tokenizer,
                                  "out_dir": out["01_tokenizer_freezing"]},
        "02_geometry_diagnostics": {**common, "tokenizer_dir": tokenizer_dir, "split": "test",
                                    "n_min": preset.n_min, "n_perm": preset.n_perm,
                                    "n_boot": preset.n_perm,
                                    "n_replacements": preset.n_replacements,
                                    "out_dir": out["02_geometry_diagnostics"]},
        "03_flow_training": {**common, "tokenizer_dir": tokenizer_dir,
                             "preset": preset.flow_preset, "steps": preset.flow_steps,
                             "out_dir": out["03_flow_training"]},
        "04_sampling": {"prior_dir": prior_dir, "prompts": list(preset.prompts),
                        "steps": preset.sample_steps, "guidance": preset.guidance,
                        "solver": "euler", "terminal": "nearest", "seed": preset.seed,
                        "out_dir": out["04_sampling"]},
        "05_skeleton_visualization": {**common, "prior_dir": prior_dir,
                                      "tokenizer_dir": tokenizer_dir,
                                      "prompts": list(preset.prompts[:2]),
                                      "steps": preset.sample_steps, "guidance": preset.guidance,
                                      "out_dir": out["05_skeleton_visualization"],
                                      "interactive": False},
        "06_evaluation": {**common, "prior_dir": prior_dir, "tokenizer_dir": tokenizer_dir,
                          "repeats": preset.repeats, "evaluator_name": preset.evaluator,
                          "evaluator_steps": preset.evaluator_steps,
                          "steps": preset.eval_steps, "guidance": preset.guidance,
                          "mm_prompts": preset.mm_prompts, "out_dir": out["06_evaluation"]},
        "07_ablations": _ablation_parameters(preset, common, tokenizer_dir,
                                             out["07_ablations"], out["06_evaluation"]),
        "08_editing": {**common, "prior_dir": prior_dir, "steps": preset.sample_steps,
                       "guidance": preset.guidance, "out_dir": out["08_editing"]},
    }


def _ablation_parameters(preset: Preset, common: dict, tokenizer_dir: str, out_dir: str,
                         evaluation_dir: str) -> dict:
    """07 shows committed benchmark results when the preset names them and they exist, with
    this run's own rows from 06 (`evaluation_dir`) where they compare; otherwise it runs the
    comparison at `ablation_preset` scale, reusing this run's PartVQ when the comparison uses
    the same corpus."""
    from mogeflow.baselines.comparison import get_preset as comparison_preset

    params = {**common, "preset": preset.ablation_preset, "results_path": None,
              "evaluation_dir": None, "tokenizer_dir": None, "out_dir": out_dir}
    results = REPO / preset.ablation_results if preset.ablation_results else None
    if results is not None and results.exists():
        params.update(results_path=str(results), evaluation_dir=evaluation_dir)
        return params
    params["size"] = comparison_preset(preset.ablation_preset).size
    if params["size"] == preset.dataset_size:
        params["tokenizer_dir"] = tokenizer_dir
    return params


@dataclass
class NotebookRun:
    name: str
    status: str  # "ran", "reused", "failed", "skipped"
    seconds: float
    executed: str
    error: str | None = None


@dataclass
class ChainResult:
    preset: str
    run_dir: str
    notebooks: list[NotebookRun] = field(default_factory=list)
    report: str | None = None

    @property
    def ok(self) -> bool:
        return all(n.status in ("ran", "reused", "skipped") for n in self.notebooks)


class NotebookFailed(RuntimeError):
    """A cell of a chained notebook raised; the message names notebook, cell and error."""


def _artifact_formats() -> dict[str, str | int]:
    """The on-disk formats the chain writes: a run folder written in older formats is rerun,
    not reused (its artifacts would be refused downstream)."""
    from mogeflow.baselines.masked import MASKED_FORMAT
    from mogeflow.data.clip_table import CACHE_FORMAT
    from mogeflow.eval.evaluator import EVALUATOR_FORMAT, INPUT_HANDLING
    from mogeflow.flow.prior import PRIOR_FORMAT
    from mogeflow.pipeline import PIPELINE_FORMAT
    from mogeflow.tokenizer.frozen import CODES_FORMAT, TOKENIZER_FORMAT

    return {"masked": MASKED_FORMAT, "clips": CACHE_FORMAT, "evaluator": EVALUATOR_FORMAT,
            "evaluator_inputs": INPUT_HANDLING, "prior": PRIOR_FORMAT,
            "pipeline": PIPELINE_FORMAT, "codes": CODES_FORMAT, "tokenizer": TOKENIZER_FORMAT}


def _stamp(notebook: Path, params: dict, upstream: list[str]) -> str:
    source = notebook.read_bytes()
    return fingerprint_json({"source": fingerprint_bytes(source), "params": params,
                             "upstream": upstream, "formats": _artifact_formats()})


def _failure_message(name: str, exc: Exception) -> str:
    cell = getattr(exc, "exec_count", None)
    index = getattr(exc, "cell_index", None)
    ename, evalue = getattr(exc, "ename", type(exc).__name__), getattr(exc, "evalue", str(exc))
    where = f"cell {index}" if index is not None else "a cell"
    if cell is not None:
        where += f" (execution count {cell})"
    return f"notebook {name} failed in {where}: {ename}: {evalue}"


def _kernel_options(kernel_log: Path) -> dict:
    """Kernel-manager settings for papermill.

    - CurveZMQ transport encryption where pyzmq has it (the kernelspec of ipykernel >= 7
      declares support): an unencrypted TCP kernel logs "Kernel is running over TCP without
      encryption" at every start, once per notebook; encrypting removes the cause.
    - The kernel process's own stderr (its start-up and shutdown log, C libraries writing to
      fd 2; not the cells' output, which the executed notebook keeps) goes to `kernel_log`
      instead of the terminal, and the console shows each of its lines once.
    """
    import zmq
    from traitlets.config import Config

    options = {"kernel_manager_class": logged_kernel_manager(kernel_log)}
    if zmq.has("curve"):
        options["config"] = Config({"KernelManager": {"transport_encryption": "auto"}})
    return options


def run_chain(
    preset: str | Preset = "tiny",
    run_dir: str | Path = "runs/tiny",
    *,
    start_from: str | None = None,
    only: list[str] | None = None,
    dataset: str = "builtin",
    progress: bool = True,
    log: Callable[[str], None] = print,
    notebook_dir: str | Path = NOTEBOOK_DIR,
) -> ChainResult:
    """Run the chain in this process with the papermill API; stop at the first failure.

    Args:
        preset: a preset name or Preset.
        run_dir: folder for every notebook's outputs, executed notebooks and the report.
        start_from: rerun from this notebook on (earlier ones are reused when up to date).
        only: run just these notebooks (their inputs must already exist in run_dir).
        dataset: "builtin" or the path of a HumanML3D/KIT-layout folder.
        progress: while a notebook runs, a per-cell bar on a terminal's stderr (it vanishes
            into the notebook's line when done; nothing when stderr is not a terminal).
        log: receives each console line: one per notebook (name, status, seconds), then
            the warnings its kernel raised that this run has not shown yet.
        notebook_dir: where the chain's notebooks live (the repo's notebooks/ by default).
    Raises:
        NotebookFailed: naming the notebook, the cell and the error; the executed notebook
        with the traceback is kept in run_dir.
    """
    import papermill

    preset = get_preset(preset) if isinstance(preset, str) else preset
    run_dir = Path(run_dir).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    notebook_dir = Path(notebook_dir)
    missing = [n for n in preset.notebooks if not (notebook_dir / f"{n}.ipynb").exists()]
    if missing:
        raise FileNotFoundError(f"notebooks missing from {notebook_dir}: {missing}")
    names = list(preset.notebooks)
    for unknown in [n for n in (only or []) + ([start_from] if start_from else [])
                    if n not in NOTEBOOKS]:
        raise ValueError(f"unknown notebook {unknown!r}; the chain is {list(NOTEBOOKS)}")
    params = notebook_parameters(preset, run_dir, dataset)
    forced = set(names[names.index(start_from):]) if start_from in names else set()
    result = ChainResult(preset=preset.name, run_dir=str(run_dir))
    console = ChainConsole(run_dir, len(names), log)
    log(f"mogeflow run: preset {preset.name}, {len(names)} notebooks, run folder {run_dir}")
    upstream: list[str] = []
    os.environ.setdefault("MPLBACKEND", "Agg")
    for i, name in enumerate(names, 1):
        out_dir = Path(params[name]["out_dir"])
        executed = out_dir / f"{name}.ipynb"
        stamp = _stamp(notebook_dir / f"{name}.ipynb", params[name], upstream)
        stamp_file = out_dir / STAMP
        upstream.append(stamp)
        if only is not None and name not in only:
            result.notebooks.append(NotebookRun(name, "skipped", 0.0, str(executed)))
            continue
        if (name not in forced and stamp_file.exists() and executed.exists()
                and json.loads(stamp_file.read_text()).get("stamp") == stamp):
            console.notebook_done(i, name, "reused", 0.0, note="up to date")
            result.notebooks.append(NotebookRun(name, "reused", 0.0, str(executed)))
            continue
        declared = papermill.inspect_notebook(str(notebook_dir / f"{name}.ipynb"))
        unknown = sorted(set(params[name]) - set(declared))
        if unknown:
            raise ValueError(f"the chain passes {unknown} to {name}, whose parameters cell "
                             f"declares only {sorted(declared)}")
        out_dir.mkdir(parents=True, exist_ok=True)
        stamp_file.unlink(missing_ok=True)
        kernel_log = run_dir / KERNEL_LOGS / f"{name}.log"
        kernel_log.parent.mkdir(exist_ok=True)
        kernel_log.unlink(missing_ok=True)
        start = time.perf_counter()
        try:
            papermill.execute_notebook(
                str(notebook_dir / f"{name}.ipynb"), str(executed), parameters=params[name],
                kernel_name="python3", log_output=False, cwd=str(NOTEBOOK_DIR.parent),
                progress_bar={"desc": f"[{i}/{len(names)}] {name}", "leave": False,
                              "disable": None if progress else True},
                **_kernel_options(kernel_log))
        except Exception as exc:  # papermill wraps the cell's error; re-raise it named
            seconds = time.perf_counter() - start
            message = _failure_message(name, exc)
            result.notebooks.append(NotebookRun(name, "failed", seconds, str(executed),
                                                message))
            console.notebook_done(i, name, "failed", seconds, executed, kernel_log)
            console.close()
            write_report(result)
            raise NotebookFailed(f"{message}\nexecuted notebook: {executed}") from exc
        seconds = time.perf_counter() - start
        stamp_file.write_text(json.dumps({"stamp": stamp, "seconds": seconds}))
        console.notebook_done(i, name, "ran", seconds, executed, kernel_log)
        result.notebooks.append(NotebookRun(name, "ran", seconds, str(executed)))
    console.close()
    result.report = str(write_report(result))
    (run_dir / "chain.json").write_text(json.dumps(asdict(result), indent=2))
    return result
