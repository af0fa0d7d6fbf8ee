"""bench/text_amounts.py: the caption swaps and the token distance it measures with."""

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.text_amounts import FAMILIES, swap_first, token_distance  # noqa: E402
from mogeflow.text.encoders import TextEmbedding  # noqa: E402


@pytest.mark.parametrize("caption,family,variant", [
    ("A figure jumps in place three times.", "repetition count",
     "A figure jumps in place twice."),
    ("Twice, the man kicks.", "repetition count", "Three times, the man kicks."),
    ("A woman takes four steps forward.", "number", "A woman takes two steps forward."),
    ("A figure does one kick with the left leg.", "side",
     "A figure does one kick with the right leg."),
    ("A lady jogs briskly forward.", "speed adverb", "A lady jogs slowly forward."),
    ("A person walks forward.", "side", None),
    ("The man leftover steps.", "side", None),  # whole words only
])
def test_swap_first_swaps_one_whole_word_of_its_family(caption, family, variant):
    assert swap_first(caption, FAMILIES[family]) == variant


def embedding(states: torch.Tensor, real: int) -> TextEmbedding:
    mask = torch.zeros(1, states.shape[0], dtype=torch.bool)
    mask[0, :real] = True
    return TextEmbedding(states[None], mask, states[:1])


def test_the_token_distance_reads_real_tokens_only_and_takes_the_nearest():
    a = embedding(torch.tensor([[0.0, 0.0], [3.0, 4.0], [100.0, 100.0]]), real=2)
    b = embedding(torch.tensor([[3.0, 4.0], [0.0, 1.0]]), real=2)
    # a's tokens: (0, 0) -> nearest (0, 1) at 1; (3, 4) -> itself at 0; the padding is ignored
    assert token_distance(a, b) == pytest.approx(0.5)
    assert token_distance(a, a) == 0.0
