"""Frames to files: PNG stills, GIF (Pillow, shared palette) and MP4 (imageio-ffmpeg)
animations, tiling of frames into grids, and text bands for headings.

Frames are (H, W, 3) uint8 RGB; animations are (N, H, W, 3). Sizes are padded to multiples of
16 so H.264 encoders never rescale (imageio-ffmpeg would otherwise resize and warn).
"""

from __future__ import annotations

import io
from pathlib import Path

import imageio.v2 as imageio_v2
import imageio.v3 as iio
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image as PILImage

from mogeflow.viz.scene import hex_to_rgb

BLOCK = 16


def _check_frames(frames: np.ndarray) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim == 3:
        frames = frames[None]
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.shape[0] == 0:
        raise ValueError(f"frames must be (N, H, W, 3) RGB with N >= 1, got {frames.shape}")
    if frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8, got {frames.dtype}")
    return frames


def pad_to_block(frames: np.ndarray, background: str = "#FFFFFF") -> np.ndarray:
    """Pad (N, H, W, 3) frames at the bottom/right up to multiples of 16 pixels."""
    frames = _check_frames(frames)
    n, h, w, _ = frames.shape
    hh, ww = -(-h // BLOCK) * BLOCK, -(-w // BLOCK) * BLOCK
    if (hh, ww) == (h, w):
        return frames
    out = np.empty((n, hh, ww, 3), dtype=np.uint8)
    out[:] = (np.array(hex_to_rgb(background)) * 255).round().astype(np.uint8)
    out[:, :h, :w] = frames
    return out


def tile(images: list[np.ndarray], cols: int | None = None, gap: int = 8,
         background: str = "#FFFFFF") -> np.ndarray:
    """Lay equal-length stacks of frames out in a grid.

    Args:
        images: each (H, W, 3) or (N, H, W, 3); stacks shorter than the longest hold their last
            frame (a shorter clip freezes instead of disappearing).
        cols: columns; default all in one row.
        gap: pixels between tiles.
    Returns:
        (H', W', 3) if every input was a single image, else (N, H', W', 3); sizes are
        multiples of 16.
    """
    if not images:
        raise ValueError("tile() needs at least one image")
    single = all(np.asarray(im).ndim == 3 for im in images)
    stacks = [_check_frames(im) for im in images]
    n = max(s.shape[0] for s in stacks)
    h = max(s.shape[1] for s in stacks)
    w = max(s.shape[2] for s in stacks)
    cols = len(stacks) if cols is None else max(1, min(cols, len(stacks)))
    rows = -(-len(stacks) // cols)
    colour = (np.array(hex_to_rgb(background)) * 255).round().astype(np.uint8)
    canvas = np.empty((n, rows * h + (rows - 1) * gap, cols * w + (cols - 1) * gap, 3), np.uint8)
    canvas[:] = colour
    for i, stack in enumerate(stacks):
        r, c = divmod(i, cols)
        held = stack[np.minimum(np.arange(n), stack.shape[0] - 1)]
        y, x = r * (h + gap), c * (w + gap)
        canvas[:, y:y + stack.shape[1], x:x + stack.shape[2]] = held
    canvas = pad_to_block(canvas, background)
    return canvas[0] if single else canvas


def text_band(width: int, label: str | None, text: str | None, *, height: int = 32,
              background: str = "#FFFFFF") -> np.ndarray:
    """(height, width, 3) image of one line: a bold label, then the text (cut with an ellipsis
    when it does not fit)."""
    fig = Figure(figsize=(width / 100, height / 100), dpi=100, facecolor=background)
    canvas = FigureCanvasAgg(fig)
    size = 0.5 * height * 72 / 100
    x = 6 / width
    if label:
        drawn = fig.text(x, 0.45, label, va="center", ha="left", fontsize=size,
                         fontweight="bold", color="#1A1A1A")
        canvas.draw()
        x += (drawn.get_window_extent().width + 0.6 * size) / width
    if text:
        room = max(4, int((1 - x) * width / (0.55 * size * 100 / 72)))
        line = " ".join(text.split())
        line = line if len(line) <= room else line[: room - 1].rstrip() + "…"
        fig.text(x, 0.45, line, va="center", ha="left", fontsize=size, color="#333333")
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def write_png(image: np.ndarray, path: str | Path) -> Path:
    """Write one (H, W, 3) uint8 image."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, _check_frames(image)[0], extension=".png")
    return path


def gif_bytes(frames: np.ndarray, fps: float, colours: int = 128) -> bytes:
    """Encode (N, H, W, 3) frames as a looping GIF with one palette for the whole clip.

    A shared median-cut palette (from a sample of the frames, no dithering) keeps colours steady
    from frame to frame and the file about 40% smaller than per-frame palettes.
    """
    frames = _check_frames(frames)
    sample = frames[:: max(1, len(frames) // 8)]
    palette = PILImage.fromarray(np.concatenate(list(sample), axis=0)).quantize(
        colors=colours, method=PILImage.Quantize.MEDIANCUT)
    images = [PILImage.fromarray(f).quantize(palette=palette, dither=PILImage.Dither.NONE)
              for f in frames]
    # GIF delays are whole hundredths of a second; Pillow takes milliseconds per frame.
    duration = max(20, int(round(100.0 / fps)) * 10)
    buffer = io.BytesIO()
    images[0].save(buffer, format="GIF", save_all=True, append_images=images[1:],
                   duration=duration, loop=0)
    return buffer.getvalue()


def write_gif(frames: np.ndarray, path: str | Path, fps: float) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(gif_bytes(frames, fps))
    return path


def write_mp4(frames: np.ndarray, path: str | Path, fps: float,
              background: str = "#FFFFFF") -> Path:
    """Encode (N, H, W, 3) frames as H.264 MP4 (yuv420p, plays in browsers and slides)."""
    frames = pad_to_block(frames, background)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = imageio_v2.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                   pixelformat="yuv420p", quality=8, macro_block_size=BLOCK,
                                   ffmpeg_log_level="error")
    try:
        for frame in frames:
            writer.append_data(frame)
    finally:
        writer.close()
    return path


def mp4_bytes(frames: np.ndarray, fps: float, scratch: str | Path) -> bytes:
    """Encode to MP4 through a file in `scratch` (ffmpeg needs a seekable output)."""
    path = write_mp4(frames, Path(scratch) / "animation.mp4", fps)
    data = path.read_bytes()
    path.unlink()
    return data


def animation_format(path: str | Path) -> str:
    """'gif' or 'mp4' from the path's suffix; raises before any frame is rendered."""
    suffix = Path(path).suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"animation path must end in .gif or .mp4, got {path}")
    return suffix[1:]


def write_animation(frames: np.ndarray, path: str | Path, fps: float) -> Path:
    """Write GIF or MP4 by the path's suffix."""
    if animation_format(path) == "gif":
        return write_gif(frames, path, fps)
    return write_mp4(frames, path, fps)
