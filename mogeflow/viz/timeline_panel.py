"""The timeline mode of the prompt sampler: rows of prompt + seconds composed into one long
motion (`MoGeFlowPipeline.compose`).

Each row is a prompt and its duration; rows are added, removed and moved up or down; the
transition slider sets the seconds regenerated around each boundary. Compose generates the
whole timeline, plays it as one animation and offers BVH, MP4 and NPY downloads.
Shown on its own or as a tab beside the sampler (`TimelinePanel.add_to`). Every failure ends
as a readable status message, never as a traceback inside the widget.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import ipywidgets as widgets
from IPython.display import Image, display

from mogeflow.flow.length import UNIT_FRAMES
from mogeflow.motion.motion import Motion
from mogeflow.viz import export, media
from mogeflow.viz.renderer import Renderer
from mogeflow.viz.widgets import PanelRun, download_link, status_html

DEFAULT_ROWS = (("a person walks forward", 6.0), ("a person jumps in place", 5.0),
                ("a person turns around and walks back", 6.0))
MAX_ROW_SECONDS = 600.0


@dataclass
class TimelineRow:
    """The widgets of one row: its prompt, seconds and up / down / remove buttons."""

    prompt: widgets.Text
    seconds: widgets.BoundedFloatText
    up: widgets.Button
    down: widgets.Button
    remove: widgets.Button
    box: widgets.HBox


class TimelinePanel(PanelRun):
    """Rows of prompt + seconds -> one composed motion, its animation and downloads.

    Args:
        pipeline: the `MoGeFlowPipeline` that composes.
        rows: the initial (prompt, seconds) rows (default: three).
        renderer: draws the animation (default: the best available, 320 px).
        out_dir: where exported files go (default: a temporary folder).
        step: animate every step-th frame.
    """

    def __init__(self, pipeline, *, rows=DEFAULT_ROWS, renderer: Renderer | None = None,
                 out_dir: str | Path | None = None, step: int = 2):
        self.pipeline, self._renderer = pipeline, renderer
        self.step = max(1, int(step))
        self.out_dir = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="mogeflow-"))
        self.rows: list[TimelineRow] = []
        self.motion: Motion | None = None
        self.files: dict[str, Path] = {}
        self.last_error: Exception | None = None
        self._build()
        for prompt, seconds in rows:
            self.add_row(prompt, seconds)

    @property
    def _unit(self) -> float:
        return UNIT_FRAMES / float(self.pipeline.tokenizer.skeleton.fps)

    def _build(self) -> None:
        style = {"description_width": "90px"}
        defaults = self.pipeline.defaults
        self.row_box = widgets.VBox([])
        self.add_button = widgets.Button(description="Add row", icon="plus")
        self.total = widgets.HTML(value="")
        self.transition = widgets.FloatSlider(value=2.0, min=0.0, max=4.0, step=self._unit,
                                              description="Transition (s)", style=style,
                                              readout_format=".1f")
        self.guidance = widgets.FloatSlider(value=defaults.guidance, min=0.0, max=12.0,
                                            step=0.5, description="Guidance", style=style)
        self.steps = widgets.IntSlider(value=defaults.steps, min=2, max=128,
                                       description="Steps", style=style)
        self.seed = widgets.IntText(value=0, description="Seed", style=style)
        self.button = widgets.Button(description="Compose", button_style="primary",
                                     icon="film")
        self.status = widgets.HTML(value=status_html("ready: edit the rows, then Compose",
                                                     "info"))
        self.output = widgets.Output(layout=widgets.Layout(min_height="40px"))
        self.downloads = widgets.HTML(value="")
        self.add_button.on_click(lambda _: self.add_row())
        self.button.on_click(lambda _: self.run())
        self.widget = widgets.VBox([
            self.row_box, widgets.HBox([self.add_button, self.total]),
            widgets.HBox([self.transition, self.guidance]),
            widgets.HBox([self.steps, self.seed]),
            widgets.HBox([self.button, self.status]), self.output, self.downloads,
        ])

    def _ipython_display_(self) -> None:
        display(self.widget)

    @classmethod
    def with_sampler(cls, sampler, pipeline, **kwargs) -> widgets.Tab:
        """The sampler and a timeline panel as two tabs, "Sample" and "Timeline"."""
        tabs = widgets.Tab(children=[sampler.widget])
        tabs.set_title(0, "Sample")
        return cls(pipeline, **kwargs).add_to(tabs)

    def add_to(self, tabs: widgets.Tab, title: str = "Timeline") -> widgets.Tab:
        """Append this panel as a tab (e.g. to `EditPanel.with_sampler`'s); returns `tabs`."""
        tabs.children = (*tabs.children, self.widget)
        tabs.set_title(len(tabs.children) - 1, title)
        tabs.timeline = self
        return tabs

    # -- rows -----------------------------------------------------------------------------
    def add_row(self, prompt: str = "", seconds: float = 4.0) -> TimelineRow:
        """Append a row (an empty prompt to fill in by default)."""
        text = widgets.Text(value=prompt, placeholder="describe this part of the motion",
                            layout=widgets.Layout(width="60%"))
        secs = widgets.BoundedFloatText(value=seconds, min=self._unit, max=MAX_ROW_SECONDS,
                                        step=self._unit, description="s",
                                        layout=widgets.Layout(width="130px"),
                                        style={"description_width": "20px"})
        buttons = [widgets.Button(icon=icon, tooltip=tip, layout=widgets.Layout(width="36px"))
                   for icon, tip in (("arrow-up", "move up"), ("arrow-down", "move down"),
                                     ("trash", "remove"))]
        row = TimelineRow(text, secs, *buttons, widgets.HBox([text, secs, *buttons]))
        row.up.on_click(lambda _: self.move_row(self.rows.index(row), -1))
        row.down.on_click(lambda _: self.move_row(self.rows.index(row), 1))
        row.remove.on_click(lambda _: self.remove_row(self.rows.index(row)))
        secs.observe(lambda _: self._refresh(), names="value")
        self.rows.append(row)
        self._refresh()
        return row

    def remove_row(self, index: int) -> None:
        del self.rows[index]
        self._refresh()

    def move_row(self, index: int, delta: int) -> None:
        """Move row `index` by `delta` places (clamped at the ends)."""
        to = min(max(index + delta, 0), len(self.rows) - 1)
        self.rows.insert(to, self.rows.pop(index))
        self._refresh()

    def _refresh(self) -> None:
        self.row_box.children = [r.box for r in self.rows]
        for i, r in enumerate(self.rows):
            r.up.disabled, r.down.disabled = i == 0, i == len(self.rows) - 1
        seconds = sum(r.seconds.value for r in self.rows)
        self.total.value = f"<span class='mogeflow-total'>{len(self.rows)} row(s), " \
                           f"{seconds:.1f} s</span>"

    def timeline(self) -> list[tuple[str, float]]:
        """The rows as (prompt, seconds), checked for empty prompts (the pipeline checks the
        rest)."""
        rows = [(r.prompt.value.strip(), float(r.seconds.value)) for r in self.rows]
        empty = [i + 1 for i, (p, _) in enumerate(rows) if not p]
        if empty:
            raise ValueError(f"row {empty[0]} has no prompt: describe that part of the motion "
                             "or remove the row")
        return rows

    # -- compose --------------------------------------------------------------------------
    def run(self) -> Motion | None:
        """Compose the rows, play the result, write the downloads; None on failure (the
        status says why)."""
        self.downloads.value = ""
        return self._run(self._compose, None)

    def _compose(self) -> Motion:
        started = time.perf_counter()
        timeline = self.timeline()
        self.status.value = status_html(f"composing {len(timeline)} row(s)...", "info")
        motion = self.pipeline.compose(timeline,
                                       transition_seconds=float(self.transition.value),
                                       steps=int(self.steps.value),
                                       guidance=float(self.guidance.value),
                                       seed=int(self.seed.value))
        self.motion = motion
        frames = self.renderer.frames(motion, step=self.step,
                                      label=f"{len(timeline)} rows, {motion.duration:.1f} s")
        self.output.append_display_data(
            Image(data=media.gif_bytes(frames, motion.fps / self.step), format="gif"))
        self._export(motion, frames)
        self.status.value = status_html(
            f"done: {motion.num_frames} frames ({motion.duration:.1f} s) in "
            f"{time.perf_counter() - started:.1f} s", "success")
        return motion

    def _export(self, motion: Motion, frames) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        base = self.out_dir / f"timeline-{time.strftime('%Y%m%d-%H%M%S')}"
        self.files = {"bvh": export.to_bvh(motion, base.with_suffix(".bvh")),
                      "mp4": media.write_mp4(frames, base.with_suffix(".mp4"),
                                             motion.fps / self.step),
                      "npy": export.to_npy(motion, base.with_suffix(".npy"))}
        self.downloads.value = "timeline: " + " · ".join(download_link(p) for p in
                                                         self.files.values())
