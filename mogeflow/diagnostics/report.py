"""Run the geometry diagnostics on a frozen tokenizer and a dataset split; save the results.

    report = diagnose(tokenizer, dataset, split="test", n_min=20, n_perm=1000)
    report.save("runs/x/02_geometry_diagnostics")   # geometry.json, *.md tables, figures

The same call works for a PartVQ (one row per joint group) and for the generic ResidualVQ
(one row per residual layer, each measured on the whole body). `untrained_control=True`
repeats the alignment on a tokenizer of the same architecture that never trained (random
weights, codebooks initialised from its own encoder outputs as training would start), which
tells how much alignment the architecture alone produces.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from mogeflow.diagnostics.geometry import (
    AlignmentTable,
    CodeInterface,
    ReplacementTable,
    alignment_table,
    code_prototypes,
    replacement_table,
)
from mogeflow.fingerprint import short


def interfaces_of(tokenizer) -> list[CodeInterface]:
    """One `CodeInterface` per codebook of a `FrozenTokenizer` (groups or residual layers)."""
    return [CodeInterface(name, g, tokenizer.codebook(g).cpu().numpy().astype(np.float64),
                          np.asarray(dims))
            for g, (name, dims) in enumerate(zip(tokenizer.group_names, tokenizer.groups,
                                                 strict=True))]


def encode_samples(tokenizer, samples, *, batch_size: int = 64, progress: bool = True
                   ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Normalised features (T_i, D) and codes (T_i/4, G) of each sample, cropped to T_i = 4k."""
    down = tokenizer.downsample
    features, codes = [], []
    for start in tqdm(range(0, len(samples), batch_size), desc="encode", disable=not progress):
        chunk = samples[start:start + batch_size]
        lengths = np.array([s.length // down * down for s in chunk])
        padded = np.zeros((len(chunk), lengths.max(), chunk[0].features.shape[1]), np.float32)
        for i, (s, n) in enumerate(zip(chunk, lengths, strict=True)):
            padded[i, :n] = s.features[:n]
        z = tokenizer.encode(padded, lengths).cpu().numpy()
        norm = tokenizer.normalize(padded).cpu().numpy()
        for i, n in enumerate(lengths):
            features.append(norm[i, :n])
            codes.append(z[i, : n // down])
    return features, codes


def untrained_like(tokenizer, features: list[np.ndarray], *, seed: int = 0):
    """A tokenizer of the same architecture that never trained (see module docstring)."""
    from mogeflow.tokenizer.frozen import FrozenTokenizer, build_tokenizer

    torch.manual_seed(seed)
    model = build_tokenizer(tokenizer.config, tokenizer.partition)
    window = 64
    batch = [x[:window] for x in features if len(x) >= window][:256]
    if not batch:
        raise ValueError(f"need clips of at least {window} frames to initialise the codebooks")
    model.train()
    with torch.no_grad():
        model(torch.as_tensor(np.stack(batch), dtype=torch.float32))
    return FrozenTokenizer(model, tokenizer.normalizer, tokenizer.partition,
                           tokenizer.dataset_fingerprint)


@dataclass
class GeometryReport:
    """Both diagnostics and their controls for one tokenizer on one split."""

    alignment: AlignmentTable
    replacement: ReplacementTable
    untrained_alignment: AlignmentTable | None
    split: str
    clips: int
    tokenizer_kind: str
    tokenizer_fingerprint: str
    dataset_fingerprint: str
    prototypes: list | None = None
    codebooks: list | None = None

    def to_dict(self) -> dict:
        return {"split": self.split, "clips": self.clips, "tokenizer_kind": self.tokenizer_kind,
                "tokenizer_fingerprint": self.tokenizer_fingerprint,
                "dataset_fingerprint": self.dataset_fingerprint,
                "mean_rho": self.alignment.mean_rho,
                "mean_shuffled_rho": self.alignment.mean_shuffled_rho,
                "untrained_mean_rho": (self.untrained_alignment.mean_rho
                                       if self.untrained_alignment else None),
                "replacement_monotone": {
                    c: self.replacement.is_monotone(c, separated=True)
                    for c in ("body_change", "group_change", "window_change")},
                "alignment": self.alignment.to_dict(),
                "replacement": self.replacement.to_dict(),
                "untrained_alignment": (self.untrained_alignment.to_dict()
                                        if self.untrained_alignment else None)}

    def to_markdown(self) -> str:
        parts = [f"### Metric alignment ({self.split}, {self.clips} clips, tokenizer "
                 f"{self.tokenizer_kind} {short(self.tokenizer_fingerprint)})", "",
                 self.alignment.to_markdown(), ""]
        if self.untrained_alignment is not None:
            parts += ["### Control: the same architecture, untrained", "",
                      self.untrained_alignment.to_markdown(), ""]
        parts += ["### Decoder-causal replacement (mean +- 95% half-width)", "",
                  self.replacement.to_markdown()]
        return "\n".join(parts)

    def save(self, out_dir: str | Path, *, name: str = "geometry", figures: bool = True
             ) -> list[Path]:
        """Write NAME.json, NAME.md and (with `figures`) NAME_scatter.png, NAME_replacement.png."""
        from mogeflow.diagnostics import plots

        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        written = [out_dir / f"{name}.json", out_dir / f"{name}.md"]
        written[0].write_text(json.dumps(self.to_dict(), indent=2, default=float) + "\n")
        written[1].write_text(self.to_markdown() + "\n")
        if figures:
            fig = plots.distance_scatter(self.prototypes, self.codebooks, self.alignment)
            written.append(out_dir / f"{name}_scatter.png")
            fig.savefig(written[-1], dpi=110)
            fig = plots.replacement_bars(self.replacement)
            written.append(out_dir / f"{name}_replacement.png")
            fig.savefig(written[-1], dpi=110)
            plots.plt.close("all")
        return written


def diagnose(
    tokenizer,
    dataset,
    split: str = "test",
    *,
    n_min: int = 20,
    n_perm: int = 1000,
    n_boot: int = 1000,
    n_replacements: int = 200,
    untrained_control: bool = True,
    seed: int = 0,
    progress: bool = True,
) -> GeometryReport:
    """Both diagnostics on `dataset.split(split)` ("test", "val", "train" or "real").

    Args:
        tokenizer: a `FrozenTokenizer` (PartVQ or ResidualVQ).
        dataset: a `MotionDataset`.
        n_min: minimum occurrences for a code to be supported.
        n_perm: permutations of the shuffled control.
        n_boot: bootstrap resamples for rho's 95% interval.
        n_replacements: (clip, group, step) sites of the replacement experiment.
    """
    samples = dataset.split(split)
    if not samples:
        raise ValueError(f"split {split!r} of {dataset.path} has no samples")
    features, codes = encode_samples(tokenizer, samples, progress=progress)
    interfaces = interfaces_of(tokenizer)
    alignment = alignment_table(features, codes, interfaces, n_min=n_min, n_perm=n_perm,
                                n_boot=n_boot, seed=seed)
    replacement = replacement_table(tokenizer.decode, tokenizer.normalize, codes, interfaces,
                                    skeleton=tokenizer.skeleton.name, n_samples=n_replacements,
                                    downsample=tokenizer.downsample, seed=seed)
    untrained = None
    if untrained_control:
        control = untrained_like(tokenizer, features, seed=seed)
        _, control_codes = encode_samples(control, samples, progress=False)
        untrained = alignment_table(features, control_codes, interfaces_of(control),
                                    n_min=n_min, n_perm=n_perm, n_boot=n_boot, seed=seed)
    return GeometryReport(
        alignment=alignment, replacement=replacement, untrained_alignment=untrained,
        split=split, clips=len(samples), tokenizer_kind=tokenizer.kind,
        tokenizer_fingerprint=tokenizer.fingerprint,
        dataset_fingerprint=dataset.fingerprint,
        prototypes=[code_prototypes(features, codes, i, n_min=n_min) for i in interfaces],
        codebooks=[i.codebook for i in interfaces])
