"""What a prior trains on: the frozen tokenizer's code sequences of a split with their captions.

`code_caption_sets` is the one way to get them: it exports the codes of each split once (into a
folder, main process only under DDP) and joins them with the dataset's captions.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch.distributed as dist

from mogeflow.fingerprint import check_fingerprint
from mogeflow.training import is_main


@dataclass
class CodeCaptionSet:
    """Code sequences of a split with their captions (what the prior trains on).

    Attributes:
        names: sample names.
        codes: per sample (T_i / 4, P) int64 tokenizer codes.
        captions: per sample, its captions (at least one each).
    """

    names: list[str]
    codes: list[np.ndarray]
    captions: list[list[str]]

    def __post_init__(self) -> None:
        if not (len(self.names) == len(self.codes) == len(self.captions)) or not self.names:
            raise ValueError(f"CodeCaptionSet needs equal, non-empty names/codes/captions, got "
                             f"{len(self.names)}/{len(self.codes)}/{len(self.captions)}")
        empty = [n for n, c in zip(self.names, self.captions, strict=True) if not c]
        if empty:
            raise ValueError(f"samples without captions: {empty[:5]} ({len(empty)} in all)")

    def __len__(self) -> int:
        return len(self.names)

    @classmethod
    def from_export(cls, codes_path: str | Path, dataset, tokenizer) -> CodeCaptionSet:
        """Codes from `FrozenTokenizer.export_codes` joined with the dataset's captions.

        Refuses an export written by another tokenizer or for another dataset.
        """
        from mogeflow.tokenizer.frozen import load_codes

        export = load_codes(codes_path, tokenizer)
        check_fingerprint(export.dataset_fingerprint, dataset.fingerprint, what="dataset",
                          expected_from=f"code export {codes_path}",
                          actual_from=f"dataset {dataset.name}")
        texts = {s.name: s.texts for s in dataset.split(export.split)}
        missing = [n for n in export.names if n not in texts]
        if missing:
            raise ValueError(f"code export {codes_path} names {len(missing)} samples that "
                             f"split {export.split!r} of {dataset.name} lacks: {missing[:5]}")
        return cls(list(export.names), list(export.codes), [texts[n] for n in export.names])

    @property
    def latent_lengths(self) -> np.ndarray:
        return np.array([len(c) for c in self.codes], dtype=np.int64)

    def all_captions(self) -> list[str]:
        return sorted({c for caps in self.captions for c in caps})


def code_caption_sets(tokenizer, dataset, codes_dir: str | Path,
                      splits: tuple[str, ...] = ("train", "val"), *,
                      progress: bool = True) -> list[CodeCaptionSet]:
    """One `CodeCaptionSet` per split, exporting `<codes_dir>/<split>.npz` when it is missing.

    An export from another tokenizer or dataset in `codes_dir` is refused (`FingerprintMismatch`),
    not overwritten. Under torchrun rank 0 exports while the others wait.
    """
    codes_dir = Path(codes_dir)
    if is_main():
        for split in splits:
            path = codes_dir / f"{split}.npz"
            if not path.is_file():
                tokenizer.export_codes(dataset, split, path, progress=progress)
    if dist.is_available() and dist.is_initialized():
        dist.barrier()
    return [CodeCaptionSet.from_export(codes_dir / f"{split}.npz", dataset, tokenizer)
            for split in splits]
