"""bench/training_steps.py refuses bad arguments before it loads or trains anything."""

import re
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.training_steps import main  # noqa: E402


@pytest.mark.parametrize("argv, message", [
    (["--steps", "1500", "0"], "--steps must be positive, got [1500, 0]"),
    (["--only", "MoGeFlow"], "--only trains one prior and needs --train-only"),
])
def test_bad_arguments_stop_before_any_work(argv, message, monkeypatch):
    import mogeflow.data

    def no_loading(*args, **kwargs):
        raise AssertionError("the corpus was loaded before the arguments were checked")

    monkeypatch.setattr(mogeflow.data, "load_dataset", no_loading)
    with pytest.raises(SystemExit, match=re.escape(message)):
        main(argv)
