"""Dependencies point one way: `data_prep` imports `mogeflow`, never the reverse; the motion
layer does not reach up into viz."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import fixture_path

from mogeflow.motion import Motion
from mogeflow.viz.export import to_bvh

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


def test_motion_writes_bvh_without_the_viz_layer(tmp_path):
    """`Motion.to_bvh` is motion -> motion.bvh: no renderer stack is imported for it."""
    official = fixture_path("humanml3d_sample/new_joints/012314.npy")
    script = (
        "import sys\n"
        "import numpy as np\n"
        "from mogeflow.motion import Motion\n"
        "from mogeflow.motion.bvh import read_bvh\n"
        "from mogeflow.motion.smpl_bvh import bvh_to_humanml3d_order\n"
        f"joints = np.load({str(official)!r})[:12]\n"
        f"path = Motion(joints=joints).to_bvh({str(tmp_path / 'm.bvh')!r})\n"
        "assert np.abs(bvh_to_humanml3d_order(read_bvh(path)) - joints).max() < 1e-3\n"
        "print(sorted(m for m in sys.modules if m.startswith('mogeflow.viz')))\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(PACKAGE.parent)}, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_bvh_export_refuses_other_skeletons(tmp_path):
    kit = Motion(joints=np.zeros((4, 21, 3)), skeleton="kit")
    with pytest.raises(ValueError, match="needs the humanml3d .* uses 'kit'"):
        kit.to_bvh(tmp_path / "kit.bvh")
    with pytest.raises(ValueError, match="needs the humanml3d .* uses 'kit'"):
        to_bvh(kit, tmp_path / "kit.bvh")
    assert not (tmp_path / "kit.bvh").exists()
