"""Training curves of any trainer's history (the records `fit` logs), one figure for all.

Each trainer names its panels (`HISTORY_PANELS` beside its task); validation keys (`val_*`) are
drawn as points over the per-step training curves.
"""

from __future__ import annotations

import matplotlib.pyplot as plt

from mogeflow.training.history import Panel


def history_figure(history: list[dict], panels: tuple[Panel, ...]) -> plt.Figure:
    """One panel per `Panel`; a key no record holds is left out of its panel's legend.

    Raises ValueError when no panel's keys occur in `history` (a wrong panel set or an empty
    run), since an empty figure would look like a run that learnt nothing.
    """
    present = {k for r in history for k in r}
    if not any(k in present for p in panels for k in p.keys):
        raise ValueError(f"none of the panels' keys {[p.keys for p in panels]} occur in the "
                         f"history (its keys: {sorted(present)})")
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.5), squeeze=False)
    for ax, panel in zip(axes[0], panels, strict=True):
        for key in panel.keys:
            rows = [r for r in history if isinstance(r.get(key), int | float)]
            if not rows:
                continue
            style = "o-" if key.startswith("val_") else "-"
            ax.plot([r["step"] for r in rows], [r[key] for r in rows], style, label=key,
                    markersize=4)
        ax.set(xlabel="step", ylabel=panel.ylabel, title=panel.title)
        if panel.log:
            ax.set_yscale("log")
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
    fig.tight_layout()
    return fig
