"""Matplotlib figures of a partition: similarity heat map with dendrogram, grouped skeleton."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from scipy.cluster.hierarchy import dendrogram

from mogeflow.motion.skeleton import get_skeleton
from mogeflow.tokenizer.partition import Partition


def _rest_positions(skeleton) -> np.ndarray:
    """(J, 3) rest-pose joint positions: offsets accumulated down the tree."""
    pos = np.zeros((skeleton.num_joints, 3))
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            pos[j] = pos[p] + skeleton.rest_offsets[j]
    return pos


def similarity_figure(partition: Partition) -> plt.Figure:
    """Joint similarity heat map, rows/columns in dendrogram order, dendrogram on top."""
    if partition.similarity is None or partition.linkage is None:
        raise ValueError(f"partition ({partition.method}) holds no similarity matrix; only a "
                         f"data-derived partition can be plotted this way")
    skel = get_skeleton(partition.skeleton)
    sim = np.asarray(partition.similarity)
    fig = plt.figure(figsize=(7, 8))
    ax_d = fig.add_axes([0.2, 0.78, 0.65, 0.17])
    tree = dendrogram(np.asarray(partition.linkage), ax=ax_d, no_labels=True,
                      color_threshold=0, above_threshold_color="k")
    ax_d.set_axis_off()
    ax_d.set_title("joint similarity (max |lagged corr|) and average-linkage tree")
    order = tree["leaves"]
    ax = fig.add_axes([0.2, 0.1, 0.65, 0.67])
    im = ax.imshow(sim[np.ix_(order, order)], vmin=0, vmax=1, cmap="viridis")
    labels = partition.group_of_joint()
    names = [f"{skel.joint_names[j]} [{labels[j]}]" for j in order]
    ax.set_xticks(range(len(order)), names, rotation=90, fontsize=7)
    ax.set_yticks(range(len(order)), names, fontsize=7)
    fig.colorbar(im, cax=fig.add_axes([0.87, 0.1, 0.03, 0.67]))
    return fig


def skeleton_groups_figure(partition: Partition) -> plt.Figure:
    """Rest-pose skeleton (front view) with every joint and bone coloured by its group."""
    skel = get_skeleton(partition.skeleton)
    pos = _rest_positions(skel)
    labels = partition.group_of_joint()
    colors = plt.get_cmap("tab10")(np.arange(partition.num_groups) % 10)
    fig, ax = plt.subplots(figsize=(4.5, 6))
    for j, p in enumerate(skel.parents):
        if p >= 0:
            ax.plot(pos[[p, j], 0], pos[[p, j], 1], color=colors[labels[j]], lw=3)
    for g, name in enumerate(partition.names):
        members = partition.joints[g]
        ax.scatter(pos[members, 0], pos[members, 1], color=colors[g], s=40, label=name, zorder=3)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.set_title(f"{partition.num_groups} groups ({partition.method})")
    fig.tight_layout()
    return fig


def save_partition_plots(partition: Partition, out_dir: str | Path) -> list[Path]:
    """Write partition_skeleton.png (and partition_similarity.png when data-derived)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = {"partition_skeleton.png": skeleton_groups_figure(partition)}
    if partition.similarity is not None and partition.linkage is not None:
        figures["partition_similarity.png"] = similarity_figure(partition)
    paths = []
    for name, fig in figures.items():
        fig.savefig(out_dir / name, dpi=100, bbox_inches="tight")
        plt.close(fig)
        paths.append(out_dir / name)
    return paths


def code_usage_figure(histograms: list[list[int]], names: list[str]) -> plt.Figure:
    """One panel per codebook: entry counts sorted high to low, with the share in use."""
    cols = min(3, len(names))
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.6 * rows), squeeze=False)
    for ax, counts, name in zip(axes.flat, histograms, names, strict=False):
        counts = np.sort(np.asarray(counts))[::-1]
        ax.bar(np.arange(len(counts)), counts, width=1.0)
        ax.set_title(f"{name}: {np.mean(counts > 0):.0%} used", fontsize=9)
        ax.set_xlabel("entries (sorted)")
    for ax in axes.flat[len(names):]:
        ax.set_axis_off()
    fig.tight_layout()
    return fig


def reconstruction_figure(original: np.ndarray, reconstructed: np.ndarray, *, title: str = "",
                          frames: int = 5, skeleton: str = "humanml3d") -> plt.Figure:
    """Skeleton frames (side view, x-y) of a clip (top) and its reconstruction (bottom).

    original, reconstructed: (T, J, 3) joint positions.
    """
    skel = get_skeleton(skeleton)
    picks = np.linspace(0, len(original) - 1, frames).round().astype(int)
    fig, axes = plt.subplots(2, frames, figsize=(2 * frames, 4.4), squeeze=False)
    lo = np.minimum(original.min((0, 1)), reconstructed.min((0, 1)))
    hi = np.maximum(original.max((0, 1)), reconstructed.max((0, 1)))
    for row, (joints, label) in enumerate(((original, "original"),
                                          (reconstructed, "reconstruction"))):
        for col, t in enumerate(picks):
            ax = axes[row, col]
            for j, p in enumerate(skel.parents):
                if p >= 0:
                    ax.plot(joints[t, [p, j], 2], joints[t, [p, j], 1],
                            color="C0" if row == 0 else "C3", lw=2)
            ax.set_xlim(lo[2] - 0.2, hi[2] + 0.2)
            ax.set_ylim(lo[1] - 0.1, hi[1] + 0.1)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if col == 0:
                ax.set_ylabel(label)
            if row == 0:
                ax.set_title(f"frame {t}", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig
