"""`MoGeFlowPipeline`: text in, `Motion`s out (frozen tokenizer + text encoder + flow prior).

On disk (`save_pretrained` / `from_pretrained`):
    pipeline.json   format, partner fingerprints, default sampling settings
    prior/          config.json + model.safetensors (EMA weights, codebook statistics)
    tokenizer/      the frozen tokenizer folder (as `FrozenTokenizer.load` reads it)
The text encoder is rebuilt from the prior's config (MiniLM ships with the package; CLIP needs
its local weights at the recorded path) and checked against the recorded fingerprint.

Prompts: strings; the empty string "" asks for UNCONDITIONAL generation (the null caption the
prior was trained with under condition dropout). Lengths: frames at the dataset's fps, 40..196,
rounded DOWN to a multiple of 4 (one latent frame = 4 frames), or None to let the prior's
length predictor choose from the text.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from mogeflow.checks import check_lengths, check_prompts, check_sampling, check_seed
from mogeflow.configs import config_to_dict
from mogeflow.fingerprint import check_fingerprint
from mogeflow.flow.codespace import CodeSpace
from mogeflow.flow.edit import continue_motion as continue_source
from mogeflow.flow.edit import edit as edit_motion
from mogeflow.flow.length import MAX_FRAMES, UNIT_FRAMES
from mogeflow.flow.prior import FlowPrior, PriorInfo, load_prior, save_prior
from mogeflow.flow.sample import sample_states, seeded_noise, terminal_codes
from mogeflow.motion.motion import Motion
from mogeflow.text.encoders import UNCONDITIONAL, TextEncoder, build_text_encoder

PIPELINE_FORMAT = "mogeflow-pipeline-1"


@dataclass
class SamplingSettings:
    """Defaults of a pipeline call. The reference samples with 96 Euler steps and s = 6."""

    steps: int = 50
    guidance: float = 4.0
    solver: str = "euler"
    terminal: str = "nearest"
    batch_size: int = 32


def _check_settings(s: SamplingSettings) -> None:
    check_sampling(steps=s.steps, guidance=s.guidance, solver=s.solver, terminal=s.terminal,
                   batch_size=s.batch_size)


class MoGeFlowPipeline:
    """Text-to-motion with the MoGeFlow prior on a frozen tokenizer.

    Args:
        prior: the trained `FlowPrior` (EMA weights); space: its `CodeSpace`.
        tokenizer: the frozen tokenizer (`FrozenTokenizer`) the prior was trained on.
        text_encoder: the frozen text encoder the prior was trained with.
        info: the prior folder's `PriorInfo` (configs, fingerprints, training settings).
        tokenizer_dir: the tokenizer's folder, copied by `save_pretrained`.
    """

    def __init__(self, prior: FlowPrior, space: CodeSpace, tokenizer, text_encoder: TextEncoder,
                 info: PriorInfo, *, tokenizer_dir: str | Path | None = None,
                 defaults: SamplingSettings | None = None) -> None:
        check_fingerprint(info.tokenizer_fingerprint, tokenizer.fingerprint, what="tokenizer",
                          expected_from="the prior", actual_from="the pipeline's tokenizer")
        check_fingerprint(info.text_fingerprint, text_encoder.fingerprint, what="text encoder",
                          expected_from="the prior", actual_from="the pipeline's text encoder")
        self.prior, self.space, self.tokenizer = prior.eval(), space, tokenizer
        self.text_encoder, self.info = text_encoder, info
        self.tokenizer_dir = Path(tokenizer_dir) if tokenizer_dir is not None else None
        self.defaults = defaults or SamplingSettings()
        _check_settings(self.defaults)

    @property
    def device(self) -> torch.device:
        return next(self.prior.parameters()).device

    def to(self, device: torch.device | str) -> MoGeFlowPipeline:
        self.prior.to(device)
        self.space.to(device)
        self.text_encoder.to(device)
        if hasattr(self.tokenizer, "to"):
            self.tokenizer.to(device)
        return self

    # ------------------------------------------------------------------ saving and loading
    @classmethod
    def from_pretrained(cls, directory: str | Path, *, tokenizer=None,
                        tokenizer_dir: str | Path | None = None,
                        device: torch.device | str = "cpu") -> MoGeFlowPipeline:
        """Load a pipeline folder, or a prior folder (`train_flow`'s output) plus its tokenizer.

        Args:
            directory: a `save_pretrained` folder, or a prior folder (then pass the tokenizer).
            tokenizer: an already loaded frozen tokenizer (checked by fingerprint).
            tokenizer_dir: a tokenizer folder to load with `FrozenTokenizer.load`.
        """
        directory = Path(directory)
        manifest_path = directory / "pipeline.json"
        defaults = SamplingSettings()
        prior_dir = directory
        if manifest_path.is_file():
            manifest = json.loads(manifest_path.read_text())
            if manifest.get("format") != PIPELINE_FORMAT:
                raise ValueError(f"{manifest_path} is not a {PIPELINE_FORMAT} manifest")
            prior_dir = directory / manifest["prior"]
            defaults = SamplingSettings(**manifest["defaults"])
            if tokenizer is None and tokenizer_dir is None:
                tokenizer_dir = directory / manifest["tokenizer"]
        elif not (directory / "config.json").is_file():
            raise FileNotFoundError(f"{directory} holds neither pipeline.json nor a prior "
                                    "config.json; pass a save_pretrained or train_flow folder")
        if tokenizer is None:
            if tokenizer_dir is None:
                tokenizer_dir = json.loads((prior_dir / "config.json").read_text()).get(
                    "tokenizer_dir")
            if tokenizer_dir is None:
                raise ValueError(f"{directory} is a prior folder that records no tokenizer "
                                 "folder: pass tokenizer= or tokenizer_dir=")
            from mogeflow.tokenizer.frozen import FrozenTokenizer
            tokenizer = FrozenTokenizer.load(tokenizer_dir)
        _, _, info = load_prior(prior_dir, tokenizer_fingerprint=tokenizer.fingerprint)
        text_encoder = build_text_encoder(info.text, device)
        prior, space, info = load_prior(prior_dir, tokenizer_fingerprint=tokenizer.fingerprint,
                                        text_fingerprint=text_encoder.fingerprint, device=device)
        pipe = cls(prior, space, tokenizer, text_encoder, info, tokenizer_dir=tokenizer_dir,
                   defaults=defaults)
        return pipe.to(device)

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write pipeline.json, prior/ and tokenizer/ (a copy of `tokenizer_dir`)."""
        if self.tokenizer_dir is None:
            raise ValueError("save_pretrained needs the tokenizer's folder to copy: build the "
                             "pipeline with tokenizer_dir= (from_pretrained sets it)")
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        save_prior(directory / "prior", self.prior, self.space, text_config=self.info.text,
                   tokenizer_fingerprint=self.info.tokenizer_fingerprint,
                   text_fingerprint=self.info.text_fingerprint, train=self.info.train,
                   tokenizer_dir=directory / "tokenizer")
        target = directory / "tokenizer"
        if target.resolve() != self.tokenizer_dir.resolve():
            shutil.copytree(self.tokenizer_dir, target, dirs_exist_ok=True)
        manifest = {"format": PIPELINE_FORMAT, "prior": "prior", "tokenizer": "tokenizer",
                    "tokenizer_fingerprint": self.info.tokenizer_fingerprint,
                    "text": config_to_dict(self.info.text),
                    "text_fingerprint": self.info.text_fingerprint,
                    "defaults": asdict(self.defaults)}
        (directory / "pipeline.json").write_text(json.dumps(manifest, indent=2) + "\n")
        return directory

    # ------------------------------------------------------------------ generation
    @torch.no_grad()
    def __call__(self, prompts: list[str] | str, lengths=None, *, steps: int | None = None,
                 guidance: float | None = None, solver: str | None = None,
                 terminal: str | None = None, seed: int = 0,
                 batch_size: int | None = None) -> list[Motion]:
        """Generate one `Motion` per prompt ("" = unconditional).

        Args:
            prompts: list of strings (a single string is one prompt).
            lengths: frames per prompt (int for all, or a sequence), 40..196, rounded down to a
                multiple of 4; None predicts them from the text.
            steps, solver: ODE steps (>= 1) and solver ("euler", "heun", "midpoint").
            guidance: classifier-free guidance scale s >= 0 in v_u + s (v_c - v_u).
            terminal: "nearest" (project to codes, decode codes) or "continuous".
            seed: the noise of prompt i depends only on (seed, i): same inputs, same motions.

        Returns:
            `Motion`s with features (T, D) unnormalised, joints (T, J, 3), codes (T/4, P),
            text, and the sampling settings in `meta`.
        """
        # 1. check every input before any compute
        settings = replace(self.defaults, **{k: v for k, v in dict(
            steps=steps, guidance=guidance, solver=solver, terminal=terminal,
            batch_size=batch_size).items() if v is not None})
        _check_settings(settings)
        prompts = check_prompts(prompts)
        frames = check_lengths(lengths, len(prompts))
        seed = check_seed(seed)
        dev = self.device
        # 2. encode the text (prompts and the null caption)
        cond_all = self.text_encoder.encode(prompts).to(dev)
        uncond = self.text_encoder.encode([UNCONDITIONAL]).to(dev)
        # 3. lengths from the user, or from the length predictor
        source = "given" if frames is not None else "predicted"
        if frames is None:
            frames = self.prior.length.predict(cond_all.pooled).tolist()
        latent = torch.tensor(frames, device=dev) // UNIT_FRAMES
        # 4. seeded noise, per prompt
        cfg = self.prior.field.config
        x_0 = seeded_noise(len(prompts), MAX_FRAMES // UNIT_FRAMES, cfg.num_groups,
                           cfg.group_dim, int(seed))
        motions: list[Motion] = []
        for lo in range(0, len(prompts), settings.batch_size):
            rows = torch.arange(lo, min(lo + settings.batch_size, len(prompts)), device=dev)
            n = int(latent[rows].max())
            # 5. integrate the guided ODE from t=0 to t=1
            states = sample_states(self.prior.field, x_0[rows.cpu(), :n].to(dev),
                                   cond_all.select(rows), uncond, latent[rows],
                                   steps=settings.steps, guidance=settings.guidance,
                                   solver=settings.solver)
            # 6. terminal projection and frozen decoding
            end = terminal_codes(states, self.space, self.tokenizer, settings.terminal)
            features = self._decode(end.decoder_input, latent[rows])
            # 7. typed output
            for j, i in enumerate(rows.tolist()):
                meta = {"seed": int(seed), "index": i, "length_source": source,
                        **{k: getattr(settings, k) for k in ("steps", "guidance", "solver",
                                                             "terminal")}}
                motions.append(Motion.from_features(
                    features[j], skeleton=self._skeleton, fps=self._fps, text=prompts[i],
                    codes=end.codes[j, :int(latent[i])].cpu().numpy(), meta=meta))
        return motions

    def edit(self, motion: Motion, prompt: str, **options) -> Motion:
        """Regenerate a time span (frames= or seconds=) and/or body-part groups (groups=) of
        `motion`, keeping the rest on the source's path; see `mogeflow.flow.edit.edit`."""
        return edit_motion(self, motion, prompt, **options)

    def continue_motion(self, motion: Motion, prompt: str, extra_seconds: float,
                        **options) -> Motion:
        """Extend `motion` by about `extra_seconds` after it (`at="end"`) or before it
        (`at="start"`), generating only the new frames; see `mogeflow.flow.edit.continue_motion`."""
        return continue_source(self, motion, prompt, extra_seconds, **options)

    def _decode(self, decoder_input: torch.Tensor, latent: torch.Tensor) -> list[np.ndarray]:
        """Decode each sample at its own length (no padding enters the decoder)."""
        out: list[np.ndarray | None] = [None] * len(latent)
        for n in sorted(set(latent.tolist())):
            rows = (latent == n).nonzero().flatten()
            feats = self.tokenizer.decode(decoder_input[rows, :n])
            for j, r in enumerate(rows.tolist()):
                out[r] = feats[j, :n * UNIT_FRAMES].float().cpu().numpy()
        return out

    @property
    def _skeleton(self) -> str:
        return self.tokenizer.skeleton.name

    @property
    def _fps(self) -> float:
        return float(self.tokenizer.skeleton.fps)

    def generate_fn(self, captions: list[str], lengths: np.ndarray, seed: int,
                    **settings) -> list[np.ndarray]:
        """The evaluator's `generate_fn(captions, lengths (B,), seed) -> [(T_i, D) float32]`.

        Unnormalised features; T_i is lengths[i] rounded down to a multiple of 4. Extra
        keyword settings (steps, guidance, solver, terminal) override the defaults.
        """
        motions = self(list(captions), [int(n) for n in np.asarray(lengths)], seed=int(seed),
                       **settings)
        return [m.features.astype(np.float32) for m in motions]


def motion_statistics(motions: list[Motion]) -> dict[str, float]:
    """Evaluator-free summaries of generated motions: mean root speed (m/s), mean of each
    motion's largest per-frame joint step (m), mean distinct codes per group."""
    from mogeflow.motion.physics import joint_jumps, mean_root_speed

    return {
        "root_speed": float(np.mean([mean_root_speed(m.joints, skeleton=m.skeleton)
                                     for m in motions])),
        "max_joint_step": float(np.mean([joint_jumps(m.joints, m.skeleton).max_step
                                         for m in motions])),
        "distinct_codes": float(np.mean([np.mean([len(np.unique(m.codes[:, g]))
                                                  for g in range(m.codes.shape[1])])
                                         for m in motions])),
    }


def sampling_sweep(pipe: MoGeFlowPipeline, prompts: list[str], lengths=None, *,
                   steps=(10, 25, 50), guidance=(1.0, 2.0, 4.0, 8.0), terminals=("nearest",
                   "continuous"), solver: str = "euler", seed: int = 0,
                   score=motion_statistics) -> list[dict]:
    """One row per (steps, guidance, terminal): the settings, ms per motion and `score`'s
    metrics of the generated motions (`score(motions) -> dict`, e.g. an evaluator's)."""
    rows = []
    for n in steps:
        for s in guidance:
            for mode in terminals:
                start = time.perf_counter()
                motions = pipe(prompts, lengths, steps=n, guidance=s, solver=solver,
                               terminal=mode, seed=seed)
                ms = 1000 * (time.perf_counter() - start) / len(motions)
                rows.append({"steps": n, "guidance": s, "terminal": mode, "solver": solver,
                             "ms_per_motion": ms, **score(motions)})
    return rows


def evaluation_hook(tokenizer, text_encoder: TextEncoder, dataset, *, split: str = "val",
                    evaluator=None, steps: int = 10, guidance: float = 4.0, seed: int = 0):
    """A `train_flow(evaluate=...)` hook: quick R@3 and FID of the EMA prior on `split` with the
    frozen evaluator (one repeat, no MultiModality), reported as `val_R@3` / `val_FID`."""
    from mogeflow.eval.protocol import evaluate

    def hook(prior: FlowPrior, space: CodeSpace, step: int) -> dict[str, float]:
        info = PriorInfo(field=prior.field.config, text=text_encoder.config,
                         tokenizer_fingerprint=tokenizer.fingerprint,
                         text_fingerprint=text_encoder.fingerprint, fingerprint="", train={})
        pipe = MoGeFlowPipeline(prior, space, tokenizer, text_encoder, info)
        result = evaluate(lambda c, lengths, s: pipe.generate_fn(c, lengths, s, steps=steps,
                                                                 guidance=guidance),
                          dataset, split=split, repeats=1, seed=seed, evaluator=evaluator,
                          name="prior", mm_prompts=0, include_real=False, progress=False)
        summary = result.summary()["prior"]
        return {"val_R@3": summary["R@3"].mean, "val_FID": summary["FID"].mean}

    return hook
