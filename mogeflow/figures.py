"""Saving a matplotlib figure beside a run's outputs and showing it inline in one call."""

from __future__ import annotations

from pathlib import Path


def save_and_show(fig, path: str | Path, *, dpi: int = 80):
    """Write `fig` to `path` (PNG), close it, and display the file when in IPython.

    The saved PNG is what the run report collects; displaying the file (not the live figure)
    keeps executed notebooks identical to the report.
    """
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    try:
        from IPython import get_ipython
        from IPython.display import Image, display
    except ImportError:
        return path
    if get_ipython() is not None:
        display(Image(filename=str(path)))
    return path
