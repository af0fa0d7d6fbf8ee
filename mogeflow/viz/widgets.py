"""The prompt sampler: an ipywidgets app that generates, animates and exports motions.

It drives any generator (see `generators.as_source`):
- a `MoGeFlowPipeline` (all controls: guidance, steps, solver, terminal mode),
- a `RetrievalGenerator` (nearest-caption baseline; works before any prior is trained),
- a `generate_fn(captions, lengths, seed) -> list[(T, D) features]` (the evaluation contract),
- a `MotionSource` whose `sample(request: SampleRequest)` returns Motions or features.

Every failure (an empty prompt, a missing checkpoint, a generator error) ends as a readable
message in the status line, never as a traceback inside the widget.
"""

from __future__ import annotations

import base64
import html
import tempfile
import time
from pathlib import Path

import ipywidgets as widgets
import numpy as np
from IPython.display import HTML, Image, display

from mogeflow.motion.motion import Motion
from mogeflow.motion.skeleton import get_skeleton
from mogeflow.viz import export, media
from mogeflow.viz.generators import SampleRequest, as_source
from mogeflow.viz.renderer import Renderer, get_renderer

SOLVERS = ("euler", "heun", "midpoint")
TERMINAL_MODES = ("continuous", "nearest")


class PanelRun:
    """What the app's panels share: one button runs a job, any failure reaches the user as
    text in the status line (and `last_error`), the renderer is made on first use. A panel
    has `button`, `status`, `output`, `last_error` and `_renderer`."""

    @property
    def renderer(self) -> Renderer:
        if self._renderer is None:
            self._renderer = get_renderer(width=320, height=320)
        return self._renderer

    def _run(self, job, failed):
        """`job()` with the button disabled and the output cleared; on failure the status
        explains it and `failed` is returned."""
        self.button.disabled = True
        self.output.outputs = ()
        self.last_error = None
        try:
            return job()
        except Exception as error:  # noqa: BLE001 - any failure must reach the user as text
            self.last_error = error
            self._on_failure()
            self.status.value = status_html(explain_error(error), "error")
            return failed
        finally:
            self.button.disabled = False

    def _on_failure(self) -> None:
        """What else a failed job resets (nothing by default)."""


