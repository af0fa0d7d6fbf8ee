"""The sampler app headless (set values, click, read the Output), the retrieval baseline, show()
and the exports, on real HumanML3D and MoMask motion."""

from __future__ import annotations

import base64
import io
import re

import imageio.v3 as iio
import numpy as np
import pytest
import torch
from flow_fakes import FakeTokenizer, code_caption_set
from IPython.utils.capture import capture_output

from mogeflow.flow.train import FlowTrainConfig, train_flow
from mogeflow.motion import Motion, mirror
from mogeflow.motion.bvh import read_bvh
from mogeflow.motion.smpl_bvh import bvh_to_humanml3d_order
from mogeflow.pipeline import MoGeFlowPipeline
from mogeflow.text import MiniLMTextEncoder
from mogeflow.viz import (
    MatplotlibRenderer,
    MotionSource,
    RetrievalGenerator,
    SamplerApp,
    SampleRequest,
    animation_display,
    open_source,
    show,
    to_bvh,
    to_gif,
    to_mp4,
    to_npy,
)
from tests.conftest import fixture_path

SIZE = 96


@pytest.fixture(scope="module")
def clips() -> list[tuple[str, np.ndarray]]:
    walk = np.load(fixture_path("humanml3d_sample/new_joint_vecs/012314.npy"))
    dance = np.load(fixture_path("momask_example/000612.npy")).astype(np.float32)
    return [("a person walks forward and then turns around", walk),
            ("a man dances energetically with his arms raised", dance),
            ("someone walks in a circle to the left", mirror(walk))]


@pytest.fixture(scope="module")
def retrieval(clips) -> RetrievalGenerator:
    return RetrievalGenerator(clips, top_k=2)


@pytest.fixture
def renderer() -> MatplotlibRenderer:
    return MatplotlibRenderer(width=SIZE, height=SIZE)


def _gif_frames(output: dict) -> np.ndarray:
    data = output["data"]["image/gif"]
    raw = base64.b64decode(data) if isinstance(data, str) else data
    return iio.imread(io.BytesIO(raw), index=None, extension=".gif")


def test_retrieval_ranks_captions_by_shared_words(retrieval):
    best = retrieval.query("a person is dancing with raised arms")
    assert best[0].caption.startswith("a man dances")
    assert best[0].score > best[1].score >= 0
    walks = retrieval.query("walking forward", k=3)
    assert walks[0].caption.startswith("a person walks forward")


def test_retrieval_is_seed_reproducible_and_fits_lengths(retrieval, clips):
    a = retrieval(["a person walks"], np.array([60]), seed=3)
    b = retrieval(["a person walks"], np.array([60]), seed=3)
    assert np.array_equal(a[0], b[0]) and a[0].shape == (60, 263)
    # The crop is a window of a real clip.
    sources = [f for _, f in clips]
    assert any(np.array_equal(a[0], s[i:i + 60]) for s in sources
               for i in range(len(s) - 59))
    long = retrieval(["a man dances"], np.array([260]), seed=0)[0]
    assert long.shape == (260, 263)
    held = long[200:]
    assert np.all(held[:, :3] == 0) and np.all(held[:, -4:] == 1)
    assert np.allclose(Motion.from_features(long).joints[-1],
                       Motion.from_features(long).joints[-30], atol=1e-5)


def test_retrieval_explains_prompts_it_cannot_match(retrieval):
    with pytest.raises(ValueError, match="prompt is empty"):
        retrieval.query("  ")
    with pytest.raises(ValueError, match="occurs in the 3 dataset captions"):
        retrieval.query("xylophone quartet")


def test_app_samples_shows_an_animation_and_offers_downloads(retrieval, renderer, tmp_path):
    app = SamplerApp(retrieval, renderer=renderer, out_dir=tmp_path, step=8)
    assert app.guidance.disabled and app.solver.disabled  # retrieval ignores prior controls
    app.prompt.value = "a person dances with arms raised"
    app.num_samples.value = 2
    app.length.value = 48
    app.seed.value = 5
    app.button.click()
    assert "success" in app.status.value and "done: 2 motion(s)" in app.status.value
    gifs = [o for o in app.output.outputs if "image/gif" in o["data"]]
    assert len(gifs) == 1
    frames = _gif_frames(gifs[0])
    assert frames.shape[0] == 6  # 48 frames, every 8th
    assert frames.shape[2] >= 2 * SIZE  # two samples side by side
    assert app.progress.value == app.progress.max
    links = re.findall(r'<a download="([^"]+)"', app.downloads.value)
    assert sorted(p.rsplit(".", 1)[1] for p in links) == ["bvh", "bvh", "mp4", "mp4", "npy",
                                                          "npy"]
    for files in app.files:
        assert np.load(files["npy"]).shape == (48, 22, 3)
        assert read_bvh(files["bvh"]).num_frames == 48
    assert all(m.meta["retrieved_caption"] for m in app.motions)


def test_app_shows_readable_messages_for_bad_input(retrieval, renderer, tmp_path):
    app = SamplerApp(retrieval, renderer=renderer, out_dir=tmp_path)
    app.prompt.value = "   "
    app.button.click()
    assert "error" in app.status.value and "prompt is empty" in app.status.value
    assert app.output.outputs == () and "Traceback" not in app.status.value
    app.prompt.value = "xylophone"
    app.button.click()
    assert "occurs in the 3 dataset captions" in app.status.value


