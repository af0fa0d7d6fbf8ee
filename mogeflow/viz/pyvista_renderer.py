"""Off-screen pyvista (VTK) renderer: shaded spheres and tubes over a fading checker floor.

VTK picks its window type at import; EGL renders without an X server and without the
"bad X server connection" warnings that otherwise leak into notebooks, so it is requested
before pyvista is imported (a user's own setting wins).
"""

from __future__ import annotations

import os

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import numpy as np  # noqa: E402
import pyvista as pv  # noqa: E402
from scipy.ndimage import zoom  # noqa: E402

from mogeflow.viz.renderer import DrawJob, Renderer  # noqa: E402
from mogeflow.viz.scene import ground_extent, hex_to_rgb, wrap_caption  # noqa: E402

_FLOOR_PIXELS_PER_METRE = 48
_FLOOR_MARGIN = 6.0
_SHADOW = "#C4C4C4"


def _bone_matrix(start: np.ndarray, end: np.ndarray, radius: float) -> np.ndarray:
    """4x4 matrix taking the unit cylinder (radius 1, y in [0, 1]) onto the bone start->end."""
    v = end - start
    length = float(np.linalg.norm(v))
    if length < 1e-9:
        m = np.eye(4)
        m[:3, :3] *= 1e-6
        m[:3, 3] = start
        return m
    d = v / length
    y = np.array([0.0, 1.0, 0.0])
    axis = np.cross(y, d)
    s, c = np.linalg.norm(axis), float(np.dot(y, d))
    if s < 1e-9:
        rot = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        k = axis / s
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        rot = np.eye(3) + s * kx + (1 - c) * (kx @ kx)
    m = np.eye(4)
    m[:3, :3] = rot @ np.diag([radius, length, radius])
    m[:3, 3] = start
    return m