class SamplerApp(PanelRun):
    """Prompt -> animations and BVH/MP4/NPY downloads.

    Args:
        generator: a MoGeFlowPipeline, RetrievalGenerator, generate_fn or MotionSource.
        renderer: draws the animations (default: the best available, 320 px).
        out_dir: where exported files go (default: a temporary folder).
        skeleton, fps: of the features a generator returns.
        prompt: the initial prompt.
        step: animate every step-th frame (2 halves GIF size and render time).
    """

    def __init__(self, generator, *, renderer: Renderer | None = None,
                 out_dir: str | Path | None = None, skeleton: str = "humanml3d",
                 fps: float | None = None,
                 prompt: str = "a person walks forward and waves with the right hand",
                 step: int = 2):
        self.source = as_source(generator)
        self.skeleton = get_skeleton(skeleton).name
        self.fps = float(fps or get_skeleton(skeleton).fps)
        self._renderer = renderer
        self.out_dir = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="mogeflow-"))
        self.step = max(1, int(step))
        self.motions: list[Motion] = []
        self.files: list[dict[str, Path]] = []
        self.last_error: Exception | None = None
        self._build(prompt)

    def _build(self, prompt: str) -> None:
        wide = widgets.Layout(width="98%")
        style = {"description_width": "90px"}
        self.prompt = widgets.Text(value=prompt, description="Prompt", layout=wide, style=style,
                                   placeholder="describe a motion")
        self.length = widgets.IntSlider(value=120, min=40, max=196, step=4,
                                        description="Frames", style=style)
        self.predict = widgets.Checkbox(value=False, description="predict",
                                        indent=False, layout=widgets.Layout(width="90px"))
        start = {"guidance": 6.0, "steps": 32, "solver": "euler", "terminal": "continuous",
                 **self.source.defaults}  # a pipeline's own settings when it has them
        self.guidance = widgets.FloatSlider(value=start["guidance"], min=0.0, max=12.0,
                                            step=0.5, description="Guidance", style=style)
        self.steps = widgets.IntSlider(value=start["steps"], min=2, max=128,
                                       description="Steps", style=style)
        self.solver = widgets.Dropdown(options=SOLVERS, value=start["solver"],
                                       description="Solver", style=style)
        self.terminal = widgets.Dropdown(options=TERMINAL_MODES, value=start["terminal"],
                                         description="Terminal", style=style)
        self.seed = widgets.IntText(value=0, description="Seed", style=style)
        self.num_samples = widgets.IntSlider(value=2, min=1, max=6, description="Samples",
                                             style=style)
        for name in self.source.ignored:
            control = getattr(self, name)
            control.disabled = True
            control.tooltip = "this generator does not use it"
        self.button = widgets.Button(description="Sample", button_style="primary",
                                     icon="play")
        self.progress = widgets.IntProgress(value=0, min=0, max=1, description="",
                                            layout=widgets.Layout(width="240px"))
        note = f" ({self.source.note})" if self.source.note else ""
        self.status = widgets.HTML(value=status_html(f"ready: {self.source.name}{note}", "info"))
        self.output = widgets.Output(layout=widgets.Layout(min_height="40px"))
        self.downloads = widgets.HTML(value="")
        self.button.on_click(lambda _: self.sample())
        self.widget = widgets.VBox([
            self.prompt,
            widgets.HBox([self.length, self.predict]),
            widgets.HBox([self.guidance, self.steps]),
            widgets.HBox([self.solver, self.terminal]),
            widgets.HBox([self.seed, self.num_samples]),
            widgets.HBox([self.button, self.progress, self.status]),
            self.output, self.downloads,
        ])

    def _ipython_display_(self) -> None:
        display(self.widget)

    def request(self) -> SampleRequest:
        """The current control values, checked."""
        prompt = self.prompt.value.strip()
        if not prompt:
            raise ValueError("the prompt is empty: describe a motion, e.g. 'a person jumps'")
        return SampleRequest(prompt=prompt, length=None if self.predict.value
                             else int(self.length.value), guidance=float(self.guidance.value),
                             steps=int(self.steps.value), solver=self.solver.value,
                             terminal=self.terminal.value, seed=int(self.seed.value),
                             num_samples=int(self.num_samples.value))

    def sample(self) -> list[Motion]:
        """Generate with the current values, show the animation, write the downloads.
        Returns the motions ([] on failure; the status says why)."""
        self.downloads.value = ""
        return self._run(self._sample, [])

    def _sample(self) -> list[Motion]:
        started = time.perf_counter()
        request = self.request()
        self.progress.max, self.progress.value = 2 + 2 * request.num_samples, 0
        self.status.value = status_html(f"sampling {request.num_samples} motion(s)...", "info")
        motions = [self._as_motion(x, request) for x in self.source.sample(request)]
        if not motions:
            raise ValueError("the generator returned no motions")
        self.progress.value += 1
        self.motions, self.files = motions, []
        frames = self._show(motions)
        self._export(motions, frames)
        self.progress.value = self.progress.max
        self.status.value = status_html(
            f"done: {len(motions)} motion(s) in {time.perf_counter() - started:.1f} s",
            "success")
        return motions

    def _on_failure(self) -> None:
        self.progress.value = 0

    def _as_motion(self, item, request: SampleRequest) -> Motion:
        if isinstance(item, Motion):
            return item
        return Motion.from_features(np.asarray(item, dtype=np.float32), fps=self.fps,
                                    skeleton=self.skeleton, text=request.prompt,
                                    meta={"seed": request.seed})

    def _show(self, motions: list[Motion]) -> list[np.ndarray]:
        """Display one animated grid of all samples; return each sample's frames."""
        stacks = []
        for i, m in enumerate(motions):
            label = f"sample {i + 1}" + (f" (seed {m.meta['seed']})" if "seed" in m.meta else "")
            stacks.append(self.renderer.frames(m, step=self.step, label=label))
            self.progress.value += 1
        grid = media.tile(stacks, cols=min(3, len(stacks)), background="#FFFFFF")
        self.output.append_display_data(
            Image(data=media.gif_bytes(grid, motions[0].fps / self.step), format="gif"))
        retrieved = [m.meta["retrieved_caption"] for m in motions if "retrieved_caption" in m.meta]
        if retrieved:
            items = "".join(f"<li>sample {i + 1}: {html.escape(c)}</li>"
                            for i, c in enumerate(retrieved))
            self.output.append_display_data(
                HTML(f"<small>retrieved captions:<ul>{items}</ul></small>"))
        return stacks

    def _export(self, motions: list[Motion], frames: list[np.ndarray]) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        links = []
        for i, (m, stack) in enumerate(zip(motions, frames, strict=True)):
            base = self.out_dir / f"sample-{stamp}-{i + 1}"
            files = {"bvh": export.to_bvh(m, base.with_suffix(".bvh")),
                     "mp4": media.write_mp4(stack, base.with_suffix(".mp4"), m.fps / self.step),
                     "npy": export.to_npy(m, base.with_suffix(".npy"))}
            self.files.append(files)
            links.append(f"sample {i + 1}: " + " · ".join(download_link(p) for p in
                                                            files.values()))
            self.progress.value += 1
        self.downloads.value = "<br>".join(links)


def download_link(path: Path) -> str:
    """An <a download> link carrying the file inline, so it works without a file server."""
    mime = {".bvh": "text/plain", ".mp4": "video/mp4", ".npy": "application/octet-stream"}
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<a download="{html.escape(path.name)}" '
            f'href="data:{mime.get(path.suffix, "application/octet-stream")};base64,{data}">'
            f"{path.suffix[1:].upper()}</a>")


_COLOURS = {"info": "#555555", "success": "#1B7F3B", "error": "#B00020"}


def status_html(text: str, kind: str) -> str:
    return (f'<span class="mogeflow-status mogeflow-{kind}" '
            f'style="color:{_COLOURS[kind]}">{html.escape(text)}</span>')


def explain_error(error: Exception) -> str:
    """One readable line for the status: what failed and what to do."""
    if isinstance(error, FileNotFoundError):
        return f"file not found: {error}"
    message = str(error) or type(error).__name__
    return f"{message}" if isinstance(error, ValueError) else f"{type(error).__name__}: {message}"
