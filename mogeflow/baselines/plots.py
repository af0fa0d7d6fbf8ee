"""Bar charts of a comparison result (`run_comparison`) with their 95% intervals."""

from __future__ import annotations

import matplotlib.pyplot as plt

PANELS = (("R@3", "R@3 (higher is better)"), ("FID", "FID (lower is better)"),
          ("MM-Dist", "MM-Dist (lower is better)"),
          ("attribute acc.", "attribute accuracy (higher is better)"))


def comparison_figure(result: dict, split: str = "test", panels=PANELS) -> plt.Figure:
    """One bar chart per metric: a bar per row (mean) with its 95% half-width as error bar.

    `panels`: (metric, title) pairs; "attribute acc." reads the attribute checks.
    """
    part = result["splits"][split]
    rows = list(part["summary"])
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.8))
    for ax, (metric, title) in zip(axes, panels, strict=True):
        source = part.get("attributes", {}) if metric == "attribute acc." else {
            row: values.get(metric) for row, values in part["summary"].items()}
        shown = [r for r in rows if source.get(r) is not None]
        means = [source[r]["mean"] for r in shown]
        errors = [source[r]["half_width"] for r in shown]
        ax.bar(range(len(shown)), means, yerr=errors, capsize=3,
               color=[f"C{rows.index(r)}" for r in shown])
        ax.set_xticks(range(len(shown)), shown, rotation=45, ha="right", fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"{result['preset']['name']} preset, {split} split "
                 f"(mean and 95% half-width)", fontsize=11)
    fig.tight_layout()
    return fig