def test_app_reports_generator_failures_and_missing_lengths(renderer, tmp_path):
    def missing_checkpoint(captions, lengths, seed):
        raise FileNotFoundError("no prior checkpoint at runs/prior/model.safetensors")

    app = SamplerApp(missing_checkpoint, renderer=renderer, out_dir=tmp_path)
    app.button.click()
    assert "file not found: no prior checkpoint" in app.status.value
    assert isinstance(app.last_error, FileNotFoundError)
    app.predict.value = True
    app.button.click()
    assert "needs a length" in app.status.value


def test_app_passes_every_control_to_a_sample_fn(clips, renderer, tmp_path):
    seen: list[SampleRequest] = []

    def sample_fn(request):
        seen.append(request)
        return [clips[0][1][: request.length or 40]] * request.num_samples

    app = SamplerApp(MotionSource("test prior", sample_fn), renderer=renderer, out_dir=tmp_path,
                     step=10)
    assert not app.guidance.disabled
    app.prompt.value = "walk"
    app.guidance.value, app.steps.value, app.solver.value = 3.5, 16, "heun"
    app.terminal.value, app.seed.value, app.num_samples.value = "nearest", 9, 1
    app.predict.value = True
    app.button.click()
    assert "success" in app.status.value
    assert seen == [SampleRequest("walk", None, 3.5, 16, "heun", "nearest", 9, 1)]
    assert app.motions[0].num_frames == 40


def test_show_display_object_holds_the_animation(clips, renderer, tmp_path):
    motion = Motion.from_features(clips[0][1][:40], text="walk")
    gif = animation_display(motion, renderer=renderer, step=4)
    frames = iio.imread(io.BytesIO(gif.data), index=None, extension=".gif")
    assert frames.shape == (10, SIZE, SIZE, 3)
    video = animation_display([motion, motion], renderer=renderer, step=4, fmt="mp4",
                              labels=["a", "b"])
    assert video.data.startswith("<video") and "data:video/mp4;base64," in video.data
    with pytest.raises(ValueError, match="fmt must be one of"):
        animation_display(motion, renderer=renderer, fmt="avi")
    with capture_output() as captured:
        assert show(motion, renderer=renderer, step=8, path=tmp_path / "walk.gif") is None
    assert [list(o.data) for o in captured.outputs] == [["image/gif", "text/plain"]]
    assert iio.imread(tmp_path / "walk.gif", index=None).shape[0] == 5


def test_exports_write_files_our_reader_and_bvhio_open(clips, renderer, tmp_path):
    motion = Motion.from_features(clips[0][1], text="walk")
    npy = to_npy(motion, tmp_path / "walk.npy")
    assert np.array_equal(np.load(npy), motion.joints)
    bvh = to_bvh(motion, tmp_path / "walk.bvh")
    back = bvh_to_humanml3d_order(read_bvh(bvh))
    assert np.abs(back - motion.joints).max() < 1e-3
    bvhio = pytest.importorskip("bvhio")
    root = bvhio.readAsHierarchy(str(bvh))
    assert len(root.layout()) == 22
    short = Motion(joints=motion.joints[:20])
    assert to_gif(short, tmp_path / "a.gif", renderer=renderer, step=5).stat().st_size > 0
    assert to_mp4(short, tmp_path / "a.mp4", renderer=renderer, step=5).stat().st_size > 0
    with pytest.raises(ValueError, match="writes .mp4"):
        to_mp4(short, tmp_path / "a.gif", renderer=renderer)


def test_open_source_falls_back_to_retrieval_or_reports_the_missing_prior(clips, renderer,
                                                                          tmp_path):
    missing = tmp_path / "no-prior-here"
    fallback = open_source(missing, dataset=clips)
    assert fallback.name.startswith("retrieval baseline")
    assert str(missing) in fallback.note and "retrieval baseline" in fallback.note
    app = SamplerApp(open_source(missing), renderer=renderer, out_dir=tmp_path)
    assert str(missing) in app.status.value
    app.button.click()
    assert "error" in app.status.value and "could not load the prior" in app.status.value
    assert app.output.outputs == ()


@pytest.fixture
def single_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_app_drives_a_mogeflow_pipeline_with_every_control(renderer, tmp_path, single_thread):
    tok = FakeTokenizer()
    config = FlowTrainConfig.for_preset("tiny", steps=2, batch_size=4, val_every=2,
                                        checkpoint_every=2)
    prior_dir = train_flow(tok, code_caption_set(tok, 8), code_caption_set(tok, 4, seed=1),
                           config, tmp_path / "prior", text_encoder=MiniLMTextEncoder(),
                           progress=False)
    app = SamplerApp(MoGeFlowPipeline.from_pretrained(prior_dir, tokenizer=tok),
                     renderer=renderer, out_dir=tmp_path, step=8)
    assert not any(getattr(app, c).disabled for c in ("guidance", "steps", "solver",
                                                      "terminal"))
    app.prompt.value, app.length.value, app.steps.value = "a person jumps", 40, 2
    app.solver.value, app.terminal.value, app.num_samples.value = "heun", "nearest", 2
    app.button.click()
    assert "success" in app.status.value, app.status.value
    assert [m.meta["solver"] for m in app.motions] == ["heun", "heun"]
    assert [m.num_frames for m in app.motions] == [40, 40]
    assert not np.array_equal(app.motions[0].features, app.motions[1].features)
