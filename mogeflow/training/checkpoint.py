"""Resumable checkpoints: model / optimiser / EMA state, the step, the config and every RNG.

Written atomically (temp file + `os.replace`) and read with `torch.load(weights_only=True)`, so a
resumed run is bit-identical to an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import random
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mogeflow.configs import atomic_torch_save, config_to_dict
from mogeflow.training.distributed import is_main, unwrap
from mogeflow.training.ema import EMA


def rng_state(generators: Mapping[str, torch.Generator] | None = None) -> dict:
    """Every RNG state as tensors and plain types (loadable with `weights_only=True`)."""
    version, mt, gauss = random.getstate()
    np_state = np.random.get_state()
    state = {
        "python": {"version": version, "state": torch.tensor(mt, dtype=torch.int64),
                   "gauss": gauss},
        "numpy": {"kind": np_state[0], "key": torch.from_numpy(np_state[1].astype(np.int64)),
                  "pos": int(np_state[2]), "has_gauss": int(np_state[3]),
                  "cached_gaussian": float(np_state[4])},
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "generators": {name: g.get_state() for name, g in (generators or {}).items()},
    }
    return state


def set_rng_state(state: Mapping, generators: Mapping[str, torch.Generator] | None = None) -> None:
    """Restore what `rng_state` captured; named generators must match the saved names."""
    py = state["python"]
    random.setstate((py["version"], tuple(int(x) for x in py["state"].tolist()), py["gauss"]))
    npst = state["numpy"]
    np.random.set_state((npst["kind"], npst["key"].numpy().astype(np.uint32), npst["pos"],
                         npst["has_gauss"], npst["cached_gaussian"]))
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    saved = state["generators"]
    generators = generators or {}
    if set(saved) != set(generators):
        raise ValueError(f"checkpoint holds RNG generators {sorted(saved)} but the caller passed "
                         f"{sorted(generators)}; pass the same named generators used for saving")
    for name, g in generators.items():
        g.set_state(saved[name])


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (CPU and CUDA) from one integer."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


@dataclass
class Checkpoint:
    """What `load_checkpoint` returns besides the states it restored in place."""

    step: int
    config: dict
    extra: dict


def save_checkpoint(path: str | Path, *, model: torch.nn.Module, step: int, config=None,
                    optimizer: torch.optim.Optimizer | None = None, scheduler=None,
                    ema: EMA | None = None,
                    generators: Mapping[str, torch.Generator] | None = None,
                    extra: Mapping | None = None) -> None:
    """Atomically write a resumable checkpoint (main process only; others return at once).

    Args:
        step: number of optimiser steps completed (resume starts at this step).
        config: a config dataclass or a JSON-ready dict, stored as a dict.
        scheduler: anything with `state_dict()` / `load_state_dict()`.
        generators: named `torch.Generator`s used by data sampling, saved with the RNG states.
        extra: more plain values or tensors (e.g. metric history).
    """
    if not is_main():
        return
    if dataclasses.is_dataclass(config):
        config = config_to_dict(config)
    state = {
        "format": "mogeflow-checkpoint-1",
        "step": int(step),
        "config": config or {},
        "model": unwrap(model).state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "ema": ema.state_dict() if ema is not None else None,
        "rng": rng_state(generators),
        "extra": dict(extra or {}),
    }
    atomic_torch_save(state, path)


def load_checkpoint(path: str | Path, *, model: torch.nn.Module | None = None,
                    optimizer: torch.optim.Optimizer | None = None, scheduler=None,
                    ema: EMA | None = None,
                    generators: Mapping[str, torch.Generator] | None = None,
                    restore_rng: bool = True,
                    map_location: str | torch.device = "cpu") -> Checkpoint:
    """Read a checkpoint with `weights_only=True` and restore the given objects in place.

    Every process of a DDP run loads the same file, so all ranks resume in step.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist; pass a file written by "
                                f"save_checkpoint (or start without --resume)")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # a truncated or foreign file: say which and why
        raise ValueError(f"checkpoint {path} could not be read safely ({type(e).__name__}: "
                         f"{e}); it is damaged or not a mogeflow checkpoint") from None
    if not isinstance(state, dict) or state.get("format") != "mogeflow-checkpoint-1":
        raise ValueError(f"{path} is not a mogeflow checkpoint (no 'mogeflow-checkpoint-1' tag)")
    if model is not None:
        unwrap(model).load_state_dict(state["model"])
    for name, obj in (("optimizer", optimizer), ("scheduler", scheduler), ("ema", ema)):
        if obj is None:
            continue
        if state[name] is None:
            raise ValueError(f"checkpoint {path} holds no {name} state, but one was passed")
        obj.load_state_dict(state[name])
    if restore_rng:
        set_rng_state(state["rng"], generators)
    return Checkpoint(step=state["step"], config=state["config"], extra=state["extra"])
