"""How visible the seams of an edit are: joint speed across each boundary between kept and
regenerated frames, relative to the source's own speed."""

from __future__ import annotations

import numpy as np

from mogeflow.motion.motion import Motion


def _joints(m) -> np.ndarray:
    j = m.joints if isinstance(m, Motion) else np.asarray(m)
    if j.ndim != 3 or j.shape[-1] != 3:
        raise ValueError(f"expected a Motion or (T, J, 3) joints, got shape {j.shape}")
    return j.astype(np.float64)


def seam_spike(source, edited, boundary_frames, window: int = 1) -> np.ndarray:
    """Joint speed across each seam relative to the source's own frame-to-frame speed.

    The speed of a frame step is its largest joint displacement (m/frame). At a boundary b
    (the first frame after a seam) the edited motion's largest step among steps b - window ..
    b + window (step k goes from frame k-1 to k) is divided by the median step of the
    source. About 1: the seam moves like the source does; much more: a visible jump.

    Args:
        source, edited: Motions or (T, J, 3) joints (they may differ in length).
        boundary_frames: frames of `edited` where kept and edited regions meet, e.g.
            `edited.meta["edit"]["boundaries"]`.

    Returns:
        (len(boundary_frames),) ratios.
    """
    src, out = _joints(source), _joints(edited)
    ref = float(np.median(np.linalg.norm(np.diff(src, axis=0), axis=-1).max(-1)))
    if ref <= 0:
        raise ValueError("the source motion does not move (median frame step 0): a seam "
                         "spike relative to it is undefined")
    steps = np.linalg.norm(np.diff(out, axis=0), axis=-1).max(-1)   # step k-1 -> k at k-1
    ratios = []
    for b in boundary_frames:
        if not 0 < int(b) < len(out):
            raise ValueError(f"boundary frame {b} is outside the edited motion's 1.."
                             f"{len(out) - 1}")
        lo, hi = max(1, int(b) - window), min(len(out) - 1, int(b) + window)
        ratios.append(float(steps[lo - 1:hi].max()) / ref)
    return np.array(ratios)
