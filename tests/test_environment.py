"""The conda environment and the pip project declare the same dependencies, and every
declared runtime dependency is one the code uses."""

from __future__ import annotations

import ast
import re
import sys
from importlib.metadata import packages_distributions
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]
# Declared for what they run, not for an import: why each is needed.
RUN_NOT_IMPORTED = {
    "jupyterlab": "the notebook server (make lab, the browser tests)",
    "ipykernel": "the kernel the notebooks and papermill run on",
    "imageio-ffmpeg": "the ffmpeg binary imageio writes MP4s with",
}


def _requirements(lines) -> dict[str, str]:
    out = {}
    for line in lines:
        match = re.fullmatch(r"([A-Za-z0-9_.\-]+)\s*(.*)", line.strip())
        if match:
            out[match.group(1).lower()] = match.group(2).replace(" ", "")
    return out


def test_environment_yml_matches_pyproject():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = _requirements(project["dependencies"] + project["optional-dependencies"]["dev"])
    pip_lines = []
    in_pip = False
    for line in (ROOT / "environment.yml").read_text().splitlines():
        if line.strip() == "- pip:":
            in_pip = True
            continue
        if in_pip and line.strip().startswith("- ") and not line.strip().startswith("- -e"):
            pip_lines.append(line.strip()[2:])
    conda = _requirements(pip_lines)
    assert conda == declared, (
        f"environment.yml and pyproject.toml differ: only in pyproject "
        f"{sorted(set(declared.items()) - set(conda.items()))}, only in environment.yml "
        f"{sorted(set(conda.items()) - set(declared.items()))}"
    )
    assert all(spec.startswith(">=") for spec in declared.values()), "pin lower bounds"


def _normalised(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _imported_distributions() -> set[str]:
    """Distributions of every non-stdlib top-level module mogeflow and data_prep import."""
    modules = set()
    for package in ("mogeflow", "data_prep"):
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    modules |= {alias.name.split(".")[0] for alias in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    modules.add(node.module.split(".")[0])
    providers = packages_distributions()
    return {_normalised(dist) for module in modules - set(sys.stdlib_module_names)
            for dist in providers.get(module, [])}


def test_every_runtime_dependency_is_used():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {_normalised(name) for name in _requirements(project["dependencies"])}
    unused = declared - _imported_distributions() - set(RUN_NOT_IMPORTED)
    assert not unused, f"declared in pyproject.toml but never imported: {sorted(unused)}"