def _floor_texture(joints: np.ndarray, lo: np.ndarray, hi: np.ndarray, style) -> np.ndarray:
    """(H, W, 3) uint8 checker image of the floor, fading into the background away from the
    path so the floor has no visible edge. Row 0 is z = lo, column 0 is x = lo."""
    w = int(round((hi[0] - lo[0]) * _FLOOR_PIXELS_PER_METRE))
    h = int(round((hi[1] - lo[1]) * _FLOOR_PIXELS_PER_METRE))
    x = lo[0] + (np.arange(w) + 0.5) / _FLOOR_PIXELS_PER_METRE
    z = lo[1] + (np.arange(h) + 0.5) / _FLOOR_PIXELS_PER_METRE
    gx, gz = np.meshgrid(x, z)
    parity = (np.floor(gx / style.checker_size) + np.floor(gz / style.checker_size)) % 2
    light, dark = np.array(hex_to_rgb(style.floor_light)), np.array(hex_to_rgb(style.floor_dark))
    colour = np.where(parity[..., None] > 0, dark, light)
    # The fade varies over metres: compute it on a coarse grid and interpolate up.
    coarse = _FLOOR_PIXELS_PER_METRE // 8
    cx = lo[0] + (np.arange(int(np.ceil(w / coarse)) + 1) + 0.5) * coarse / _FLOOR_PIXELS_PER_METRE
    cz = lo[1] + (np.arange(int(np.ceil(h / coarse)) + 1) + 0.5) * coarse / _FLOOR_PIXELS_PER_METRE
    path = joints[:, 0, [0, 2]][:: max(1, joints.shape[0] // 64)]
    dist = np.sqrt(((cz[:, None, None] - path[None, None, :, 1]) ** 2
                    + (cx[None, :, None] - path[None, None, :, 0]) ** 2).min(axis=-1))
    dist = zoom(dist, coarse, order=1)[:h, :w]
    fade = np.clip((dist - 1.5) / 3.0, 0.0, 1.0)
    fade = fade * fade * (3 - 2 * fade)
    background = np.array(hex_to_rgb(style.background))
    colour = colour * (1 - fade[..., None]) + background * fade[..., None]
    return (colour * 255).round().astype(np.uint8)


class PyVistaRenderer(Renderer):
    """Publication-style 3D skeleton renderer (off-screen VTK; EGL or OSMesa)."""

    name = "pyvista"

    def _draw(self, job: DrawJob) -> np.ndarray:
        s = self.style
        joints = job.joints
        floor_y = float(joints[..., 1].min()) - s.joint_radius
        pl = pv.Plotter(off_screen=True, window_size=(s.width, s.height), lighting="light kit")
        try:
            pl.set_background(s.background)
            pl.enable_anti_aliasing("msaa", multi_samples=4)
            self._add_floor(pl, joints, floor_y)
            for k, g in enumerate(job.ghosts):
                # Earlier poses fade out the further back in time they are.
                ghost = self._add_body(pl, job, fade=0.75 - 0.55 * k / max(1, len(job.ghosts)))
                self._pose(job, g, floor_y, *ghost)
            spheres, bones, shadows = self._add_body(pl, job)
            trail = pv.PolyData(np.zeros((2, 3)), lines=np.array([2, 0, 1]))
            if s.trail:
                pl.add_mesh(trail, color=s.trail_colour, line_width=max(1.5, s.height / 160),
                            lighting=False)
            if job.overlay:
                _add_text(pl, wrap_caption(job.overlay, max(24, s.width // 11)),
                          (0.035 * s.width, 0.965 * s.height), max(9, s.height // 26),
                          "#1A1A1A", valign="top")
            if s.legend:
                size = max(8, s.height // 34)
                for k, (name, colour) in enumerate(reversed(job.colours.legend)):
                    _add_text(pl, name, (0.035 * s.width, 0.03 * s.height + 1.35 * size * k),
                              size, colour, bold=True)
            stamp = _add_text(pl, "", (0.965 * s.width, 0.03 * s.height),
                              max(8, s.height // 32), "#404040", halign="right")
            out = np.empty((len(job.frames), s.height, s.width, 3), dtype=np.uint8)
            for i, f in enumerate(job.frames):
                self._pose(job, f, floor_y, spheres, bones, shadows)
                if s.trail:
                    path = joints[: f + 1, 0].copy()
                    path = np.vstack([path, path[-1:]]) if len(path) < 2 else path
                    path[:, 1] = floor_y + 0.004
                    trail.copy_from(pv.lines_from_points(path))
                stamp.input = f"{f / job.fps:.2f} s" if s.frame_label else ""
                view = job.views[f]
                pl.camera.position = tuple(view.position)
                pl.camera.focal_point = tuple(view.focal_point)
                pl.camera.up = tuple(view.view_up)
                pl.camera.view_angle = view.view_angle
                pl.renderer.ResetCameraClippingRange()
                # screenshot() reuses the last image unless the window is rendered again.
                pl.render()
                out[i] = pl.screenshot(return_img=True)[..., :3]
            return out
        finally:
            pl.close()

    def _add_floor(self, pl: pv.Plotter, joints: np.ndarray, floor_y: float) -> None:
        s = self.style
        lo, hi = ground_extent(joints, _FLOOR_MARGIN, s.checker_size)
        xs, zs = np.array([lo[0], hi[0]]), np.array([lo[1], hi[1]])
        gx, gz = np.meshgrid(xs, zs, indexing="ij")
        floor = pv.StructuredGrid(gx, np.full_like(gx, floor_y), gz)
        pts = floor.points
        floor.active_texture_coordinates = np.stack(
            [(pts[:, 0] - lo[0]) / (hi[0] - lo[0]), (pts[:, 2] - lo[1]) / (hi[1] - lo[1])], axis=1)
        texture = pv.Texture(_floor_texture(joints, lo, hi, s)[::-1])
        texture.interpolate = True
        pl.add_mesh(floor, texture=texture, lighting=False)

    def _add_body(self, pl: pv.Plotter, job: DrawJob, fade: float = 0.0):
        """Sphere, tube and shadow actors of one skeleton; `fade` in [0, 1) blends its colours
        toward the background (the earlier poses of an overlay)."""
        s = self.style
        background = np.array(hex_to_rgb(s.background))
        joint_colours = job.colours.joint * (1 - fade) + background * fade
        bone_colours = job.colours.bone * (1 - fade) + background * fade
        sphere = pv.Sphere(radius=1.0, theta_resolution=24, phi_resolution=24)
        tube = pv.Cylinder(center=(0, 0.5, 0), direction=(0, 1, 0), radius=1.0, height=1.0,
                           resolution=24, capping=True)
        spheres, bones, shadows = [], {}, {}
        head = _head_joint(job)
        for j in range(job.joints.shape[1]):
            radius = s.joint_radius * (2.4 if j == head else 1.0)
            actor = pl.add_mesh(sphere.scale(radius, inplace=False), color=joint_colours[j],
                                smooth_shading=True, specular=0.35, specular_power=20,
                                ambient=0.25, diffuse=0.8)
            spheres.append(actor)
        for child, parent in enumerate(job.parents):
            if parent < 0:
                continue
            bones[child] = pl.add_mesh(tube, color=bone_colours[child], smooth_shading=True,
                                       specular=0.35, specular_power=20, ambient=0.25,
                                       diffuse=0.8)
            if s.shadow:
                shadows[child] = pl.add_mesh(tube, color=_SHADOW, lighting=False)
        return spheres, bones, shadows

    def _pose(self, job: DrawJob, f: int, floor_y: float, spheres, bones, shadows) -> None:
        s = self.style
        pose = job.joints[f]
        for j, actor in enumerate(spheres):
            actor.position = tuple(pose[j])
        flatten = np.diag([1.0, 0.0, 1.0, 1.0])
        flatten[1, 3] = floor_y + 0.002
        for child, actor in bones.items():
            m = _bone_matrix(pose[job.parents[child]], pose[child], s.bone_radius)
            actor.user_matrix = m
            if child in shadows:
                # Widen the shadow a little: it stands in for the whole limb's soft shadow.
                wide = _bone_matrix(pose[job.parents[child]], pose[child], 1.8 * s.bone_radius)
                shadows[child].user_matrix = flatten @ wide


def _add_text(pl: pv.Plotter, text: str, xy, size: int, colour: str, *, valign: str = "bottom",
              halign: str = "left", bold: bool = False) -> pv.Text:
    actor = pv.Text(text, position=(int(xy[0]), int(xy[1])))
    actor.prop.font_size = int(size)
    actor.prop.color = colour
    actor.prop.bold = bold
    actor.prop.justification_vertical = valign
    actor.prop.justification_horizontal = halign
    pl.add_actor(actor)
    return actor


def _head_joint(job: DrawJob) -> int:
    """The joint drawn as a head: the end of the chain that reaches highest in the rest pose."""
    children = {p for p in job.parents if p >= 0}
    leaves = [j for j in range(len(job.parents)) if j not in children]
    return max(leaves, key=lambda j: float(np.median(job.joints[:, j, 1]
                                                     - job.joints[:, 0, 1])))
