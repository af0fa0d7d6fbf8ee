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
