"""bench/tokenizer_plateau.py: both tokenizers of a comparison train with one loss."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.tokenizer_plateau import configs  # noqa: E402


@pytest.mark.parametrize("weight, expected", [(None, 0.0), (0.0, 0.0), (4.0, 4.0)])
def test_the_partvq_and_its_matched_rvq_share_the_frame_difference_weight(
        builtin_tiny, weight, expected):
    chosen = configs(builtin_tiny, steps=10, val_every=5, temporal_weight=weight)
    assert chosen["partvq"].tokenizer.kind == "partvq"
    assert chosen["rvq"].tokenizer.kind == "rvq"
    # None keeps the cpu preset's weight (the reference's 0); an explicit weight is honoured
    assert chosen["partvq"].temporal_weight == chosen["rvq"].temporal_weight == expected
    assert chosen["rvq"].tokenizer.width != chosen["partvq"].tokenizer.width
