"""The `mogeflow` command's output."""

from __future__ import annotations

import dataclasses

from mogeflow.cli import main, preset_table
from mogeflow.pipeline_runner import PRESETS, Preset


def test_presets_prints_a_table(capsys):
    assert main(["presets"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split() == ["setting", *PRESETS]
    assert set(lines[1].replace(" ", "")) == {"-"}
    table = lines[2:lines.index("")]
    rows = {line.split()[0]: line.split()[1:] for line in table}
    assert list(rows) == [f.name for f in dataclasses.fields(Preset)
                          if f.name not in ("name", "prompts", "notebooks")]
    assert rows["tokenizer_steps"] == [str(p.tokenizer_steps) for p in PRESETS.values()]
    assert rows["ablation_results"] == ["-", "bench/results/quality_cpu.json", "-", "-"]
    start = lines[0].index("paper")  # the columns line up under their headers
    assert all(line[start:] == line.split()[-1] for line in table)
    assert "{" not in out and "'" not in out and "notebooks" not in out
    prompts = PRESETS["tiny"].prompts
    assert lines[-len(prompts) - 1:] == ["prompts of every preset:",
                                         *(f"  {p}" for p in prompts)]


def test_presets_with_their_own_prompts_list_each():
    presets = {"a": PRESETS["tiny"], "b": dataclasses.replace(PRESETS["tiny"], name="b",
                                                             prompts=("a person sits",))}
    table = preset_table(presets)
    assert "prompts of a:\n  a person walks forward" in table
    assert table.endswith("prompts of b:\n  a person sits")
