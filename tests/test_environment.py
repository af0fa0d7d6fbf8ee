"""The conda environment and the pip project declare the same dependencies."""

from __future__ import annotations

import re
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]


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
