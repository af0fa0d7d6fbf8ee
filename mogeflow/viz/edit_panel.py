"""The edit mode of the prompt sampler: an ipywidgets panel that regenerates part of a motion.

Choose a source motion (a dataset split's clips, given motions, or the sampler app's last
generated motion) and a mode. "regenerate": a time span in seconds, the body-part groups to
regenerate (the tokenizer's partition), a strength; "continue after" / "prefix before": how many
seconds to add (all groups of the new frames are generated). Then a prompt and whether to splice
the kept parts' features from the source (exact kept parts); Edit shows the source and the
edited motion side by side (`MoGeFlowPipeline.edit` and `MoGeFlowPipeline.continue_motion`
do the work, with `mogeflow.flow.edit`'s replacement field). Shown on its own or as
a tab beside the sampler (`EditPanel.with_sampler`). Every failure ends as a readable status
message, never as a traceback inside the widget.
"""

from __future__ import annotations

import time

import ipywidgets as widgets
from IPython.display import Image, display

from mogeflow.flow.length import MAX_FRAMES, UNIT_FRAMES
from mogeflow.motion.motion import Motion
from mogeflow.viz import media
from mogeflow.viz.loading import dataset_motions
from mogeflow.viz.renderer import Renderer
from mogeflow.viz.widgets import PanelRun, SamplerApp, status_html

LAST_GENERATED = "last generated motion (sampler)"
# panel mode -> where continue_motion adds frames (None: regenerate inside the source)
MODES = {"regenerate": None, "continue after": "end", "prefix before": "start"}


