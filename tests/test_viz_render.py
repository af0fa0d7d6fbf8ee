"""Skeleton renderers on real motion: pixels where the joints project, moving frames, files."""

from __future__ import annotations

import colorsys
import warnings

import imageio.v2 as iio2
import imageio.v3 as iio
import numpy as np
import pytest

from mogeflow.motion import Motion, joints_from_features
from mogeflow.viz import (
    JointGroups,
    MatplotlibRenderer,
    RenderStyle,
    camera_views,
    get_renderer,
    load_motion,
    pyvista_status,
    skeleton_colours,
)
from mogeflow.viz.media import tile
from mogeflow.viz.scene import as_motion
from tests.conftest import fixture_path

SIZE = 192


@pytest.fixture(scope="module")
def walk() -> Motion:
    joints = np.load(fixture_path("humanml3d_sample/new_joints/012314.npy"))
    return Motion(joints=joints, text="clip 012314")


@pytest.fixture(scope="module")
def momask() -> Motion:
    features = np.load(fixture_path("momask_example/000612.npy"))
    return Motion(joints=joints_from_features(features).astype(np.float32), text="000612")


def _pyvista(**kwargs):
    works, reason = pyvista_status()
    if not works:
        pytest.skip(f"pyvista cannot render off-screen here: {reason}")
    return get_renderer("pyvista", width=SIZE, height=SIZE, **kwargs)


@pytest.fixture(params=["pyvista", "matplotlib"])
def renderer(request):
    if request.param == "pyvista":
        return _pyvista()
    return MatplotlibRenderer(width=SIZE, height=SIZE)


