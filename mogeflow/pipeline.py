"""Text in, `Motion`s out: the pipelines over a frozen tokenizer and text encoder.

`MoGeFlowPipeline` samples the flow prior; the masked baseline's `MaskedPriorPipeline`
(`mogeflow.baselines.masked`) shares everything else through `TextToMotionPipeline`: the
argument checks, the numbered call, decoding, `Motion`s, `generate_fn` and the folder on disk.
The steps of a call are small functions (`encode_text`, `prompt_noise`, `decode_at_lengths`,
`make_motion`, `source_features`) that `__call__`, `edit`, `continue_motion` and `compose`
share.

On disk (`save_pretrained` / `from_pretrained`), every file sealed by `mogeflow.fingerprint`:
    pipeline.json     the prior's kind, partner fingerprints, default sampling settings
    prior/            the prior folder (config.json + model.safetensors + fingerprint.json)
    tokenizer/        the frozen tokenizer folder (as `FrozenTokenizer.load` reads it)
    fingerprint.json  sha256 of every file above: a changed byte refuses to load, naming it
The text encoder is rebuilt from the prior's config (MiniLM ships with the package; CLIP needs
its local weights at the recorded path) and checked against the recorded fingerprint.

Prompts: strings; the empty string "" asks for UNCONDITIONAL generation (the null caption the
prior was trained with under condition dropout). Lengths: frames at the dataset's fps, 40..196
(KIT-ML: 24..196), rounded DOWN to a multiple of 4 (one latent frame = 4 frames), or None to
let the prior's length predictor choose from the text.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch

from mogeflow.checks import check_lengths, check_number, check_prompts, check_sampling, check_seed
from mogeflow.configs import config_to_dict
from mogeflow.fingerprint import (
    check_fingerprint,
    folder_files,
    json_file,
    read_artifact,
    seal,
    write_artifact,
)
from mogeflow.flow.codespace import CodeSpace
from mogeflow.flow.compose import Window, compose_codes, plan_timeline
from mogeflow.flow.edit import (
    PromptBlend,
    check_strength,
    continuation_region,
    edit_region,
    regenerate,
    span_in_frames,
    splice_kept,
)
from mogeflow.flow.length import MAX_FRAMES, UNIT_FRAMES, min_frames_for
from mogeflow.flow.model import FlowFieldConfig
from mogeflow.flow.prior import (
    PRIOR_FORMAT,
    PRIOR_KIND,
    FlowPrior,
    PriorInfo,
    check_partners,
    load_prior,
    prior_files,
)
from mogeflow.flow.sample import (
    Terminal,
    sample_states,
    seeded_noise,
    terminal_codes,
)
from mogeflow.motion.features import features_from_joints
from mogeflow.motion.foot_lock import lock_planted_feet
from mogeflow.motion.motion import Motion
from mogeflow.pretrained import is_pretrained_name, pipeline_folder
from mogeflow.text.encoders import UNCONDITIONAL, TextEmbedding, TextEncoder, build_text_encoder

PIPELINE_KIND = "pipeline"
PIPELINE_FORMAT = "mogeflow-pipeline-2"
MANIFEST = "pipeline.json"
PRIOR_SUBDIR, TOKENIZER_SUBDIR = "prior", "tokenizer"


@dataclass
class SamplingSettings:
    """Defaults of a pipeline call. The reference samples with 96 Euler steps and s = 6.

    `head_temperature` is the codebook head's softmax temperature (1: as trained; see
    `FlowField.velocity_and_logits`); calls use it, while `edit`, `continue_motion` and
    `compose` sample at 1 (and their motions' meta says so).
    """

    steps: int = 50
    guidance: float = 4.0
    solver: str = "euler"
    terminal: str = "nearest"
    batch_size: int = 32
    guidance_interval: tuple[float, float] = (0.0, 1.0)
    head_temperature: float = 1.0


def _check_settings(s: SamplingSettings) -> None:
    check_sampling(steps=s.steps, guidance=s.guidance, solver=s.solver, terminal=s.terminal,
                   batch_size=s.batch_size, guidance_interval=s.guidance_interval,
                   head_temperature=s.head_temperature)


# ---------------------------------------------------------------------------- shared steps
def resolve_settings(defaults, overrides: dict):
    """`defaults` (a settings dataclass) with the given overrides (None = keep the default);
    an unknown name is an error listing the known ones. Not yet checked."""
    names = {f.name for f in fields(defaults)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"unknown sampling setting(s) {unknown}; this pipeline takes "
                         f"{sorted(names)}")
    return replace(defaults, **{k: v for k, v in overrides.items() if v is not None})


def encode_text(text_encoder: TextEncoder, prompts: list[str], device: torch.device
                ) -> tuple[TextEmbedding, TextEmbedding]:
    """(prompts' embedding (B rows), the null caption's (1 row)) on `device`."""
    return (text_encoder.encode(prompts).to(device),
            text_encoder.encode([UNCONDITIONAL]).to(device))


def prompt_noise(config: FlowFieldConfig, count: int, seed: int) -> torch.Tensor:
    """x_0 (count, 196 / 4, P, D) on the CPU: prompt i's noise depends only on (seed, i)."""
    return seeded_noise(count, MAX_FRAMES // UNIT_FRAMES, config.num_groups, config.group_dim,
                        int(seed))


def decode_at_lengths(tokenizer, decoder_input: torch.Tensor, latent: torch.Tensor
                      ) -> list[np.ndarray]:
    """Decode each row at its own length (no padding enters the decoder).

    decoder_input: codes (B, T', P) or embeddings (B, T', P, D); latent: (B,) latent lengths.
    Returns B raw feature arrays (4 latent[i], D) float32.
    """
    out: list[np.ndarray | None] = [None] * len(latent)
    for n in sorted(set(latent.tolist())):
        rows = (latent == n).nonzero().flatten()
        feats = tokenizer.decode(decoder_input[rows.to(decoder_input.device), :n])
        for j, r in enumerate(rows.tolist()):
            out[r] = feats[j, :n * UNIT_FRAMES].float().cpu().numpy()
    return out


def make_motion(features: np.ndarray, tokenizer, text: str, codes: np.ndarray,
                meta: dict) -> Motion:
    """The typed output: a `Motion` on the tokenizer's skeleton and fps."""
    skel = tokenizer.skeleton
    return Motion.from_features(features, skeleton=skel.name, fps=float(skel.fps), text=text,
                                codes=np.asarray(codes, dtype=np.int64), meta=meta)


def source_features(motion: Motion, tokenizer, min_frames: int) -> np.ndarray:
    """(T, D) raw features of `motion` (computed from its joints when it has none), checked
    against the tokenizer's skeleton and the prior's min_frames..196, cropped to a multiple
    of 4 frames."""
    if not isinstance(motion, Motion):
        raise ValueError(f"the source must be a mogeflow Motion, got {type(motion).__name__}; "
                         "build one with Motion.from_features or Motion.from_joints")
    skel = tokenizer.skeleton
    if motion.skeleton != skel.name:
        raise ValueError(f"the source motion is on the {motion.skeleton!r} skeleton; this "
                         f"pipeline's tokenizer reads {skel.name!r}")
    if abs(motion.fps - skel.fps) > 1e-6:
        raise ValueError(f"the source motion runs at {motion.fps:g} fps; this pipeline works "
                         f"at {skel.fps:g} fps: resample it first")
    features = (motion.features if motion.features is not None
                else features_from_joints(motion.joints, skel.name))
    frames = len(features) // UNIT_FRAMES * UNIT_FRAMES
    if not min_frames <= frames <= MAX_FRAMES:
        raise ValueError(f"the source motion has {len(features)} frames; editing needs "
                         f"{min_frames}..{MAX_FRAMES} (the prior's lengths)")
    return np.asarray(features[:frames], dtype=np.float32)


def source_codes(pipeline: TextToMotionPipeline, motion: Motion) -> np.ndarray:
    """(T', P) int64 codes of `motion` under the pipeline's frozen tokenizer."""
    features = source_features(motion, pipeline.tokenizer, pipeline.min_frames)
    return pipeline.tokenizer.encode(features[None])[0].cpu().numpy().astype(np.int64)


@dataclass
class Request:
    """A checked call: prompts, frames per prompt (None: predicted), seed and settings;
    `noise` holds the prior's per-prompt draw once made."""

    prompts: list[str]
    frames: list[int] | None
    seed: int
    settings: object
    noise: torch.Tensor | None = None


# ---------------------------------------------------------------------------- the base
class TextToMotionPipeline(ABC):
    """What every prior over a frozen tokenizer shares: checks, the call, I/O on disk.

    A subclass names its prior folder (`prior_kind`, `prior_format`) and settings type, reads
    and writes its prior (`_load_prior`, `_prior_files`) and samples one batch (`_sample`).

    Args:
        tokenizer: the frozen tokenizer the prior was trained on (checked by fingerprint).
        text_encoder: the frozen text encoder it was trained with (checked by fingerprint).
        info: the prior folder's info (configs, partner fingerprints, training settings).
        tokenizer_dir: the tokenizer's folder, copied by `save_pretrained`.
        defaults: default sampling settings of a call.
    """

    prior_kind: str
    prior_format: str
    settings_type: type
    predicts_lengths = False

    def __init__(self, tokenizer, text_encoder: TextEncoder, info, *,
                 tokenizer_dir: str | Path | None = None, defaults=None) -> None:
        name = f"the {self.prior_kind}"
        check_fingerprint(info.tokenizer_fingerprint, tokenizer.fingerprint, what="tokenizer",
                          expected_from=name, actual_from="the pipeline's tokenizer")
        check_fingerprint(info.text_fingerprint, text_encoder.fingerprint, what="text encoder",
                          expected_from=name, actual_from="the pipeline's text encoder")
        self.tokenizer, self.text_encoder, self.info = tokenizer, text_encoder, info
        self.tokenizer_dir = Path(tokenizer_dir) if tokenizer_dir is not None else None
        self.defaults = defaults or self.settings_type()
        self._check(self.defaults)

    # -- what a subclass supplies -----------------------------------------------------------
    @property
    @abstractmethod
    def module(self) -> torch.nn.Module:
        """The prior's network (its device is the pipeline's)."""

    @classmethod
    @abstractmethod
    def _load_prior(cls, directory: Path, device) -> tuple[tuple, object]:
        """(constructor arguments before the tokenizer, info) of a verified prior folder."""

    @abstractmethod
    def _prior_files(self, weights_dtype: torch.dtype | None) -> dict[str, bytes]:
        """The files of the prior inside a pipeline folder, unsealed (`weights_dtype`: the
        storage precision of the network's weights, None = as trained). The manifest names
        the tokenizer, so the prior records no tokenizer folder."""

    @abstractmethod
    def _check(self, settings) -> None:
        """Refuse bad sampling settings (ValueError naming the setting)."""

    @abstractmethod
    def _sample(self, request: Request, rows: torch.Tensor, cond: TextEmbedding,
                uncond: TextEmbedding, latent: torch.Tensor) -> Terminal:
        """Steps 4-5 for one batch: codes (b, T', P) and the decoder's input."""

    @property
    def min_frames(self) -> int:
        """The shortest length this pipeline generates (the tokenizer's skeleton decides:
        HumanML3D 40, KIT-ML 24); the longest is 196 for every prior."""
        return min_frames_for(self.tokenizer.skeleton)

    def predict_lengths(self, cond: TextEmbedding) -> list[int]:
        """Frames per prompt from the text (priors with `predicts_lengths` only)."""
        raise ValueError(f"the {self.prior_kind} has no length predictor: pass lengths=")

    # -- devices ----------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return next(self.module.parameters()).device

    def to(self, device: torch.device | str) -> TextToMotionPipeline:
        self.module.to(device)
        self.text_encoder.to(device)
        if hasattr(self.tokenizer, "to"):
            self.tokenizer.to(device)
        return self

    @property
    def _fps(self) -> float:
        return float(self.tokenizer.skeleton.fps)

    # -- the call ---------------------------------------------------------------------------
    def settings(self, **overrides):
        """The defaults with `overrides` (None = default), checked."""
        settings = resolve_settings(self.defaults, overrides)
        self._check(settings)
        return settings

    def sampling_meta(self, settings) -> dict:
        """The settings a `Motion`'s meta records (batch_size changes nothing)."""
        return {k: v for k, v in asdict(settings).items() if k != "batch_size"}

    def request(self, prompts, lengths, seed, **overrides) -> Request:
        """Step 1 of a call: every argument checked before any compute."""
        settings = self.settings(**overrides)
        prompts = check_prompts(prompts)
        frames = check_lengths(lengths, len(prompts), min_frames=self.min_frames)
        check_seed(seed)
        if frames is None and not self.predicts_lengths:
            raise ValueError(f"the {self.prior_kind} needs lengths (it has no length "
                             "predictor): pass lengths=")
        return Request(prompts, frames, int(seed), settings)

    def terminals(self, request: Request) -> Iterator[tuple[torch.Tensor, Terminal,
                                                            torch.Tensor]]:
        """Steps 2-5: (rows, terminal codes and decoder input, latent lengths) per batch."""
        dev = self.device
        # 2. encode the text (prompts and the null caption)
        cond_all, uncond = encode_text(self.text_encoder, request.prompts, dev)
        # 3. lengths from the user, or from the prior's length predictor
        frames = request.frames if request.frames is not None else \
            self.predict_lengths(cond_all)
        latent = torch.tensor(frames, device=dev) // UNIT_FRAMES
        count, size = len(request.prompts), request.settings.batch_size
        for lo in range(0, count, size):
            rows = torch.arange(lo, min(lo + size, count), device=dev)
            # 4.-5. the prior's seeded draw for these prompts (subclass)
            yield rows, self._sample(request, rows, cond_all.select(rows), uncond,
                                     latent[rows]), latent[rows]

    @torch.no_grad()
    def __call__(self, prompts: list[str] | str, lengths=None, *, seed: int = 0,
                 **settings) -> list[Motion]:
        """Generate one `Motion` per prompt ("" = unconditional); see the subclass."""
        # 1. check every input before any compute
        request = self.request(prompts, lengths, seed, **settings)
        source = "given" if request.frames is not None else "predicted"
        motions: list[Motion] = []
        # 2.-5. text, lengths, the prior's draw, per batch
        for rows, end, latent in self.terminals(request):
            # 6. frozen decoding, each motion at its own length
            features = decode_at_lengths(self.tokenizer, end.decoder_input, latent)
            # 7. typed output
            for j, i in enumerate(rows.tolist()):
                meta = {"seed": request.seed, "index": i, "length_source": source,
                        **self.sampling_meta(request.settings)}
                motions.append(make_motion(features[j], self.tokenizer, request.prompts[i],
                                           end.codes[j, :int(latent[j])].cpu().numpy(), meta))
        return motions

    def generate_fn(self, captions: list[str], lengths: np.ndarray, seed: int,
                    **settings) -> list[np.ndarray]:
        """The evaluator's `generate_fn(captions, lengths (B,), seed) -> [(T_i, D) float32]`.

        Unnormalised features; T_i is lengths[i] rounded down to a multiple of 4. Extra
        keyword settings override the defaults.
        """
        motions = self(list(captions), [int(n) for n in np.asarray(lengths)], seed=int(seed),
                       **settings)
        return [m.features.astype(np.float32) for m in motions]

    # -- saving and loading -----------------------------------------------------------------
    @classmethod
    def from_pretrained(cls, directory: str | Path, tokenizer=None, *,
                        tokenizer_dir: str | Path | None = None,
                        device: torch.device | str = "cpu"):
        """Load a pipeline folder, or a prior folder (a trainer's output) plus its tokenizer.

        Args:
            directory: a `save_pretrained` folder, a prior folder (then pass the tokenizer,
                unless the prior records its folder), or "builtin": the pretrained pipeline
                that ships with the package (`mogeflow.pretrained`).
            tokenizer: an already loaded frozen tokenizer (checked by fingerprint).
            tokenizer_dir: a tokenizer folder to load with `FrozenTokenizer.load`.
        """
        if is_pretrained_name(directory):
            directory = pipeline_folder(directory)
        directory = Path(directory)
        defaults, prior_dir = cls.settings_type(), directory
        if (directory / MANIFEST).is_file():
            art = read_artifact(directory, kind=PIPELINE_KIND, format=PIPELINE_FORMAT,
                                writer="save_pretrained")
            manifest = art.json(MANIFEST)
            kind = art.field(manifest, "prior_kind", MANIFEST)
            if kind != cls.prior_kind:
                raise ValueError(f"{directory} is a pipeline of a {kind}; {cls.__name__} "
                                 f"reads a pipeline of a {cls.prior_kind}")
            prior_dir = directory / PRIOR_SUBDIR
            defaults = art.config(cls.settings_type, manifest, "defaults", MANIFEST)
            if tokenizer is None and tokenizer_dir is None:
                tokenizer_dir = directory / TOKENIZER_SUBDIR
        parts, info = cls._load_prior(prior_dir, device)
        if tokenizer is None:
            tokenizer_dir = tokenizer_dir or getattr(info, "tokenizer_dir", None)
            if tokenizer_dir is None:
                raise ValueError(f"{directory} is a {cls.prior_kind} folder that records no "
                                 "tokenizer folder: pass tokenizer= or tokenizer_dir=")
            from mogeflow.tokenizer.frozen import FrozenTokenizer
            tokenizer = FrozenTokenizer.load(tokenizer_dir)
        check_partners(info, tokenizer.fingerprint, None, f"the {cls.prior_kind} in {prior_dir}")
        text_encoder = build_text_encoder(info.text, device)
        pipe = cls(*parts, tokenizer, text_encoder, info, tokenizer_dir=tokenizer_dir,
                   defaults=defaults)
        return pipe.to(device)

    def save_pretrained(self, directory: str | Path, *,
                        weights_dtype: torch.dtype | None = None) -> Path:
        """Write pipeline.json, prior/ and tokenizer/ (a copy of `tokenizer_dir`, or the
        frozen tokenizer's own files), sealed, atomically. `weights_dtype=torch.float16`
        stores the prior's network in half precision (half the bytes; it loads as float32)."""
        directory = Path(directory)
        if self.tokenizer_dir is not None:
            tokenizer_files = folder_files(self.tokenizer_dir)
        elif hasattr(self.tokenizer, "artifact_files"):
            from mogeflow.tokenizer.frozen import KIND, TOKENIZER_FORMAT
            tokenizer_files = seal(self.tokenizer.artifact_files(), kind=KIND,
                                   format=TOKENIZER_FORMAT)
        else:
            raise ValueError("save_pretrained needs the tokenizer's folder to copy: build the "
                             "pipeline with tokenizer_dir= (from_pretrained sets it)")
        prior = seal(self._prior_files(weights_dtype), kind=self.prior_kind,
                     format=self.prior_format)
        manifest = {"prior_kind": self.prior_kind, "prior": PRIOR_SUBDIR,
                    "tokenizer": TOKENIZER_SUBDIR,
                    "tokenizer_fingerprint": self.info.tokenizer_fingerprint,
                    "text": config_to_dict(self.info.text),
                    "text_fingerprint": self.info.text_fingerprint,
                    "defaults": asdict(self.defaults)}
        files = {MANIFEST: json_file(manifest),
                 **{f"{PRIOR_SUBDIR}/{k}": v for k, v in prior.items()},
                 **{f"{TOKENIZER_SUBDIR}/{k}": v for k, v in tokenizer_files.items()}}
        write_artifact(directory, files, kind=PIPELINE_KIND, format=PIPELINE_FORMAT)
        return directory


# ---------------------------------------------------------------------------- MoGeFlow
class MoGeFlowPipeline(TextToMotionPipeline):
    """Text-to-motion with the MoGeFlow prior on a frozen tokenizer.

    Args:
        prior: the trained `FlowPrior` (EMA weights); space: its `CodeSpace`.
        tokenizer: the frozen tokenizer (`FrozenTokenizer`) the prior was trained on.
        text_encoder: the frozen text encoder the prior was trained with.
        info: the prior folder's `PriorInfo` (configs, fingerprints, training settings).
        tokenizer_dir: the tokenizer's folder, copied by `save_pretrained`.
    """

    prior_kind, prior_format = PRIOR_KIND, PRIOR_FORMAT
    settings_type = SamplingSettings
    predicts_lengths = True

    def __init__(self, prior: FlowPrior, space: CodeSpace, tokenizer, text_encoder: TextEncoder,
                 info: PriorInfo, *, tokenizer_dir: str | Path | None = None,
                 defaults: SamplingSettings | None = None) -> None:
        self.prior, self.space = prior.eval(), space  # before the defaults' check reads it
        super().__init__(tokenizer, text_encoder, info, tokenizer_dir=tokenizer_dir,
                         defaults=defaults)

    @property
    def module(self) -> torch.nn.Module:
        return self.prior

    def to(self, device: torch.device | str) -> MoGeFlowPipeline:
        self.space.to(device)
        return super().to(device)

    @classmethod
    def _load_prior(cls, directory: Path, device) -> tuple[tuple, PriorInfo]:
        prior, space, info = load_prior(directory, device=device)
        return (prior, space), info

    def _prior_files(self, weights_dtype: torch.dtype | None) -> dict[str, bytes]:
        return prior_files(self.prior, self.space, text_config=self.info.text,
                           tokenizer_fingerprint=self.info.tokenizer_fingerprint,
                           text_fingerprint=self.info.text_fingerprint, train=self.info.train,
                           weights_dtype=weights_dtype)

    def _check(self, settings: SamplingSettings) -> None:
        _check_settings(settings)
        head = self.prior.field.config.velocity_head
        if settings.head_temperature != 1.0 and head != "codebook":
            raise ValueError(f"head_temperature={settings.head_temperature} needs a prior with "
                             f"the codebook head; this one's velocity_head is {head!r}")

    @property
    def min_frames(self) -> int:
        return self.prior.length.min_frames

    def predict_lengths(self, cond: TextEmbedding) -> list[int]:
        return self.prior.length.predict(cond.pooled).tolist()

    def _sample(self, request: Request, rows: torch.Tensor, cond: TextEmbedding,
                uncond: TextEmbedding, latent: torch.Tensor) -> Terminal:
        s = request.settings
        # 4. seeded noise, per prompt
        if request.noise is None:
            request.noise = prompt_noise(self.prior.field.config, len(request.prompts),
                                         request.seed)
        x_0 = request.noise[rows.cpu(), :int(latent.max())].to(self.device)
        # 5. integrate the guided ODE from t=0 to t=1; terminal projection
        states = sample_states(self.prior.field, x_0, cond, uncond, latent, steps=s.steps,
                               guidance=s.guidance, solver=s.solver,
                               guidance_interval=s.guidance_interval,
                               head_temperature=s.head_temperature)
        return terminal_codes(states, self.space, self.tokenizer, s.terminal)

    @torch.no_grad()
    def __call__(self, prompts: list[str] | str, lengths=None, *, steps: int | None = None,
                 guidance: float | None = None, solver: str | None = None,
                 terminal: str | None = None, seed: int = 0,
                 batch_size: int | None = None,
                 guidance_interval: tuple[float, float] | None = None,
                 head_temperature: float | None = None) -> list[Motion]:
        """Generate one `Motion` per prompt ("" = unconditional).

        Args:
            prompts: list of strings (a single string is one prompt).
            lengths: frames per prompt (int for all, or a sequence), `min_frames`..196
                (HumanML3D 40, KIT-ML 24), rounded down to a multiple of 4; None predicts
                them from the text.
            steps, solver: ODE steps (>= 1) and solver ("euler", "heun", "midpoint").
            guidance: classifier-free guidance scale s >= 0 in v_u + s (v_c - v_u).
            guidance_interval: (lo, hi): guide only where lo <= t <= hi (t = 0 noise), the
                conditional field alone elsewhere; default (0, 1), everywhere.
            head_temperature: the codebook head's softmax temperature (> 0; 1 as trained).
            terminal: "nearest" (project to codes, decode codes) or "continuous".
            seed: the noise of prompt i depends only on (seed, i): same inputs, same motions.

        Returns:
            `Motion`s with features (T, D) unnormalised, joints (T, J, 3), codes (T/4, P),
            text, and the sampling settings in `meta`.
        """
        return super().__call__(prompts, lengths, seed=seed, steps=steps, guidance=guidance,
                                solver=solver, terminal=terminal, batch_size=batch_size,
                                guidance_interval=guidance_interval,
                                head_temperature=head_temperature)

    # -- editing ----------------------------------------------------------------------------
    def edit(self, motion: Motion, prompt: str, *, frames=None, seconds=None, groups=None,
             strength: float = 1.0, steps: int | None = None, guidance: float | None = None,
             solver: str | None = None, terminal: str | None = None, seed: int = 0,
             splice: bool = False) -> Motion:
        """Regenerate a time span and/or body-part groups of `motion`; keep the rest
        (replacement guidance, `mogeflow.flow.edit`).

        Args:
            motion: the source `Motion` (features, or joints), at the pipeline's skeleton and
                fps.
            prompt: text for the whole edited motion ("" = unconditional), e.g. the source's
                caption with the new part ("a person walks forward while waving both hands").
            frames: (start, end) feature frames to regenerate, half-open; or
                seconds=(start, end). Neither: every frame. Widened to whole latent frames.
            groups: group names to regenerate (`tokenizer.group_names`), None = all.
            strength: in (0, 1]; 1 regenerates from noise, less starts from the source's path
                at t = 1 - strength (SDEdit).
            steps, guidance, solver, terminal: as in the call (defaults: its defaults).
            seed: the noise (the same as `pipeline(...)` draws for prompt 0 with this seed).
            splice: False decodes the edited codes as they are (kept body parts may move a
                little, since the decoder is shared); True takes every kept group's feature
                dims in kept frames from the source's own features (`splice_kept`).

        Returns:
            The edited `Motion` (frames: the source's, cropped to a multiple of 4); its codes
            are the source's wherever kept, and `meta["edit"]` holds the region (frames,
            latent frames, groups, seam boundaries), strength and the source's text.
        """
        # 1. check every input before any compute
        settings = self._edit_settings(prompt, seed, splice, steps, guidance, solver, terminal)
        strength = check_strength(strength)
        features = source_features(motion, self.tokenizer, self.min_frames)
        total = len(motion.features) if motion.features is not None else motion.num_frames - 1
        span = span_in_frames(total, self._fps, frames, seconds)
        region = edit_region(len(features) // UNIT_FRAMES, self.tokenizer.group_names, span,
                             groups)
        # 2. the source's codes; 3.-6. regenerate the region
        codes = self.tokenizer.encode(features[None])[0].cpu()
        keep = ~region.mask()
        out_features, out_codes = self._regenerate(codes, keep, prompt, settings, seed,
                                                   strength)
        if splice:
            out_features = splice_kept(out_features, features, keep, self.tokenizer.groups)
        info = {**region.to_dict(), "kind": "regenerate", "strength": strength,
                "splice": splice, "source_text": motion.text}
        return make_motion(out_features, self.tokenizer, prompt, out_codes,
                           {"seed": int(seed), **self.sampling_meta(settings), "edit": info})

    def continue_motion(self, motion: Motion, prompt: str, extra_seconds: float, *,
                        at: str = "end", steps: int | None = None,
                        guidance: float | None = None, solver: str | None = None,
                        terminal: str | None = None, seed: int = 0,
                        splice: bool = False) -> Motion:
        """Extend `motion` by about `extra_seconds` (whole latent frames, rounded up) before
        (`at="start"`, a prefix) or after it (`at="end"`, a continuation), generating only
        the new frames; the source's frames are kept (all groups). The total must stay within
        the prior's 196 frames. `splice=True` keeps the source's own features in its frames
        (see `edit`). `meta["edit"]` records the new span and the seam."""
        # 1. check every input before any compute
        settings = self._edit_settings(prompt, seed, splice, steps, guidance, solver, terminal)
        features = source_features(motion, self.tokenizer, self.min_frames)
        n = len(features) // UNIT_FRAMES
        region, offset = continuation_region(n, extra_seconds, self._fps, at,
                                             self.tokenizer.group_names)
        # 2. the source's codes, placed; 3.-6. generate the new frames
        codes = torch.full((region.num_latent, self.tokenizer.num_groups), -1, dtype=torch.long)
        codes[offset:offset + n] = self.tokenizer.encode(features[None])[0].cpu()
        keep = ~region.mask()
        out_features, out_codes = self._regenerate(codes, keep, prompt, settings, seed, 1.0)
        lo, hi = offset * UNIT_FRAMES, (offset + n) * UNIT_FRAMES
        if splice:
            # the new frames fade in from the source's edge frame, held
            placed = np.pad(features, ((lo, len(out_features) - hi), (0, 0)), mode="edge")
            out_features = splice_kept(out_features, placed, keep, self.tokenizer.groups)
        info = {**region.to_dict(), "kind": f"continue_{at}", "strength": 1.0,
                "splice": splice, "source_frames": [lo, hi], "source_text": motion.text}
        return make_motion(out_features, self.tokenizer, prompt, out_codes,
                           {"seed": int(seed), **self.sampling_meta(settings), "edit": info})

    @torch.no_grad()
    def compose(self, timeline, *, transition_seconds: float = 2.0,
                context_seconds: float = 2.0, foot_lock: bool = True,
                transition_guidance: float | None = 1.0, steps: int | None = None,
                guidance: float | None = None, solver: str | None = None,
                terminal: str | None = None, seed: int = 0) -> Motion:
        """One `Motion` of any length from a timeline of `(prompt, seconds)` rows
        (`mogeflow.flow.compose`): each segment generated through the editing ODE with the
        last `context_seconds` before it held, then `transition_seconds` around each
        boundary regenerated jointly (held on both sides, the two prompts' guided fields
        blended across it); decoded once, so root trajectory and facing carry on. Inside the
        transitions, feet the decoded features flag as planted are then held still by the
        root's step (`mogeflow.motion.foot_lock`).

        Args:
            timeline: [(prompt, seconds), ...]; seconds rounded to whole latent frames (0.2 s
                at 20 fps); every row lasts at least the transition.
            transition_seconds: regenerated around each boundary (0 = no transition pass).
            context_seconds: held before each new stretch of a segment.
            foot_lock: hold planted feet still over the transitions' steps (False: the
                decoded features as they are).
            transition_guidance: guidance scale of the transition windows (None: `guidance`).
                The default 1 follows each prompt's conditional field: guidance above 1
                extrapolates both blended fields away from the unconditional one and made the
                seams jump (bench/compose.py).
            steps, guidance, solver, terminal: as in the call (defaults: its defaults).
            seed: the noise of window k depends only on (seed, k).

        Returns:
            The `Motion` (sum of the rows' frames), its text the prompts joined by " | ";
            `meta["compose"]` holds segments, boundaries, transitions and windows in frames.
        """
        # 1. check every input before any compute
        settings = self._replacement_settings(steps=steps, guidance=guidance, solver=solver,
                                              terminal=terminal)
        transition_scale = settings.guidance if transition_guidance is None else \
            check_number(transition_guidance, "transition_guidance")
        check_seed(seed)
        if not isinstance(foot_lock, bool):
            raise ValueError(f"foot_lock must be True or False, got {foot_lock!r}")
        plan = plan_timeline(timeline, self._fps, transition_seconds=transition_seconds,
                             context_seconds=context_seconds)
        dev = self.device
        # 2. encode every prompt once
        cond_all, uncond = encode_text(self.text_encoder, list(plan.prompts), dev)

        def run_window(codes: torch.Tensor, keep: torch.Tensor, window: Window,
                       noise_seed: int) -> tuple[torch.Tensor, torch.Tensor]:
            # 3. seeded noise of this window; 4. the guided ODE with the held frames replaced
            n = codes.shape[0]
            x_0 = prompt_noise(self.prior.field.config, 1, noise_seed)[:, :n].to(dev)
            cond = cond_all.select(torch.tensor([window.prompt], device=dev))
            blend = None if window.to_prompt is None else PromptBlend(
                cond_all.select(torch.tensor([window.to_prompt], device=dev)),
                window.blend_weight()[None].to(dev))
            scale = settings.guidance if blend is None else transition_scale
            end = regenerate(self.prior.field, self.space, self.tokenizer, x_0,
                             codes[None].to(dev), keep[None].to(dev), cond, uncond,
                             steps=settings.steps, guidance=scale,
                             solver=settings.solver, terminal=settings.terminal, blend=blend)
            inputs = end.decoder_input if settings.terminal == "continuous" else \
                self.tokenizer.embed(end.codes)
            return end.codes[0], inputs[0]

        codes, inputs = compose_codes(plan, self.tokenizer.num_groups,
                                      self.tokenizer.code_dim, run_window, seed)
        # 5. frozen decoding of the whole sequence at once
        features = decode_at_lengths(self.tokenizer, inputs[None].to(dev),
                                     torch.tensor([plan.num_latent], device=dev))[0]
        if foot_lock and plan.transitions():
            # 6. planted feet held by the root over the regenerated transitions
            steps_locked = np.zeros(len(features), dtype=bool)
            for a, b in plan.transitions():
                steps_locked[a * UNIT_FRAMES:b * UNIT_FRAMES] = True
            features = lock_planted_feet(np.asarray(features), steps_locked,
                                         self.tokenizer.skeleton)
        info = {**plan.to_dict(), "transition_seconds": float(transition_seconds),
                "context_seconds": float(context_seconds), "foot_lock": foot_lock,
                "transition_guidance": transition_scale}
        return make_motion(features, self.tokenizer, " | ".join(plan.prompts),
                           codes.numpy().astype(np.int64),
                           {"seed": int(seed), **self.sampling_meta(settings), "compose": info})

    def _edit_settings(self, prompt, seed, splice, steps, guidance, solver, terminal
                       ) -> SamplingSettings:
        if not isinstance(splice, bool):
            raise ValueError(f"splice must be True or False, got {splice!r}")
        if not isinstance(prompt, str):
            raise ValueError(f"prompt must be a string ('' = unconditional), got "
                             f"{type(prompt).__name__}")
        check_seed(seed)
        return self._replacement_settings(steps=steps, guidance=guidance, solver=solver,
                                          terminal=terminal)

    def _replacement_settings(self, **overrides) -> SamplingSettings:
        """A call's settings for the replacement passes (edits, continuations, transitions),
        which sample the field as trained: head_temperature 1, so that the motion's meta
        records what ran."""
        return replace(self.settings(**overrides), head_temperature=1.0)

    @torch.no_grad()
    def _regenerate(self, codes: torch.Tensor, keep: torch.Tensor, prompt: str,
                    settings: SamplingSettings, seed: int, strength: float
                    ) -> tuple[np.ndarray, np.ndarray]:
        """codes (T', P) (any value where not kept), keep (T', P) -> (features (4T', D),
        codes (T', P) int64), with the call's shared steps around `flow.edit.regenerate`."""
        dev, n = self.device, codes.shape[0]
        # 3. encode the text
        cond, uncond = encode_text(self.text_encoder, [prompt], dev)
        # 4. seeded noise (prompt 0's)
        x_0 = prompt_noise(self.prior.field.config, 1, seed)[:, :n].to(dev)
        # 5. the guided ODE with the kept region on the source's path
        end = regenerate(self.prior.field, self.space, self.tokenizer, x_0, codes[None].to(dev),
                         keep[None].to(dev), cond, uncond, steps=settings.steps,
                         guidance=settings.guidance, solver=settings.solver,
                         terminal=settings.terminal, strength=strength)
        # 6. frozen decoding
        features = decode_at_lengths(self.tokenizer, end.decoder_input,
                                     torch.tensor([n], device=dev))[0]
        return features, end.codes[0].cpu().numpy().astype(np.int64)
