"""Choosing a renderer: pyvista when an off-screen OpenGL context can be made, else matplotlib.

The probe renders one tiny frame in a child process, because a VTK build that cannot open a
context may abort the whole process (a notebook kernel would die) rather than raise.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import warnings

from mogeflow.viz.renderer import Renderer

BACKENDS = ("auto", "pyvista", "matplotlib")

_PROBE = """
import os
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
import pyvista as pv
p = pv.Plotter(off_screen=True, window_size=(16, 16))
p.add_mesh(pv.Sphere(), color="red")
img = p.screenshot(return_img=True)
p.close()
assert img.shape == (16, 16, 3) and img.max() > 0
"""


@functools.cache
def pyvista_status() -> tuple[bool, str]:
    """(works, reason): whether pyvista can render off-screen here, and why not."""
    env = dict(os.environ)
    env.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                              text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return False, "the off-screen render probe timed out"
    if done.returncode == 0:
        return True, "ok"
    last = (done.stderr.strip().splitlines() or [f"exit status {done.returncode}"])[-1]
    return False, last


def get_renderer(backend: str = "auto", **kwargs) -> Renderer:
    """A renderer by name; "auto" (or $MOGEFLOW_VIZ_BACKEND) prefers pyvista and falls back to
    matplotlib with one warning when no off-screen OpenGL context can be made.

    Keyword arguments go to the renderer (`RenderStyle` fields, `partition`).
    """
    backend = os.environ.get("MOGEFLOW_VIZ_BACKEND", backend) if backend == "auto" else backend
    if backend not in BACKENDS:
        raise ValueError(f"unknown renderer backend {backend!r}; choose one of {BACKENDS}")
    if backend in ("auto", "pyvista"):
        works, reason = pyvista_status()
        if works:
            from mogeflow.viz.pyvista_renderer import PyVistaRenderer

            return PyVistaRenderer(**kwargs)
        if backend == "pyvista":
            raise RuntimeError(
                f"pyvista cannot render off-screen here ({reason}). On Debian/Ubuntu install "
                "the Mesa EGL driver: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri; or "
                "use backend='matplotlib'")
        warnings.warn(f"pyvista cannot render off-screen ({reason}); using the matplotlib "
                      "renderer (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri for 3D)",
                      RuntimeWarning, stacklevel=2)
    from mogeflow.viz.matplotlib_renderer import MatplotlibRenderer

    return MatplotlibRenderer(**kwargs)
