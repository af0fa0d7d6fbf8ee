"""`collate_padded`: variable-length items -> a padded batch with a validity mask."""

from __future__ import annotations

import torch


def collate_padded(items: list[dict], pad_to: int | None = None) -> dict:
    """Stack items of `TextMotionDataset` / `WindowDataset` into one batch.

    Args:
        items: dicts with "features" (T_i, D) tensors; optional "caption", "tokens", "name".
        pad_to: pad every sequence to this many frames (196 for the standard protocol);
            None pads to the longest item of the batch.

    Returns:
        {"features": (B, T, D) zero-padded, "mask": (B, T) bool, True on real frames,
         "lengths": (B,) int64, and, where the items have them, "captions": list[str],
         "tokens": list[list[str]], "names": list[str]}.
    """
    if not items:
        raise ValueError("cannot collate an empty batch")
    lengths = torch.tensor([len(it["features"]) for it in items], dtype=torch.int64)
    longest = int(lengths.max())
    frames = longest if pad_to is None else pad_to
    if longest > frames:
        raise ValueError(f"an item has {longest} frames, more than pad_to={pad_to}; raise "
                         "pad_to or crop the items")
    first = items[0]["features"]
    features = first.new_zeros((len(items), frames, first.shape[-1]))
    for b, it in enumerate(items):
        features[b, :len(it["features"])] = it["features"]
    batch = {"features": features,
             "mask": torch.arange(frames)[None, :] < lengths[:, None],
             "lengths": lengths}
    for key, out in (("caption", "captions"), ("tokens", "tokens"), ("name", "names")):
        if all(key in it for it in items):
            batch[out] = [it[key] for it in items]
    return batch