class EditPanel(PanelRun):
    """Source + span + groups + prompt + strength -> before/after animation.

    Args:
        pipeline: the `MoGeFlowPipeline` that edits (its tokenizer names the groups).
        motions: source motions to choose from (labelled by their text).
        dataset, split, count: also offer `count` clips of a dataset split.
        sampler: a `SamplerApp`; its last generated motion becomes a choice.
        renderer: draws the animations (default: the best available, 320 px).
        step: animate every step-th frame.
    """

    def __init__(self, pipeline, *, motions: list[Motion] | None = None, dataset=None,
                 split: str = "test", count: int = 6, sampler: SamplerApp | None = None,
                 renderer: Renderer | None = None, prompt: str = "a person waves both hands",
                 step: int = 2):
        self.pipeline, self.sampler, self._renderer = pipeline, sampler, renderer
        self.step = max(1, int(step))
        self.sources: dict[str, Motion] = {}
        for m in list(motions or []) + (dataset_motions(dataset, split, count)
                                        if dataset is not None else []):
            self.sources[self._label(m)] = m
        self.source_motion: Motion | None = None
        self.edited: Motion | None = None
        self.last_error: Exception | None = None
        self._build(prompt)

    def _label(self, m: Motion) -> str:
        base = f"{len(self.sources) + 1}: {m.meta.get('sample', '')} {m.text or ''}".strip()
        return base[:80]

    def _build(self, prompt: str) -> None:
        wide, style = widgets.Layout(width="98%"), {"description_width": "90px"}
        options = list(self.sources) + ([LAST_GENERATED] if self.sampler is not None else [])
        self.source = widgets.Dropdown(options=options, description="Source", layout=wide,
                                       style=style)
        self.mode = widgets.ToggleButtons(options=list(MODES), value="regenerate",
                                          description="Mode", style=style)
        self.extra = widgets.FloatSlider(value=2.0, min=UNIT_FRAMES / self._fps, max=2.0,
                                         step=UNIT_FRAMES / self._fps, description="Add (s)",
                                         style=style, readout_format=".1f", disabled=True)
        self.span = widgets.FloatRangeSlider(value=(0.0, 1.0), min=0.0, max=1.0,
                                             step=UNIT_FRAMES / self._fps, description="Span (s)",
                                             layout=wide, style=style, readout_format=".1f")
        self.groups = {name: widgets.Checkbox(value=True, description=name, indent=False,
                                              layout=widgets.Layout(width="auto"))
                       for name in self.pipeline.tokenizer.group_names}
        self.prompt = widgets.Text(value=prompt, description="Prompt", layout=wide, style=style,
                                   placeholder="describe the whole edited motion")
        self.strength = widgets.FloatSlider(value=1.0, min=0.05, max=1.0, step=0.05,
                                            description="Strength", style=style)
        defaults = self.pipeline.defaults
        self.guidance = widgets.FloatSlider(value=defaults.guidance, min=0.0, max=12.0,
                                            step=0.5, description="Guidance", style=style)
        self.steps = widgets.IntSlider(value=defaults.steps, min=2, max=128,
                                       description="Steps", style=style)
        self.seed = widgets.IntText(value=0, description="Seed", style=style)
        self.splice = widgets.Checkbox(value=False, description="exact kept parts (splice)",
                                       indent=False, tooltip="take the kept body parts' "
                                       "features from the source after decoding")
        self.button = widgets.Button(description="Edit", button_style="primary", icon="pencil")
        self.status = widgets.HTML(value=status_html("ready: choose a span and groups", "info"))
        self.output = widgets.Output(layout=widgets.Layout(min_height="40px"))
        self.source.observe(lambda _: self._source_changed(), names="value")
        self.mode.observe(lambda _: self._mode_changed(), names="value")
        self.button.on_click(lambda _: self.run())
        self.widget = widgets.VBox([
            self.source, self.mode, self.span, self.extra,
            widgets.HBox([widgets.Label("Regenerate"), *self.groups.values()]),
            self.prompt, widgets.HBox([self.strength, self.guidance]),
            widgets.HBox([self.steps, self.seed, self.splice]),
            widgets.HBox([self.button, self.status]), self.output,
        ])
        self._source_changed()

    @property
    def _fps(self) -> float:
        return float(self.pipeline.tokenizer.skeleton.fps)

    def _ipython_display_(self) -> None:
        display(self.widget)

    @classmethod
    def with_sampler(cls, sampler: SamplerApp, pipeline, **kwargs) -> widgets.Tab:
        """The sampler and an edit panel on its motions as two tabs, "Sample" and "Edit"."""
        panel = cls(pipeline, sampler=sampler, **kwargs)
        tabs = widgets.Tab(children=[sampler.widget, panel.widget])
        tabs.set_title(0, "Sample")
        tabs.set_title(1, "Edit")
        tabs.panel = panel
        return tabs

    def chosen(self) -> Motion:
        """The source motion the chooser points at."""
        if self.source.value is None:
            raise ValueError("no source motion to edit: pass motions=, dataset= or sampler=")
        if self.source.value == LAST_GENERATED:
            if not self.sampler.motions:
                raise ValueError("the sampler has not generated a motion yet: sample one first "
                                 "or choose another source")
            return self.sampler.motions[0]
        return self.sources[self.source.value]

    def _source_changed(self) -> None:
        """Fit the span slider to the chosen motion (its middle third by default) and the
        added seconds to the room left under the prior's 196 frames."""
        try:
            m = self.chosen()
        except ValueError:
            return
        frames = (m.features if m.features is not None else m.joints[1:]).shape[0]
        duration = frames // UNIT_FRAMES * UNIT_FRAMES / self._fps
        self.span.max = max(duration, self.span.step)
        third = round(duration / 3 / self.span.step) * self.span.step
        self.span.value = (third, duration - third)
        room = max(MAX_FRAMES - frames // UNIT_FRAMES * UNIT_FRAMES, UNIT_FRAMES) / self._fps
        self.extra.max = max(room, self.extra.min)
        self.extra.value = min(self.extra.value, self.extra.max)

    def _mode_changed(self) -> None:
        """Span, groups and strength belong to regeneration; the added seconds to the two
        continuation modes."""
        regenerate = MODES[self.mode.value] is None
        for control in (self.span, self.strength, *self.groups.values()):
            control.disabled = not regenerate
        self.extra.disabled = regenerate

    def run(self) -> Motion | None:
        """Edit with the current values and show before/after; None on failure (the status
        says why)."""
        return self._run(self._edit, None)

    def _edit(self) -> Motion:
        started = time.perf_counter()
        source = self.chosen()
        prompt = self.prompt.value.strip()
        if not prompt:
            raise ValueError("the prompt is empty: describe the edited motion, e.g. 'a "
                             "person walks forward while waving'")
        settings = dict(steps=int(self.steps.value), guidance=float(self.guidance.value),
                        seed=int(self.seed.value), splice=bool(self.splice.value))
        side = MODES[self.mode.value]
        if side is None:
            groups = [name for name, box in self.groups.items() if box.value]
            if not groups:
                raise ValueError("no group is ticked: tick the body parts to regenerate")
            self.status.value = status_html("editing...", "info")
            edited = self.pipeline.edit(source, prompt, seconds=tuple(self.span.value),
                                        groups=groups, strength=float(self.strength.value),
                                        **settings)
        else:
            self.status.value = status_html("continuing...", "info")
            edited = self.pipeline.continue_motion(source, prompt, float(self.extra.value),
                                                   at=side, **settings)
        self.source_motion, self.edited = source, edited
        self._show(source, edited)
        info = edited.meta["edit"]
        self.status.value = status_html(
            f"done in {time.perf_counter() - started:.1f} s: frames {info['frames'][0]}-"
            f"{info['frames'][1]}, groups {', '.join(info['groups'])}", "success")
        return edited

    def _show(self, source: Motion, edited: Motion) -> None:
        frames = self.renderer.grid_frames([source, edited], labels=["before", "after"],
                                           cols=2, step=self.step)
        self.output.append_display_data(
            Image(data=media.gif_bytes(frames, edited.fps / self.step), format="gif"))