def _pinhole(points, view, width, height):
    """The test's own perspective projection (look-at camera, vertical field of view)."""
    f = view.focal_point - view.position
    f /= np.linalg.norm(f)
    r = np.cross(f, view.view_up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    rel = points - view.position
    scale = 0.5 * height / np.tan(np.radians(view.view_angle) / 2)
    depth = rel @ f
    return np.stack([width / 2 + scale * (rel @ r) / depth,
                     height / 2 - scale * (rel @ u) / depth], axis=1)


def _hue_sat(rgb):
    return np.array([colorsys.rgb_to_hsv(*(c / 255.0))[:2] for c in rgb.reshape(-1, 3)])


def _matches_colour(image, pixel, colour, radius=3):
    """Whether a pixel near `pixel` has the hue of `colour` (shading changes only brightness
    and adds a little white from specular highlights)."""
    c, r = np.round(pixel).astype(int)
    window = image[max(r - radius, 0): r + radius + 1, max(c - radius, 0): c + radius + 1]
    hs = _hue_sat(window)
    hue, sat = colorsys.rgb_to_hsv(*colour)[:2]
    dh = np.abs(hs[:, 0] - hue)
    dh = np.minimum(dh, 1 - dh)
    return bool(np.any((dh < 0.05) & (hs[:, 1] > 0.3 * sat)))


def test_pyvista_draws_each_joint_in_its_colour_where_the_camera_projects_it(walk):
    renderer = _pyvista()
    frame = 60
    image = renderer.still(walk, frame=frame, caption=False)
    assert image.shape == (SIZE, SIZE, 3) and image.dtype == np.uint8
    view = camera_views(walk.joints.astype(np.float64), renderer.style)[frame]
    pixels = _pinhole(walk.joints[frame].astype(np.float64), view, SIZE, SIZE)
    assert ((pixels > 0) & (pixels < SIZE)).all(), "the camera must frame the whole body"
    colours = skeleton_colours("humanml3d").joint
    hits = [_matches_colour(image, p, c) for p, c in zip(pixels, colours, strict=True)]
    # A joint hidden behind another limb shows that limb's colour; allow two of 22.
    assert sum(hits) >= 20, f"joints without their colour: {np.flatnonzero(~np.array(hits))}"
    # Control: the same test on pixels well away from the body finds no skeleton colour.
    away = pixels + np.array([SIZE * 0.3, 0.0])
    away = away[(away[:, 0] < SIZE - 4)]
    misses = [_matches_colour(image, p, c) for p, c in zip(away, colours, strict=False)]
    assert sum(misses) <= 2


def test_matplotlib_draws_joints_where_its_own_projection_puts_them(walk):
    renderer = MatplotlibRenderer(width=SIZE, height=SIZE)
    image = renderer.still(walk, frame=60, caption=False)
    pixels = renderer.project(walk, 60, caption=False)
    colours = skeleton_colours("humanml3d").joint
    hits = [_matches_colour(image, p, c) for p, c in zip(pixels, colours, strict=True)]
    assert sum(hits) >= 19


def test_partition_colours_the_groups(momask):
    groups = {"legs": [0, 1, 2, 4, 5, 7, 8, 10, 11], "trunk": [3, 6, 9, 12, 15],
              "arms": [13, 14, 16, 17, 18, 19, 20, 21]}
    renderer = _pyvista(partition=groups)
    image = renderer.still(momask, frame=100, caption=False)
    view = camera_views(momask.joints.astype(np.float64), renderer.style)[100]
    pixels = _pinhole(momask.joints[100].astype(np.float64), view, SIZE, SIZE)
    colours = skeleton_colours("humanml3d", groups)
    assert [name for name, _ in colours.legend] == ["legs", "trunk", "arms"]
    wrist = 21
    assert _matches_colour(image, pixels[wrist], colours.joint[wrist])
    knee = 4
    assert _matches_colour(image, pixels[knee], colours.joint[knee])
    assert not _matches_colour(image, pixels[knee], colours.joint[wrist])


def test_frames_differ_when_the_motion_moves_and_not_when_it_holds_still(renderer, walk):
    frames = renderer.frames(walk, frames=[0, 40, 80], caption=False)
    assert frames.shape == (3, SIZE, SIZE, 3)
    assert np.abs(frames[0].astype(int) - frames[1]).mean() > 1.0
    assert np.abs(frames[1].astype(int) - frames[2]).mean() > 1.0
    frozen = Motion(joints=np.repeat(walk.joints[:1], 5, axis=0))
    held = renderer.frames(frozen, frames=[0, 4], caption=False)
    assert np.array_equal(held[0], held[1])


def test_gif_and_mp4_decode_to_the_rendered_frame_count(renderer, walk, tmp_path):
    clip = Motion(joints=walk.joints[:40])
    gif = renderer.animation(clip, tmp_path / "walk.gif", step=4)
    decoded = iio.imread(gif, index=None)
    assert decoded.shape[:3] == (10, SIZE, SIZE)
    mp4 = renderer.animation(clip, tmp_path / "walk.mp4", step=4)
    frames = _mp4_frames(mp4)
    assert frames.shape[0] == 10 and frames.shape[1] % 16 == 0 and frames.shape[2] % 16 == 0
    # Decoded video matches what was rendered, up to compression.
    rendered = renderer.frames(clip, step=4)
    assert np.abs(frames.astype(int) - rendered).mean() < 6


def _mp4_frames(path):
    reader = iio2.get_reader(path, format="FFMPEG")
    try:
        return np.stack(list(reader.iter_data()))
    finally:
        reader.close()


def test_strip_and_grid_layouts(walk, momask, tmp_path):
    renderer = MatplotlibRenderer(width=SIZE, height=SIZE)
    strip = renderer.strip([walk, momask], num=4, labels=["real", "MoMask"],
                           path=tmp_path / "strip.png")
    assert strip.shape[0] % 16 == 0 and strip.shape[1] % 16 == 0
    assert strip.shape[0] >= 2 * SIZE and strip.shape[1] >= 4 * SIZE
    assert iio.imread(tmp_path / "strip.png").shape == strip.shape
    grid = renderer.grid([walk, momask, walk], labels=["a", "b", "c"], cols=2)
    assert grid.shape[0] >= 2 * SIZE and SIZE * 2 <= grid.shape[1] < SIZE * 3
    animated = renderer.grid_frames([walk, Motion(joints=walk.joints[:20])], step=10)
    # The shorter clip holds its last pose while the longer one plays on.
    assert animated.shape[0] == 17


def test_frame_sizes_round_up_to_multiples_of_16():
    style = RenderStyle(width=300, height=170)
    assert (style.width, style.height) == (304, 176)
    assert tile([np.zeros((10, 21, 3), np.uint8)]).shape == (16, 32, 3)


def test_bad_inputs_are_refused_with_what_is_wrong(walk):
    with pytest.raises(ValueError, match=r"\(T, 22, 3\) or features \(T, 263\)"):
        as_motion(np.zeros((10, 21, 3)))
    bad = walk.joints.copy()
    bad[5, 3] = np.nan
    with pytest.raises(ValueError, match=r"joints has NaN or inf at frame 5 "):
        Motion(joints=bad)
    # a Motion edited after construction is still refused by the renderer
    edited = Motion(joints=walk.joints.copy())
    edited.joints[5, 3] = np.nan
    renderer = MatplotlibRenderer(width=SIZE, height=SIZE)
    with pytest.raises(ValueError, match=r"NaN or inf joints at frames \[5\]"):
        renderer.still(edited)
    with pytest.raises(IndexError, match="outside the motion"):
        renderer.frames(walk, frames=[500])
    with pytest.raises(ValueError, match=r"leaves joints \[21\] in no group"):
        JointGroups.coerce([list(range(21))], 22)
    with pytest.raises(ValueError, match="must end in .gif or .mp4"):
        renderer.animation(walk, "walk.avi")
    with pytest.raises(ValueError, match="unknown renderer backend"):
        get_renderer("blender")


def test_partition_objects_of_the_tokenizer_are_accepted():
    from mogeflow.tokenizer.partition import paper_partition

    part = paper_partition()
    colours = skeleton_colours("humanml3d", part)
    assert [n for n, _ in colours.legend] == list(part.names)
    owner = JointGroups.coerce(part, 22).group_of_joint(22)
    for g, joints in enumerate(part.joints):
        assert all(owner[j] == g for j in joints)


def test_auto_backend_falls_back_to_matplotlib_with_one_warning(monkeypatch):
    import mogeflow.viz.renderer as backend

    monkeypatch.setattr(backend, "pyvista_status", lambda: (False, "no EGL display"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        renderer = backend.get_renderer("auto", width=64, height=64)
    assert isinstance(renderer, MatplotlibRenderer)
    assert len(caught) == 1 and "no EGL display" in str(caught[0].message)
    with pytest.raises(RuntimeError, match="libegl-mesa0"):
        backend.get_renderer("pyvista")


def test_load_motion_reads_joint_and_feature_files(tmp_path):
    joints = load_motion(fixture_path("humanml3d_sample/new_joints/012314.npy"))
    assert joints.joints.shape == (170, 22, 3) and joints.text is None
    assert joints.meta["source"].endswith("012314.npy")
    features = load_motion(fixture_path("momask_example/000612.npy"))
    assert features.joints.shape == (199, 22, 3) and features.features.shape == (199, 263)
    np.save(tmp_path / "bad.npy", np.zeros((5, 7)))
    with pytest.raises(ValueError, match=r"bad.npy: cannot draw an array of shape \(5, 7\)"):
        load_motion(tmp_path / "bad.npy")
    with pytest.raises(FileNotFoundError, match="no motion file"):
        load_motion(tmp_path / "missing.npy")


def test_overlay_draws_earlier_poses_faded_behind_the_last(renderer, walk):
    overlay = renderer.overlay(walk, num=5, caption=False)
    static = type(renderer)(renderer.style, follow=False)
    last = static.still(walk, frame=walk.num_frames - 1, caption=False)
    assert overlay.shape == last.shape
    hs_overlay, hs_last = _hue_sat(overlay), _hue_sat(last)
    coloured = (hs_overlay[:, 1] > 0.15).sum()
    assert coloured > 1.5 * (hs_last[:, 1] > 0.15).sum()
