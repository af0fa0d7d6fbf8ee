"""`FrozenTokenizer`: the trained tokenizer as a read-only artifact, the interface all else uses.

Axis letters: B batch, T frames, T' = T / 4 latent steps, G codebooks (P joint groups for
PartVQ, L residual layers for ResidualVQ), d code dimension, K entries, D feature dims.

Inputs and outputs are RAW (unnormalised) features: the tokenizer normalises inside with the
statistics it was trained with, so callers cannot pair it with the wrong normalisation.
`normalize` / `denormalize` are offered for callers who need the tokenizer's own space.

On disk (`save(dir)` / `load(dir)`):

    config.json             TokenizerConfig + skeleton, dataset fingerprint, normaliser variant
    weights.safetensors     encoder(s), codebooks, decoder
    normalization.safetensors   mean, std (D,) as used (tokenizer variant)
    partition.json          the joint groups (PartVQ only)
    fingerprint.json        sha256 of every file above and of them all: the tokenizer's
                            fingerprint; `load` refuses a folder whose files do not match
                            (`mogeflow.fingerprint`, as for every saved artifact)

Code exports (`export_codes` / `load_codes`) are sealed the same way, as one `.npz` archive
(readable by `numpy.load`) of .npy arrays plus their fingerprint.json.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from mogeflow.configs import config_to_dict
from mogeflow.fingerprint import (
    check_fingerprint,
    content_fingerprint,
    json_file,
    npy_file,
    read_artifact,
    safetensors_file,
    short,
    write_artifact,
)
from mogeflow.motion.features import Normalizer
from mogeflow.motion.skeleton import get_skeleton
from mogeflow.tokenizer.base import CodebookTokenizer
from mogeflow.tokenizer.config import TokenizerConfig
from mogeflow.tokenizer.partition import PARTITION_FILE, Partition
from mogeflow.tokenizer.partvq import PartVQ
from mogeflow.tokenizer.residual_vq import ResidualVQ

PAD_CODE = -1
KIND = "frozen tokenizer"
TOKENIZER_FORMAT = "mogeflow-tokenizer-2"
CODES_KIND = "code export"
CODES_FORMAT = "mogeflow-codes-2"


def build_tokenizer(config: TokenizerConfig, partition: Partition | None) -> CodebookTokenizer:
    """A fresh PartVQ (needs the partition) or ResidualVQ for `config`."""
    if config.kind == "partvq":
        if partition is None:
            raise ValueError("a PartVQ tokenizer needs a partition (joint groups)")
        return PartVQ(config, partition.dims)
    return ResidualVQ(config)


class FrozenTokenizer:
    """A trained tokenizer with every parameter frozen; every method runs under no_grad.

    Args:
        model: a trained PartVQ / ResidualVQ.
        normalizer: the statistics the model was trained with (tokenizer variant).
        partition: the joint groups (PartVQ), None for ResidualVQ.
        dataset_fingerprint: fingerprint of the dataset it was trained on.
    """

    def __init__(self, model: CodebookTokenizer, normalizer: Normalizer,
                 partition: Partition | None, dataset_fingerprint: str):
        self.model = model.eval()
        self.model.requires_grad_(False)
        self.normalizer = normalizer
        self.partition = partition
        self.dataset_fingerprint = dataset_fingerprint
        self.skeleton = get_skeleton(model.config.skeleton)
        self._fingerprint: str | None = None

    # ------------------------------------------------------------------ description
    @property
    def config(self) -> TokenizerConfig:
        return self.model.config

    @property
    def kind(self) -> str:
        return self.config.kind

    @property
    def num_groups(self) -> int:
        """G: joint groups (PartVQ) or residual layers (ResidualVQ)."""
        return self.model.num_codebooks

    @property
    def code_dim(self) -> int:
        return self.config.code_dim

    @property
    def num_codes(self) -> int:
        return self.config.num_codes

    @property
    def downsample(self) -> int:
        return self.model.downsample

    @property
    def group_names(self) -> list[str]:
        if self.partition is not None:
            return list(self.partition.names)
        return [f"layer{i}" for i in range(self.num_groups)]

    @property
    def groups(self) -> list[list[int]]:
        """Feature dims each codebook's encoder reads (every dim for each residual layer)."""
        if self.partition is not None:
            return [list(d) for d in self.partition.dims]
        return [list(range(self.config.feature_dim))] * self.num_groups

    @property
    def device(self) -> torch.device:
        return self.model.codebook(0).device

    def to(self, device: str | torch.device) -> FrozenTokenizer:
        self.model.to(device)
        return self

    def __repr__(self) -> str:
        return (f"FrozenTokenizer(kind={self.kind!r}, groups={self.group_names}, "
                f"K={self.num_codes}, d={self.code_dim}, fingerprint={short(self.fingerprint)!r},"
                f" dataset={short(self.dataset_fingerprint)!r})")

    # ------------------------------------------------------------------ tensors
    def _tensor(self, x, dtype=torch.float32) -> torch.Tensor:
        if isinstance(x, np.ndarray):
            x = torch.tensor(x)  # a copy: dataset tables are read-only views
        return torch.as_tensor(x).to(self.device, dtype)

    def normalize(self, features) -> torch.Tensor:
        """(..., D) raw -> the tokenizer's normalised space."""
        return self.normalizer.normalize(self._tensor(features))

    def denormalize(self, features) -> torch.Tensor:
        """(..., D) tokenizer-normalised -> raw."""
        return self.normalizer.denormalize(self._tensor(features))

    def codebook(self, g: int) -> torch.Tensor:
        """(K, d) entries of codebook g (a group, or a residual layer)."""
        if not 0 <= g < self.num_groups:
            raise IndexError(f"codebook {g} out of range; this tokenizer has {self.num_groups}")
        return self.model.codebook(g).detach()

    @torch.no_grad()
    def encode(self, features, lengths=None) -> torch.Tensor:
        """(B, T, D) RAW features -> codes (B, T/4, G) long.

        T must be a multiple of 4. With `lengths` (B,) each sequence is encoded on its own
        first `length` frames (padding never leaks into its codes); a sequence has
        length // 4 code steps (a length that is not a multiple of 4 loses its last frames,
        with a warning) and the steps after those hold `PAD_CODE` (-1).
        """
        x = self._tensor(features)
        self._check_features(x)
        b, t, _ = x.shape
        if lengths is None:
            return self.model.quantize(self.normalize(x)).codes
        lengths = torch.as_tensor(lengths).long().cpu()
        if lengths.shape != (b,) or lengths.min() < self.downsample or lengths.max() > t:
            raise ValueError(f"lengths must be (B,)={b} values in {self.downsample}..{t}, got "
                             f"{lengths.tolist()}")
        if (lengths % self.downsample).any():
            warnings.warn(f"lengths {lengths.tolist()} are not all multiples of "
                          f"{self.downsample}; the last length % {self.downsample} frames of "
                          "those sequences are not encoded", stacklevel=2)
        steps = lengths // self.downsample
        codes = torch.full((b, t // self.downsample, self.num_groups), PAD_CODE,
                           dtype=torch.long, device=self.device)
        for s in steps.unique().tolist():
            rows = (steps == s).nonzero().flatten().to(self.device)
            part = self.normalize(x[rows, :s * self.downsample])
            codes[rows, :s] = self.model.quantize(part).codes
        return codes

    @torch.no_grad()
    def embed(self, codes) -> torch.Tensor:
        """(B, T', G) long codes -> (B, T', G, d) codebook vectors (`PAD_CODE` -> zeros)."""
        codes = self._tensor(codes, torch.long)
        pad = codes == PAD_CODE
        out = self.model.embed(codes.masked_fill(pad, 0))
        return out.masked_fill(pad[..., None], 0.0)

    @torch.no_grad()
    def project(self, states) -> torch.Tensor:
        """(..., G, d) continuous states -> (..., G) codes: each group's component to the
        nearest entry of that group's own codebook."""
        return self.model.project(self._tensor(states))

    @torch.no_grad()
    def decode(self, x) -> torch.Tensor:
        """Codes (B, T', G) long or embeddings (B, T', G, d) float -> (B, T, D) RAW features."""
        x = torch.as_tensor(x)
        emb = self.embed(x) if not x.is_floating_point() else self._tensor(x)
        if emb.ndim != 4 or emb.shape[-2:] != (self.num_groups, self.code_dim):
            raise ValueError(f"decode takes codes (B, T', {self.num_groups}) or embeddings "
                             f"(B, T', {self.num_groups}, {self.code_dim}); got "
                             f"{tuple(x.shape)} {x.dtype}")
        return self.denormalize(self.model.decode(emb))

    @torch.no_grad()
    def reconstruct(self, features, lengths=None) -> torch.Tensor:
        """(B, T, D) raw -> decode(encode(...)) raw; frames past length // 4 * 4 are zero."""
        x = self._tensor(features)
        codes = self.encode(x, lengths)
        out = self.decode(codes)
        if lengths is not None:
            valid = codes[..., 0] != PAD_CODE
            out = out * valid.repeat_interleave(self.downsample, 1)[..., None]
        return out

    def _check_features(self, x: torch.Tensor) -> None:
        d = self.config.feature_dim
        if x.ndim != 3 or x.shape[-1] != d:
            raise ValueError(f"features must be (B, T, {d}) raw {self.skeleton.name} features, "
                             f"got {tuple(x.shape)}")
        if x.shape[1] % self.downsample or x.shape[1] == 0:
            raise ValueError(f"T={x.shape[1]} frames must be a positive multiple of "
                             f"{self.downsample}; pad (and pass lengths) or crop")

    # ------------------------------------------------------------------ artifact
    def artifact_files(self) -> dict[str, bytes]:
        """The artifact's files (see module docstring), without their fingerprint record."""
        meta = {"config": config_to_dict(self.config),
                "dataset_fingerprint": self.dataset_fingerprint,
                "normalization": self.normalizer.variant}
        stats = {"mean": torch.from_numpy(np.asarray(self.normalizer.mean, np.float32)),
                 "std": torch.from_numpy(np.asarray(self.normalizer.std, np.float32))}
        files = {"config.json": json_file(meta),
                 "weights.safetensors": safetensors_file(self.model.state_dict()),
                 "normalization.safetensors": safetensors_file(stats)}
        if self.partition is not None:
            files[PARTITION_FILE] = json_file(self.partition.to_dict())
        return files

    @property
    def fingerprint(self) -> str:
        """sha256 over the artifact's files (config, weights, normalisation, partition)."""
        if self._fingerprint is None:
            self._fingerprint = content_fingerprint(self.artifact_files())[0]
        return self._fingerprint

    def save(self, directory: str | Path) -> Path:
        """Write the artifact folder (see module docstring) atomically; returns it."""
        self._fingerprint = write_artifact(directory, self.artifact_files(), kind=KIND,
                                           format=TOKENIZER_FORMAT)
        return Path(directory)

    @classmethod
    def load(cls, directory: str | Path, device: str | torch.device = "cpu",
             expected_fingerprint: str | None = None) -> FrozenTokenizer:
        """Read a folder written by `save`, verifying every file against fingerprint.json.

        Raises `FingerprintMismatch` when a file was altered (naming it), or when
        `expected_fingerprint` is given and differs (e.g. a prior built on another tokenizer);
        `ArtifactError` when a file is corrupt or from another mogeflow version.
        """
        art = read_artifact(directory, kind=KIND, format=TOKENIZER_FORMAT,
                            writer="FrozenTokenizer.save")
        if expected_fingerprint is not None:
            check_fingerprint(expected_fingerprint, art.fingerprint, what="tokenizer",
                              expected_from="the caller", actual_from=str(directory))
        meta = art.json("config.json")
        config = art.config(TokenizerConfig, meta, "config", "config.json")
        partition = (Partition.from_dict(art.json(PARTITION_FILE),
                                         source=art.where(PARTITION_FILE))
                     if art.has(PARTITION_FILE) else None)
        model = build_tokenizer(config, partition)
        art.load_state(model, art.tensors("weights.safetensors"), "weights.safetensors")
        stats = art.tensors("normalization.safetensors")
        for key in ("mean", "std"):
            art.field(stats, key, "normalization.safetensors")
        normalizer = Normalizer(mean=stats["mean"].numpy(), std=stats["std"].numpy(),
                                variant=art.field(meta, "normalization", "config.json"))
        out = cls(model.to(device), normalizer, partition,
                  art.field(meta, "dataset_fingerprint", "config.json"))
        out._fingerprint = art.fingerprint
        return out

    # ------------------------------------------------------------------ code export
    @torch.no_grad()
    def export_codes(self, dataset, split: str, path: str | Path, *, batch_size: int = 64,
                     progress: bool = True) -> Path:
        """Write the code sequences of every sample of `dataset.split(split)` to an npz.

        Each sample is cropped to its first length // 4 * 4 frames and encoded on its own.
        The file records this tokenizer's and the dataset's fingerprints; read it with
        `load_codes`.
        """
        if Path(path).suffix != ".npz":
            raise ValueError(f"a code export is an .npz archive; got the path {path}")
        check_fingerprint(self.dataset_fingerprint, dataset.fingerprint, what="dataset",
                          expected_from=f"tokenizer {short(self.fingerprint)}",
                          actual_from=f"dataset {dataset.name}")
        samples = dataset.split(split)
        if not samples:
            raise ValueError(f"split {split!r} of {dataset.name} has no samples to encode")
        steps = np.array([s.length // self.downsample for s in samples])
        codes_of: list[np.ndarray | None] = [None] * len(samples)
        order = np.argsort(steps, kind="stable")
        bar = tqdm(total=len(samples), desc=f"encode {split}", disable=not progress)
        for s in np.unique(steps):
            idx = order[steps[order] == s]
            for start in range(0, len(idx), batch_size):
                chunk = idx[start:start + batch_size]
                x = np.stack([samples[i].features[:s * self.downsample] for i in chunk])
                codes = self.encode(x).cpu().numpy().astype(np.int16)
                for i, c in zip(chunk, codes, strict=True):
                    codes_of[i] = c
                bar.update(len(chunk))
        bar.close()
        offsets = np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)
        arrays = {"names": np.array([s.name for s in samples]),
                  "codes": np.concatenate(codes_of), "offsets": offsets,
                  "frames": steps * self.downsample, "split": np.array(split),
                  "tokenizer_fingerprint": np.array(self.fingerprint),
                  "dataset_fingerprint": np.array(dataset.fingerprint),
                  "group_names": np.array(self.group_names)}
        write_artifact(path, {f"{k}.npy": npy_file(v) for k, v in arrays.items()},
                       kind=CODES_KIND, format=CODES_FORMAT)
        return Path(path)


@dataclass
class CodeExport:
    """Code sequences of one split, as `FrozenTokenizer.export_codes` wrote them.

    Attributes:
        names: (N,) sample names (`MotionSample.name`).
        codes: list of N (T'_i, G) int64 arrays.
        frames: (N,) frames each sequence covers (T'_i * 4).
    """

    names: list[str]
    codes: list[np.ndarray]
    frames: np.ndarray
    split: str
    tokenizer_fingerprint: str
    dataset_fingerprint: str
    group_names: list[str]


def load_codes(path: str | Path, tokenizer: FrozenTokenizer | None = None) -> CodeExport:
    """Read an export (verified against its fingerprint record); with `tokenizer`, refuse one
    written by a different tokenizer."""
    art = read_artifact(path, kind=CODES_KIND, format=CODES_FORMAT,
                        writer="FrozenTokenizer.export_codes")
    z = {name[:-len(".npy")]: art.array(name) for name in art.files}
    for key in ("names", "codes", "offsets", "frames", "split", "tokenizer_fingerprint",
                "dataset_fingerprint", "group_names"):
        art.field(z, key, f"{key}.npy")
    offsets, flat = z["offsets"], z["codes"].astype(np.int64)
    out = CodeExport(names=[str(n) for n in z["names"]],
                     codes=[flat[a:b] for a, b in zip(offsets[:-1], offsets[1:], strict=True)],
                     frames=z["frames"], split=str(z["split"]),
                     tokenizer_fingerprint=str(z["tokenizer_fingerprint"]),
                     dataset_fingerprint=str(z["dataset_fingerprint"]),
                     group_names=[str(n) for n in z["group_names"]])
    if tokenizer is not None:
        check_fingerprint(out.tokenizer_fingerprint, tokenizer.fingerprint, what="tokenizer",
                          expected_from=f"code export {path}", actual_from="the given tokenizer")
    return out
