"""Inline animations for notebooks that stay in the saved notebook.

`show` displays a GIF image or an embedded HTML5 video: plain display data, so papermill and
nbconvert keep it (widget state alone would be lost when the kernel stops).
"""

from __future__ import annotations

import base64
import tempfile
from pathlib import Path

from IPython.display import HTML, Image, display

from mogeflow.viz import media
from mogeflow.viz.renderer import Renderer, get_renderer
from mogeflow.viz.scene import as_motion_list

FORMATS = ("gif", "mp4")


def animation_display(motions, *, renderer: Renderer | None = None, fmt: str = "gif",
                      step: int = 1, labels=None, cols: int | None = None,
                      path: str | Path | None = None, **kwargs):
    """The display object (IPython Image or HTML video) of one motion or a side-by-side grid.

    Args:
        path: also write the same frames there (.gif or .mp4), without rendering twice.
    """
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {FORMATS}, got {fmt!r}")
    if path is not None:
        media.animation_format(path)
    renderer = renderer if renderer is not None else get_renderer(width=384, height=384)
    motions = as_motion_list(motions)
    if len(motions) == 1 and labels is None:
        frames = renderer.frames(motions[0], step=step, **kwargs)
    else:
        frames = renderer.grid_frames(motions, labels=labels, cols=cols, step=step, **kwargs)
    fps = motions[0].fps / step
    if path is not None:
        media.write_animation(frames, path, fps)
    if fmt == "gif":
        return Image(data=media.gif_bytes(frames, fps), format="gif")
    with tempfile.TemporaryDirectory() as scratch:
        data = base64.b64encode(media.mp4_bytes(frames, fps, scratch)).decode("ascii")
    return HTML(f'<video controls autoplay loop muted playsinline '
                f'src="data:video/mp4;base64,{data}"></video>')


def show(motions, **kwargs) -> None:
    """Display an inline animation of a motion, or of several side by side. Returns nothing,
    so a trailing `show(...)` does not store the animation a second time as the cell result;
    use `animation_display` for the object. Keyword arguments: see `animation_display` and
    `Renderer.frames`."""
    display(animation_display(motions, **kwargs))
