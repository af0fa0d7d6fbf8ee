"""Figures for the geometry diagnostics: distance scatter per group, replacement bars."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mogeflow.diagnostics.geometry import (  # noqa: E402
    REPLACEMENTS,
    AlignmentTable,
    Prototypes,
    ReplacementTable,
    _pair_distances,
)


def distance_scatter(prototypes: list[Prototypes], codebooks: list[np.ndarray],
                     table: AlignmentTable, *, max_points: int = 3000, seed: int = 0
                     ) -> plt.Figure:
    """Codebook vs prototype pair distances per group, with one shuffled control cloud.

    Args:
        prototypes: per group, from `code_prototypes`.
        codebooks: per group, the full (K, d) codebook.
        table: the alignment table (for the rho in each title).
    """
    rng = np.random.default_rng(seed)
    n = len(prototypes)
    cols = min(3, n)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.6 * rows), squeeze=False)
    for ax, proto, book, row in zip(axes.flat, prototypes, codebooks, table.rows, strict=False):
        m = len(proto.supported)
        if m < 3:
            ax.set_title(f"{proto.interface}: {m} supported codes")
            ax.axis("off")
            continue
        iu = np.triu_indices(m, 1)
        d_code = _pair_distances(book[proto.supported])[iu]
        d_motion = _pair_distances(proto.prototypes)
        perm = rng.permutation(m)
        d_shuffled = d_motion[np.ix_(perm, perm)][iu]
        d_motion = d_motion[iu]
        pick = rng.choice(len(d_code), min(max_points, len(d_code)), replace=False)
        ax.scatter(d_code[pick], d_shuffled[pick], s=3, alpha=0.25, color="0.6",
                   label="shuffled control", rasterized=True)
        ax.scatter(d_code[pick], d_motion[pick], s=3, alpha=0.35, color="tab:blue",
                   label="codes", rasterized=True)
        ax.set_title(f"{proto.interface}\nrho={row.rho:.2f} (shuffled "
                     f"{row.shuffled_rho_mean:+.2f}), {m}/{proto.codebook_size} codes",
                     fontsize=10)
        ax.set_xlabel("codebook distance")
        ax.set_ylabel("prototype distance")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(loc="upper left", markerscale=4, fontsize=8)
    fig.tight_layout()
    return fig


def replacement_bars(table: ReplacementTable) -> plt.Figure:
    """Mean decoded change per replacement rank with 95% intervals, one panel per measure."""
    measures = [("code_distance", "code distance"), ("body_change", "whole-body change"),
                ("group_change", "group-dims change"), ("window_change", "window change"),
                ("joint_change_mm", "joint change in window (mm)")]
    fig, axes = plt.subplots(1, len(measures), figsize=(3.2 * len(measures), 3.2))
    colors = ["tab:green", "tab:orange", "tab:red", "0.5"]
    for ax, (key, label) in zip(axes, measures, strict=True):
        rows = [table.row(r) for r in REPLACEMENTS]
        ax.bar(range(len(rows)), [getattr(r, key) for r in rows],
               yerr=[getattr(r, key + "_hw") for r in rows], color=colors, capsize=3)
        ax.set_xticks(range(len(rows)), [r.replacement for r in rows], rotation=30)
        ax.set_title(label, fontsize=10)
    fig.tight_layout()
    return fig
