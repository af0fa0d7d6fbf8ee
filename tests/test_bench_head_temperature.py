"""bench/head_temperature.py: FID paired against T = 1 repeat by repeat, and its table."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.head_temperature import markdown, paired_fid  # noqa: E402


def test_fid_is_paired_against_t1_repeat_by_repeat():
    per_repeat = {"T1": {"FID": [0.36, 0.39, 0.37, 0.41]},
                  "T0.7": {"FID": [0.35, 0.37, 0.37, 0.38]}}
    d = np.array([-0.01, -0.02, 0.0, -0.03])
    paired = paired_fid(per_repeat)
    assert list(paired) == ["T0.7"]
    assert paired["T0.7"][0] == pytest.approx(d.mean())
    assert paired["T0.7"][1] == pytest.approx(1.96 * d.std(ddof=1) / 2)
    # the pairing is tighter than the rows' own spread (0.022 for T1's FID alone)
    assert paired["T0.7"][1] < 1.96 * np.std(per_repeat["T1"]["FID"], ddof=1) / 2


def test_the_table_marks_the_baseline_and_pairs_the_others():
    result = {"repeats": 4, "steps": 10, "solver": "euler", "guidance": 2.0, "prior": "builtin",
              "tokenizer": "1736aa45ed24", "evaluator": "5a3ffc50e256",
              "rows": {"T1": {"head_temperature": 1.0, "metrics": {"FID": [0.3825, 0.0181]}},
                       "T0.7": {"head_temperature": 0.7, "metrics": {"FID": [0.3675, 0.0140]}}},
              "paired_fid": {"T0.7": [-0.015, 0.0184]}}
    lines = markdown(result).splitlines()
    assert lines[0].startswith("# Codebook-head temperature at sampling (4 repeats")
    t1 = next(line for line in lines if line.startswith("| T1 |"))
    t07 = next(line for line in lines if line.startswith("| T0.7 |"))
    assert t1.endswith("| baseline |") and "0.383 ± 0.018" in t1
    assert t07.endswith("| -0.015 ± 0.018 |") and "| 0.7 |" in t07
