"""Matplotlib renderer with the pyvista renderer's API: the fallback where no OpenGL context can
be made, and a quick way to plot a pose in any environment."""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d import proj3d
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from mogeflow.viz.renderer import DrawJob, Renderer
from mogeflow.viz.scene import as_motion, ground_extent, hex_to_rgb, wrap_caption

_DPI = 100
_FLOOR_MARGIN = 1.5


class _Scene:
    """One figure with the body's artists, re-posed frame by frame."""

    def __init__(self, job: DrawJob, style):
        self.job, self.style = job, style
        s = style
        self.fig = Figure(figsize=(s.width / _DPI, s.height / _DPI), dpi=_DPI,
                          facecolor=s.background)
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.fig.add_axes((0, 0, 1, 1), projection="3d", facecolor=s.background)
        ax.set_proj_type("persp", focal_length=1 / np.tan(np.radians(s.view_angle) / 2))
        # Matplotlib's azimuth is measured from +X about the vertical axis; ours from +Z.
        ax.view_init(elev=s.view_elevation, azim=90 - s.view_azimuth, vertical_axis="y")
        # The axes cube's diagonal is fitted to the figure; zoom so its side fills the frame,
        # as the pyvista camera frames `view_extent` metres.
        ax.set_box_aspect((1, 1, 1), zoom=1.7)
        ax.set_axis_off()
        ax.computed_zorder = False
        self.ax = ax
        joints = job.joints
        self.floor_y = float(joints[..., 1].min()) - s.joint_radius
        self._add_floor()
        scale = s.height / 480
        self.bones = {}
        for child, parent in enumerate(job.parents):
            if parent >= 0:
                (self.bones[child],) = ax.plot([], [], [], color=job.colours.bone[child],
                                               lw=5.5 * scale, solid_capstyle="round",
                                               zorder=3)
        self.dots = ax.scatter(joints[0, :, 0], joints[0, :, 1], joints[0, :, 2],
                               c=job.colours.joint, s=(7 * scale) ** 2, depthshade=False,
                               zorder=4)
        (self.trail,) = ax.plot([], [], [], color=s.trail_colour, lw=1.5 * scale, zorder=2)
        background = np.array(hex_to_rgb(s.background))
        for k, g in enumerate(job.ghosts):
            # Earlier poses fade out the further back in time they are.
            fade = 0.75 - 0.55 * k / max(1, len(job.ghosts))
            for child, parent in enumerate(job.parents):
                if parent >= 0:
                    seg = joints[g, [parent, child]]
                    ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], lw=4.5 * scale, zorder=2.5,
                            color=job.colours.bone[child] * (1 - fade) + background * fade,
                            solid_capstyle="round")
        size = max(7, s.height // 34)
        if job.overlay:
            self.fig.text(0.035, 0.965, wrap_caption(job.overlay, max(24, s.width // 10)),
                          va="top", ha="left", fontsize=size, color="#1A1A1A")
        if s.legend:
            for k, (name, colour) in enumerate(reversed(job.colours.legend)):
                self.fig.text(0.035, 0.03 + 0.045 * k, name, color=colour, fontsize=size * 0.85,
                              fontweight="bold")
        self.stamp = self.fig.text(0.965, 0.03, "", ha="right", fontsize=size * 0.85,
                                   color="#404040")

    def _add_floor(self) -> None:
        s, joints = self.style, self.job.joints
        lo, hi = ground_extent(joints, _FLOOR_MARGIN, s.checker_size)
        path = joints[:, 0, [0, 2]][:: max(1, joints.shape[0] // 64)]
        light, dark = np.array(hex_to_rgb(s.floor_light)), np.array(hex_to_rgb(s.floor_dark))
        background = np.array(hex_to_rgb(s.background))
        quads, colours = [], []
        c = s.checker_size
        for x in np.arange(lo[0], hi[0] - 1e-9, c):
            for z in np.arange(lo[1], hi[1] - 1e-9, c):
                dist = np.min(np.hypot(path[:, 0] - x - c / 2, path[:, 1] - z - c / 2))
                fade = float(np.clip((dist - 0.8) / 1.5, 0, 1))
                base = dark if (round(x / c) + round(z / c)) % 2 else light
                colours.append(base * (1 - fade) + background * fade)
                y = self.floor_y
                quads.append([(x, y, z), (x + c, y, z), (x + c, y, z + c), (x, y, z + c)])
        floor = Poly3DCollection(quads, facecolors=colours, edgecolors="none", zorder=1)
        self.ax.add_collection3d(floor)

    def pose(self, f: int) -> None:
        s, job = self.style, self.job
        pose = job.joints[f]
        for child, line in self.bones.items():
            seg = pose[[job.parents[child], child]]
            line.set_data_3d(seg[:, 0], seg[:, 1], seg[:, 2])
        self.dots._offsets3d = (pose[:, 0], pose[:, 1], pose[:, 2])
        if s.trail:
            path = job.joints[: f + 1, 0]
            self.trail.set_data_3d(path[:, 0], np.full(len(path), self.floor_y + 0.004),
                                   path[:, 2])
        self.stamp.set_text(f"{f / job.fps:.2f} s" if s.frame_label else "")
        view = job.views[f]
        # The half-height the pyvista camera frames at the focal point (static views frame more).
        half = float(np.linalg.norm(view.position - view.focal_point)
                     * np.tan(np.radians(view.view_angle) / 2))
        for setter, axis in ((self.ax.set_xlim, 0), (self.ax.set_ylim, 1), (self.ax.set_zlim, 2)):
            setter(view.focal_point[axis] - half, view.focal_point[axis] + half)

    def image(self) -> np.ndarray:
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def project(self, points: np.ndarray) -> np.ndarray:
        self.canvas.draw()
        x, y, _ = proj3d.proj_transform(points[:, 0], points[:, 1], points[:, 2],
                                        self.ax.get_proj())
        disp = self.ax.transData.transform(np.stack([x, y], axis=1))
        return np.stack([disp[:, 0], self.style.height - disp[:, 1]], axis=1)


class MatplotlibRenderer(Renderer):
    """Skeleton drawings with matplotlib's 3D axes (lines and dots, checker floor)."""

    name = "matplotlib"

    def _draw(self, job: DrawJob) -> np.ndarray:
        scene = _Scene(job, self.style)
        out = np.empty((len(job.frames), self.style.height, self.style.width, 3), np.uint8)
        for i, f in enumerate(job.frames):
            scene.pose(f)
            out[i] = scene.image()
        return out

    def project(self, motion, frame: int = 0, *, caption: str | bool | None = None,
                label: str | None = None) -> np.ndarray:
        """(J, 2) pixel (column, row) of each joint in `frame`, through matplotlib's projection."""
        job, _ = self._job(as_motion(motion), [frame], caption, None, label)
        scene = _Scene(job, self.style)
        scene.pose(frame)
        return scene.project(job.joints[frame])
