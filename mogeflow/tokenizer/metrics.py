"""Reconstruction and codebook statistics of a tokenizer (tensors in, numbers out)."""

from __future__ import annotations

import torch

from mogeflow.motion.features import joints_from_features
from mogeflow.motion.skeleton import Skeleton, get_skeleton


def mpjpe_mm(pred: torch.Tensor, target: torch.Tensor, skeleton: str | Skeleton = "humanml3d",
             mask: torch.Tensor | None = None) -> tuple[float, float]:
    """Mean per-joint position error in millimetres of joints recovered from raw features.

    Args:
        pred, target: (B, T, D) UNNORMALISED features.
        mask: (B, T) bool valid frames (all frames when None).
    Returns:
        (global, root_aligned): the error of the recovered world positions, and of the
        positions relative to the root joint (trajectory drift removed).
    """
    skel = get_skeleton(skeleton)
    jp = joints_from_features(pred.float(), skel)
    jt = joints_from_features(target.float(), skel)
    err_global = (jp - jt).norm(dim=-1)
    err_local = ((jp - jp[..., :1, :]) - (jt - jt[..., :1, :])).norm(dim=-1)
    weight = (torch.ones(jp.shape[:2], device=jp.device) if mask is None else mask.float())
    denom = weight.sum().clamp_min(1.0) * skel.num_joints
    scale = 1000.0 * skel.unit_scale
    glob = float((err_global * weight[..., None]).sum() / denom) * scale
    local = float((err_local * weight[..., None]).sum() / denom) * scale
    return glob, local


def code_statistics(codes: torch.Tensor, num_codes: int) -> dict[str, list[float]]:
    """Per-codebook usage of (N, G) codes: fraction used, perplexity, dead entries, histogram."""
    codes = codes.reshape(-1, codes.shape[-1]).long().cpu()
    usage, perplexity, dead, hist = [], [], [], []
    for g in range(codes.shape[1]):
        counts = torch.bincount(codes[:, g], minlength=num_codes).double()
        prob = counts / counts.sum().clamp_min(1.0)
        used = int((counts > 0).sum())
        usage.append(used / num_codes)
        dead.append(num_codes - used)
        perplexity.append(float(torch.exp(-(prob * prob.clamp_min(1e-12).log()).sum())))
        hist.append(counts.long().tolist())
    return {"usage": usage, "perplexity": perplexity, "dead_codes": dead, "histogram": hist}


@torch.no_grad()
def reconstruction_report(tokenizer, clips: list, *, batch_size: int = 64) -> dict:
    """Round-trip quality of a `FrozenTokenizer` over raw clips (each (T_i, D)).

    Each clip is cropped to its first T_i // 4 * 4 frames and encoded alone (clips of one
    length share a batch). Returns frame-weighted MPJPE in mm (global and root-aligned),
    feature L1 in the tokenizer's normalised space, and the code statistics over all clips.
    """
    unit = tokenizer.downsample
    steps = [len(c) // unit for c in clips]
    by_steps: dict[int, list[int]] = {}
    for i, s in enumerate(steps):
        if s > 0:
            by_steps.setdefault(s, []).append(i)
    frames = err_g = err_l = l1 = 0.0
    codes = []
    for s, idx in sorted(by_steps.items()):
        for start in range(0, len(idx), batch_size):
            chunk = idx[start:start + batch_size]
            # a copy: the clips are read-only views of the split cache, which torch refuses
            # to share (it warns once per process, i.e. once per notebook)
            x = torch.stack([torch.tensor(clips[i][:s * unit], dtype=torch.float32)
                             for i in chunk]).to(tokenizer.device)
            c = tokenizer.encode(x)
            recon = tokenizer.decode(c)
            n = x.shape[0] * x.shape[1]
            g, loc = mpjpe_mm(recon, x, tokenizer.skeleton)
            err_g, err_l = err_g + g * n, err_l + loc * n
            l1 += float((tokenizer.normalize(recon) - tokenizer.normalize(x)).abs().mean()) * n
            frames += n
            codes.append(c.reshape(-1, c.shape[-1]))
    if frames == 0:
        raise ValueError(f"no clip has at least {unit} frames to reconstruct")
    stats = code_statistics(torch.cat(codes), tokenizer.num_codes)
    return {"clips": sum(len(v) for v in by_steps.values()), "frames": int(frames),
            "mpjpe_mm": err_g / frames, "mpjpe_root_aligned_mm": err_l / frames,
            "feature_l1": l1 / frames, **stats}
