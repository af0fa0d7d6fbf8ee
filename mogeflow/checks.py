"""Argument checks shared by the pipelines and the command line (one implementation).

Every check names the argument it refuses (`name`, "steps" in the library, "--steps" on the
command line), accepts numpy scalars wherever Python numbers are accepted and returns the
value as a plain Python value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from numbers import Integral, Real

import numpy as np

from mogeflow.flow.length import MAX_FRAMES, MIN_FRAMES, UNIT_FRAMES

# torch.Generator.manual_seed takes 64 bits; signed keeps every seed a valid numpy seed too.
MAX_SEED = 2**63


def _is_integer(value) -> bool:
    return isinstance(value, Integral) and not isinstance(value, (bool, np.bool_))


def check_count(value, name: str, minimum: int = 1) -> int:
    """A whole number >= `minimum` (Python or numpy integer; not a bool, not a float)."""
    if not _is_integer(value) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_number(value, name: str, minimum: float = 0.0) -> float:
    """A finite real number >= `minimum` (Python or numpy; not a bool)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, Real) or \
            not math.isfinite(value) or value < minimum:
        raise ValueError(f"{name} must be a finite number >= {minimum:g}, got {value!r}")
    return float(value)


def check_choice(value, name: str, choices: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"unknown {name} {value!r}; choose one of {list(choices)}")
    return value


def check_seed(seed, name: str = "seed") -> int:
    """An integer in 0 <= seed < 2**63."""
    if not _is_integer(seed) or not 0 <= seed < MAX_SEED:
        raise ValueError(f"{name} must be an integer with 0 <= {name} < 2**63, got {seed!r}")
    return int(seed)


def check_prompts(prompts, name: str = "prompts") -> list[str]:
    """A string or a non-empty list/tuple of strings ("" = unconditional) -> list of strings."""
    if isinstance(prompts, str):
        return [prompts]
    if not isinstance(prompts, (list, tuple)):
        raise ValueError(f"{name} must be a string or a list of strings, got "
                         f"{type(prompts).__name__}")
    if not prompts:
        raise ValueError(f"{name} is empty; pass at least one prompt ('' = unconditional)")
    bad = [(i, type(p).__name__) for i, p in enumerate(prompts) if not isinstance(p, str)]
    if bad:
        raise ValueError(f"every prompt must be a string ('' for unconditional); got "
                         f"{', '.join(f'{name}[{i}]: {t}' for i, t in bad[:5])}")
    return [str(p) for p in prompts]


def check_lengths(lengths, count: int, name: str = "lengths", min_frames: int = MIN_FRAMES
                  ) -> list[int] | None:
    """None, one length for all prompts or one per prompt, each a whole number of frames in
    min_frames..MAX_FRAMES (the prior's range: 40 on HumanML3D, 24 on KIT-ML) -> frames
    rounded down to a multiple of UNIT_FRAMES."""
    if lengths is None:
        return None
    if _is_integer(lengths) or isinstance(lengths, Real):
        lengths = [lengths] * count
    elif isinstance(lengths, np.ndarray):
        lengths = lengths.reshape(-1).tolist()
    elif not isinstance(lengths, (list, tuple)):
        raise ValueError(f"{name} must be an integer or a sequence of integers, got "
                         f"{type(lengths).__name__}")
    if len(lengths) != count:
        raise ValueError(f"{name} has {len(lengths)} entries for {count} prompts")
    out = []
    for i, n in enumerate(lengths):
        n = n.item() if isinstance(n, np.generic) else n
        # on the command line: "--frames 0 ..."; in the library: "lengths[0] = 0 ..."
        label = f"{name} " if count == 1 and name.startswith("-") else f"{name}[{i}] = "
        whole = _is_integer(n) or (isinstance(n, Real) and not isinstance(n, (bool, np.bool_))
                                   and math.isfinite(n) and n == int(n))
        if not whole:
            raise ValueError(f"{label}{n!r} is not a whole number of frames")
        if not min_frames <= n <= MAX_FRAMES:
            raise ValueError(f"{label}{n} frames is outside {min_frames}..{MAX_FRAMES}")
        out.append(int(n) // UNIT_FRAMES * UNIT_FRAMES)
    return out


def check_interval(value, name: str) -> tuple[float, float]:
    """A (lo, hi) pair of numbers with 0 <= lo < hi <= 1 (a flow-time interval)."""
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != 2:
        raise ValueError(f"{name} must be a pair (lo, hi), got {value!r}")
    lo, hi = (check_number(v, name) for v in value)
    if not lo < hi <= 1.0:
        raise ValueError(f"{name} must satisfy 0 <= lo < hi <= 1, got ({lo}, {hi})")
    return lo, hi


def check_sampling(*, steps, guidance, solver, terminal, batch_size=1, guidance_interval=None,
                   head_temperature=None, names: Mapping[str, str] | None = None) -> None:
    """The settings of a flow-pipeline call (None: the pipeline's default, checked when the
    pipeline resolves it); `names` renames arguments in the messages (e.g. {"steps":
    "--steps"} on the command line)."""
    from mogeflow.flow.sample import TERMINALS
    from mogeflow.flow.solvers import SOLVERS

    names = {k: k for k in ("steps", "guidance", "solver", "terminal", "batch_size",
                            "guidance_interval", "head_temperature")} | dict(names or {})
    if solver is not None:
        check_choice(solver, names["solver"], sorted(SOLVERS))
    if steps is not None:
        check_count(steps, names["steps"])
    if terminal is not None:
        check_choice(terminal, names["terminal"], TERMINALS)
    if guidance is not None:
        check_number(guidance, names["guidance"])
    if batch_size is not None:
        check_count(batch_size, names["batch_size"])
    if guidance_interval is not None:
        check_interval(guidance_interval, names["guidance_interval"])
    if head_temperature is not None and check_number(head_temperature,
                                                     names["head_temperature"]) == 0:
        raise ValueError(f"{names['head_temperature']} must be > 0, got {head_temperature}")
