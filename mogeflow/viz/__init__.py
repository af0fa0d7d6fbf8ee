"""Seeing motions: 3D skeleton renderers (pyvista off-screen, matplotlib fallback), stills,
animations, contact sheets and side-by-side grids, notebook display, exports, and the prompt
sampler app.

    from mogeflow.viz import get_renderer, show
    renderer = get_renderer()                 # pyvista (EGL) or matplotlib
    renderer.still(motion, frame=40, path="pose.png")
    renderer.animation(motion, "walk.mp4")
    renderer.strip([ground_truth, generated], labels=["real", "MoGeFlow"], path="strip.png")
    show(motion)                              # inline GIF that survives papermill
"""

from mogeflow.viz.export import export_formats, to_bvh, to_npy
from mogeflow.viz.generators import MotionSource, SampleRequest, as_source, open_source
from mogeflow.viz.loading import dataset_motions, load_motion
from mogeflow.viz.matplotlib_renderer import MatplotlibRenderer
from mogeflow.viz.notebook import animation_display, show
from mogeflow.viz.renderer import Renderer, get_renderer, pyvista_status, to_gif, to_mp4
from mogeflow.viz.retrieval import RetrievalGenerator
from mogeflow.viz.scene import (
    CameraView,
    JointGroups,
    RenderStyle,
    as_motion,
    camera_views,
    project,
    skeleton_colours,
)
from mogeflow.viz.widgets import SamplerApp

__all__ = [
    "CameraView", "JointGroups", "MatplotlibRenderer", "MotionSource", "RenderStyle", "Renderer",
    "RetrievalGenerator", "SampleRequest", "SamplerApp", "animation_display", "as_motion",
    "as_source", "camera_views", "dataset_motions", "export_formats", "get_renderer",
    "load_motion", "open_source",
    "project", "pyvista_status", "show", "skeleton_colours", "to_bvh", "to_gif", "to_mp4",
    "to_npy",
]
