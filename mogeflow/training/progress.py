"""The training progress bar (main process only)."""

from __future__ import annotations

import sys

import torch
from tqdm.auto import tqdm

from mogeflow.training.distributed import is_main


class Progress:
    """A tqdm bar over training steps (main process only) with the loss and extra stats.

    >>> bar = Progress(total=1000, initial=start_step, desc="tokenizer")
    >>> bar.step(loss=0.12, usage="97%")   # advance one step, show stats
    >>> bar.close()
    """

    def __init__(self, total: int, *, initial: int = 0, desc: str = "train",
                 disable: bool | None = None):
        if disable is None:
            disable = not is_main()
        self.bar = tqdm(total=total, initial=initial, desc=desc, disable=disable,
                        dynamic_ncols=True, file=sys.stderr)

    def step(self, n: int = 1, **stats) -> None:
        if stats:
            self.bar.set_postfix({k: _fmt(v) for k, v in stats.items()}, refresh=False)
        self.bar.update(n)

    def write(self, message: str) -> None:
        if not self.bar.disable:
            self.bar.write(message)

    def close(self) -> None:
        self.bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _fmt(value) -> str:
    if isinstance(value, torch.Tensor):
        value = value.item()
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
