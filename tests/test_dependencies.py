"""Dependencies point one way: `data_prep` imports `mogeflow`, never the reverse."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "mogeflow"
IMPORTERS = {"import_module", "__import__"}


def _data_prep_imports(source: str) -> list[str]:
    """Every import of data_prep in `source`: statements, and import_module/__import__ calls
    with a literal name (the hidden route)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        names = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names = [node.module or ""]
        elif isinstance(node, ast.Call):
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if called in IMPORTERS and node.args and isinstance(node.args[0], ast.Constant):
                names = [str(node.args[0].value)]
        found += [f"line {node.lineno}: {name}" for name in names
                  if name == "data_prep" or name.startswith("data_prep.")]
    return found


def test_the_check_sees_every_import_form():
    source = ("import data_prep.builtin\nfrom data_prep import mocap\n"
              "import importlib\nimportlib.import_module('data_prep.builtin')\n"
              "__import__('data_prep')\nfrom mogeflow.data import load_dataset\n"
              "'''data_prep.builtin writes the folder'''\n")
    assert _data_prep_imports(source) == [
        "line 1: data_prep.builtin", "line 2: data_prep",
        "line 4: data_prep.builtin", "line 5: data_prep"]


def test_mogeflow_never_imports_data_prep():
    offenders = {str(path.relative_to(PACKAGE.parent)): found
                 for path in sorted(PACKAGE.rglob("*.py"))
                 if (found := _data_prep_imports(path.read_text()))}
    assert not offenders, f"mogeflow imports data_prep (data_prep must register with " \
                          f"mogeflow instead): {offenders}"
