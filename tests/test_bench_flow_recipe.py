"""bench/flow_recipe.py: the categorical prior's config for a lever changes what the lever
changes and keeps the prior's own tuned settings otherwise."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.flow_recipe import lever_config, masked_lever_config  # noqa: E402
from mogeflow.baselines.masked import TUNED_DROPOUT, TUNED_LR  # noqa: E402


def test_the_cpu_preset_lever_keeps_the_categorical_priors_own_lr_and_dropout():
    config = masked_lever_config("endpoint_code_ce", 3000)
    assert (config.lr, config.model.dropout) == (TUNED_LR["cpu"], TUNED_DROPOUT["cpu"])
    assert lever_config("endpoint_code_ce", 3000).field_config.dropout == 0.0


@pytest.mark.parametrize("name, dropout", [("dropout0", 0.0), ("dropout0.1", 0.1),
                                           ("dropout0.2", 0.2)])
def test_a_dropout_lever_sets_both_priors_dropout(name, dropout):
    assert masked_lever_config(name, 3000).model.dropout == dropout
    assert lever_config(name, 3000).field_config.dropout == dropout


def test_a_body_lever_changes_the_body_and_keeps_the_tuned_dropout():
    config = masked_lever_config("deep6", 3000)
    assert (config.model.depth, config.model.hidden) == (6, 120)
    assert config.model.dropout == TUNED_DROPOUT["cpu"]


def test_an_lr_lever_sets_both_priors_lr():
    assert masked_lever_config("lr5e-4", 3000).lr == lever_config("lr5e-4", 3000).lr == 5e-4


def test_a_lever_of_the_flows_loss_alone_is_refused():
    with pytest.raises(SystemExit, match="time_sampling"):
        masked_lever_config("cpu_logit_normal", 3000)


def test_a_training_seed_reaches_both_priors_and_their_cache_keys():
    from dataclasses import replace

    from bench.flow_recipe import _run_folder

    flow, masked = lever_config("clip_position", 3000, 1), masked_lever_config("clip_position",
                                                                               3000, 1)
    assert (flow.seed, masked.seed) == (1, 1)
    assert replace(flow, seed=0) == lever_config("clip_position", 3000)
    tokenizer = type("Tokenizer", (), {"fingerprint": "f" * 64})()
    folders = {_run_folder(Path("r"), "flow", tokenizer, lever_config("clip_position", 3000, s))
               for s in (0, 1)}
    assert len(folders) == 2


def test_the_cpu_preset_reads_clip_positions_and_the_paper_levers_do_not():
    # clip_position is the cpu preset's default: its lever is the preset under another name
    assert lever_config("clip_position", 3000) == lever_config("endpoint_code_ce", 3000)
    assert masked_lever_config("endpoint_code_ce", 3000).model.clip_position
    for name in ("paper", "logit_normal", "code_ce", "no_clip_position"):
        assert not lever_config(name, 3000).field_config.clip_position, name
    assert not masked_lever_config("no_clip_position", 3000).model.clip_position


def test_the_clip_length_lever_adds_the_length_to_both_priors_and_keeps_the_positions():
    from dataclasses import replace

    flow, masked = lever_config("clip_length", 3000), masked_lever_config("clip_length", 3000)
    preset = lever_config("endpoint_code_ce", 3000)
    assert flow.field_config == replace(preset.field_config, clip_length=True)
    assert replace(flow, field_config=preset.field_config) == preset
    assert masked.model.clip_length and masked.model.clip_position
    base = masked_lever_config("endpoint_code_ce", 3000)
    assert masked == replace(base, model=replace(base.model, clip_length=True))


@pytest.mark.parametrize("name, setting, value", [("code_ce_geometric", "code_ce_smoothing", 0.03),
                                                  ("code_ce3", "code_ce_weight", 3.0)])
def test_a_code_loss_lever_changes_the_flow_alone(name, setting, value):
    from dataclasses import replace

    preset = lever_config("endpoint_code_ce", 3000)
    assert lever_config(name, 3000) == replace(preset, **{setting: value})
    with pytest.raises(SystemExit, match=setting):
        masked_lever_config(name, 3000)


@pytest.mark.parametrize("name, head", [("size_S", "codebook"), ("size_S_linear_head", "linear")])
def test_a_size_lever_gives_both_priors_the_papers_S_body_and_its_own_lr(name, head):
    from mogeflow.flow.model import PRESETS

    # the linear-head lever changes the flow's loss too: its categorical partner is size_S's
    flow, masked = lever_config(name, 3000), masked_lever_config("size_S", 3000)
    s = PRESETS["S"]
    for body in (flow.field_config, masked.model):
        assert (body.hidden, body.depth, body.heads) == (s["hidden"], s["depth"], s["heads"])
        assert body.clip_position
    assert flow.field_config.velocity_head == head
    assert (flow.code_ce_weight > 0) == (head == "codebook")
    assert flow.lr == masked.lr == 3e-4 and flow.warmup_steps == masked.warmup_steps == 500
    assert masked.model.dropout == TUNED_DROPOUT["cpu"]
    if head == "linear":
        with pytest.raises(SystemExit, match="code_ce_weight"):
            masked_lever_config(name, 3000)


def test_a_cuda_device_without_cuda_is_refused_before_any_work(monkeypatch):
    import torch

    from bench.common import check_device

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(SystemExit, match="--device cuda asked for, but torch sees no CUDA"):
        check_device("cuda")
    check_device("cpu")
