"""What the sampler app and the visualisation notebook generate with: one interface over a
trained MoGeFlow pipeline, the nearest-caption retrieval baseline, and any `generate_fn`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mogeflow.motion.motion import Motion
from mogeflow.pipeline import MoGeFlowPipeline
from mogeflow.pretrained import describe, is_pretrained_name
from mogeflow.viz.retrieval import RetrievalGenerator

PRIOR_CONTROLS = ("guidance", "steps", "solver", "terminal")


@dataclass(frozen=True)
class SampleRequest:
    """What the app asks a generator for.

    Attributes:
        prompt: the text.
        length: frames, or None to let the generator choose ("predict").
        guidance: classifier-free guidance scale s in v_u + s (v_c - v_u).
        steps: ODE steps.
        solver: "euler", "heun" or "midpoint".
        terminal: "continuous" decodes the terminal state, "nearest" projects to codes first.
        seed: base seed.
        num_samples: motions to draw for the prompt.
    """

    prompt: str
    length: int | None = None
    guidance: float = 4.0
    steps: int = 50
    solver: str = "euler"
    terminal: str = "nearest"
    seed: int = 0
    num_samples: int = 1


@dataclass(frozen=True)
class MotionSource:
    """A generator behind one call: `sample(request) -> list[Motion | (T, D) features]`.

    Attributes:
        name: what generates (shown in the app and the notebook).
        sample: the callable.
        ignored: request fields the generator does not use (their controls are disabled).
        note: why this source was chosen when it is a fallback, else "".
        defaults: the generator's own sampling settings (steps, guidance, solver, terminal),
            where the app starts its controls.
    """

    name: str
    sample: Callable[[SampleRequest], list]
    ignored: tuple[str, ...] = ()
    note: str = ""
    defaults: dict = field(default_factory=dict)


def pipeline_source(pipeline: MoGeFlowPipeline, name: str = "MoGeFlow prior") -> MotionSource:
    """A source drawing `num_samples` motions of one prompt from a pipeline (sample i gets the
    noise of prompt index i under `seed`, so samples differ and reproduce)."""

    def sample(r: SampleRequest) -> list[Motion]:
        lengths = None if r.length is None else [r.length] * r.num_samples
        return pipeline([r.prompt] * r.num_samples, lengths, steps=r.steps,
                        guidance=r.guidance, solver=r.solver, terminal=r.terminal, seed=r.seed)

    settings = {k: v for k, v in asdict(pipeline.defaults).items() if k != "batch_size"}
    return MotionSource(name, sample, defaults=settings)


def retrieval_source(generator: RetrievalGenerator, note: str = "") -> MotionSource:
    """The retrieval baseline as a source (it ignores the prior's controls)."""
    name = f"retrieval baseline ({len(generator.captions)} captions)"
    return MotionSource(name, lambda r: generator.sample(
        r.prompt, num_samples=r.num_samples, length=r.length, seed=r.seed), PRIOR_CONTROLS, note)


def generate_fn_source(generate_fn: Callable, name: str = "generate_fn") -> MotionSource:
    """A source around `generate_fn(captions, lengths (B,), seed) -> [(T_i, D)]`."""

    def sample(r: SampleRequest) -> list[np.ndarray]:
        if r.length is None:
            raise ValueError("this generator needs a length: untick 'predict' and choose the "
                             "number of frames")
        return generate_fn([r.prompt] * r.num_samples, np.full(r.num_samples, r.length), r.seed)

    return MotionSource(name, sample, PRIOR_CONTROLS)


def as_source(generator) -> MotionSource:
    """A MotionSource, MoGeFlowPipeline, RetrievalGenerator or generate_fn -> MotionSource."""
    if isinstance(generator, MotionSource):
        return generator
    if isinstance(generator, MoGeFlowPipeline):
        return pipeline_source(generator)
    if isinstance(generator, RetrievalGenerator):
        return retrieval_source(generator)
    if callable(generator):
        return generate_fn_source(generator)
    raise TypeError(f"cannot sample from a {type(generator).__name__}; pass a MoGeFlowPipeline, "
                    "a RetrievalGenerator or a generate_fn(captions, lengths, seed)")


def open_source(prior_dir: str | Path | None = None, *, tokenizer_dir: str | Path | None = None,
                dataset=None, split: str = "train") -> MotionSource:
    """The trained prior in `prior_dir` ("builtin": the pretrained pipeline shipped with the
    package) if it loads, else the retrieval baseline over `dataset`.

    A prior that fails to load (missing folder, no checkpoint, fingerprint mismatch) is not an
    error here: the reason goes into `note`. Without a dataset to fall back on, the returned
    source raises that reason on every call, so the app shows it as its status message.
    """
    reason = "no prior_dir given"
    if prior_dir:
        try:
            pipe = MoGeFlowPipeline.from_pretrained(prior_dir, tokenizer_dir=tokenizer_dir)
            return pipeline_source(pipe, describe(prior_dir) if is_pretrained_name(prior_dir)
                                   else f"MoGeFlow prior ({prior_dir})")
        except (OSError, ValueError, KeyError, RuntimeError) as error:
            reason = f"could not load the prior from {prior_dir}: {error}"
    if dataset is None:
        def unavailable(_request: SampleRequest) -> list:
            raise FileNotFoundError(reason)

        return MotionSource("no generator", unavailable, (), reason)
    return retrieval_source(RetrievalGenerator(dataset, split=split),
                            note=f"{reason}; using the nearest-caption retrieval baseline")
