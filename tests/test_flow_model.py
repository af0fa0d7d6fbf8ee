"""The vector field: AdaLN-Zero init, masks, rotary positions, preset sizes."""

import pytest
import torch

from mogeflow.flow.model import PRESETS, FlowField, count_parameters, preset_config

P, D = 6, 32


def _inputs(b=3, n=12, length=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    cfg = preset_config("tiny", group_dim=D, text_dim=16, pooled_dim=16, velocity_head="linear")
    x = torch.randn(b, n, P, D, generator=g)
    t = torch.rand(b, generator=g)
    cond = dict(text_tokens=torch.randn(b, length, 16, generator=g),
                text_mask=torch.ones(b, length, dtype=torch.bool),
                text_pooled=torch.randn(b, 16, generator=g))
    return cfg, x, t, cond


def _randomise(model, seed=1):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(0.2 * torch.randn(p.shape, generator=g))
    return model


def test_adaln_zero_init_blocks_are_identity_and_velocity_zero():
    cfg, x, t, cond = _inputs()
    torch.manual_seed(0)
    model = FlowField(cfg)
    v = model(x, t, **cond)
    assert v.shape == x.shape and torch.count_nonzero(v) == 0
    # with the gates at zero every block returns its input unchanged
    h = torch.randn(3, 12, cfg.hidden)
    c = torch.randn(3, cfg.hidden)
    half = cfg.hidden // cfg.heads // 2
    rope = (torch.ones(12, half), torch.zeros(12, half))
    text = torch.randn(3, 5, cfg.hidden)
    keys = torch.ones(3, 1, 1, 12, dtype=torch.bool)
    tkeys = torch.ones(3, 1, 1, 5, dtype=torch.bool)
    for block in model.blocks:
        torch.testing.assert_close(block(h, c, rope, keys, text, tkeys), h, rtol=0, atol=0)
    # but the field does learn: one gradient step moves the output away from zero
    loss = (model(x, t, **cond) - 1).pow(2).mean()
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.group_out.parameters())


def test_padding_never_affects_valid_outputs():
    cfg, x, t, cond = _inputs()
    model = _randomise(FlowField(cfg)).eval()
    frame_mask = torch.ones(3, 12, dtype=torch.bool)
    frame_mask[0, 7:] = False
    frame_mask[2, 3:] = False
    text_mask = cond["text_mask"].clone()
    text_mask[1, 2:] = False
    cond = dict(cond, text_mask=text_mask)
    v = model(x, t, frame_mask=frame_mask, **cond)
    x2 = x.clone()
    x2[~frame_mask] = 100 * torch.randn_like(x2[~frame_mask])
    tokens2 = cond["text_tokens"].clone()
    tokens2[~text_mask] = 100.0
    v2 = model(x2, t, frame_mask=frame_mask, **dict(cond, text_tokens=tokens2))
    torch.testing.assert_close(v2[frame_mask], v[frame_mask], atol=1e-5, rtol=1e-5)
    assert torch.count_nonzero(v[~frame_mask]) == 0
    # a padded row gives the same valid output as the same clip alone, unpadded
    alone = model(x[:1, :7], t[:1], **{k: val[:1] for k, val in cond.items()})
    torch.testing.assert_close(alone[0], v[0, :7], atol=1e-5, rtol=1e-5)
    # sanity: changing a VALID frame does change valid outputs
    x3 = x.clone()
    x3[0, 0] += 1.0
    assert not torch.allclose(model(x3, t, frame_mask=frame_mask, **cond)[0, 1:7], v[0, 1:7])


def test_rotary_positions_break_frame_permutation_symmetry():
    cfg, x, t, cond = _inputs(b=1)
    model = _randomise(FlowField(cfg)).eval()
    v = model(x, t, **cond)
    perm = torch.randperm(12, generator=torch.Generator().manual_seed(3))
    v_perm = model(x[:, perm], t, **cond)
    assert not torch.allclose(v_perm, v[:, perm], atol=1e-4)


def test_text_changes_velocity():
    cfg, x, t, cond = _inputs()
    model = _randomise(FlowField(cfg)).eval()
    other = dict(cond, text_tokens=cond["text_tokens"].flip(0), text_pooled=cond["text_pooled"])
    assert not torch.allclose(model(x, t, **cond), model(x, t, **other), atol=1e-4)


def test_dropout_acts_in_training_only_and_every_branch_is_dropped():
    cfg, x, t, cond = _inputs()
    plain = _randomise(FlowField(cfg))
    dropped = FlowField(preset_config("tiny", group_dim=D, text_dim=16, pooled_dim=16,
                                      velocity_head="linear", dropout=0.5))
    dropped.load_state_dict(plain.state_dict())
    # evaluation (sampling, validation) is the field without dropout, bit for bit
    torch.testing.assert_close(dropped.eval()(x, t, **cond), plain.eval()(x, t, **cond),
                               rtol=0, atol=0)
    dropped.train()
    torch.manual_seed(0)
    first = dropped(x, t, **cond)
    torch.manual_seed(1)
    assert not torch.allclose(first, dropped(x, t, **cond))
    # each of the three residual branches goes through the dropout, nothing else does
    block = dropped.blocks[0]
    seen = []
    handle = block.drop.register_forward_hook(lambda m, i, o: seen.append(i[0].shape))
    dropped(x, t, **cond)
    handle.remove()
    assert seen == [(3, 12, cfg.hidden)] * 3
    with pytest.raises(ValueError, match="dropout must be in"):
        preset_config("tiny", dropout=1.0)


def test_bad_shapes_and_empty_text_mask():
    cfg, x, t, cond = _inputs()
    model = FlowField(cfg)
    with pytest.raises(ValueError, match="x must be"):
        model(x[..., :-1], t, **cond)
    with pytest.raises(ValueError, match="at least one real token"):
        model(x, t, **dict(cond, text_mask=torch.zeros(3, 5, dtype=torch.bool)))
    with pytest.raises(ValueError, match="divisible"):
        preset_config("tiny", hidden=50)
    with pytest.raises(ValueError, match="unknown preset"):
        preset_config("XL")


@pytest.mark.parametrize("name,target", [("S", 173e6), ("B", 308e6), ("M", 480e6), ("L", 690e6)])
def test_paper_preset_parameter_counts_on_meta(name, target):
    with torch.device("meta"):
        model = FlowField(preset_config(name))
    assert next(model.parameters()).is_meta
    assert abs(count_parameters(model) - target) / target < 0.05


def test_small_presets_are_small():
    sizes = {}
    for name in ("tiny", "cpu"):
        with torch.device("meta"):
            sizes[name] = count_parameters(FlowField(preset_config(name)))
    assert sizes["tiny"] < 1e6 < sizes["cpu"] < 2e7
    assert set(PRESETS) == {"tiny", "cpu", "S", "B", "M", "L"}


def test_only_the_cpu_preset_departs_from_the_papers_field_with_clip_positions():
    assert [name for name in PRESETS if preset_config(name).clip_position] == ["cpu"]
    with torch.device("meta"):
        field = FlowField(preset_config("cpu"))
    assert field.clip_position.project.weight.shape == (144, 64)


def _codebook_field(seed=2):
    cfg, x, t, cond = _inputs()
    cfg = preset_config("tiny", group_dim=D, text_dim=16, pooled_dim=16, num_codes=16,
                        velocity_head="codebook")
    books = torch.randn(P, 16, D, generator=torch.Generator().manual_seed(seed))
    return FlowField(cfg, books), books, x, t, cond


def test_codebook_head_starts_as_the_pull_to_the_codebook_mean():
    model, books, x, t, cond = _codebook_field()
    v = model(x, t, **cond)
    expected = (books.mean(1) - x) / (1 - t).clamp_min(0.05)[:, None, None, None]
    torch.testing.assert_close(v, expected)


def test_codebook_head_points_into_the_codebooks_convex_hull():
    model, books, x, t, cond = _codebook_field()
    model = _randomise(model).eval()
    with torch.no_grad():
        model.codebooks.copy_(books)  # _randomise touched parameters only; keep the books
    logits = []
    model.group_out[0].register_forward_hook(lambda m, i, o: logits.append(o))
    t = torch.tensor([0.0, 0.5, 0.99])
    v = model(x, t, **cond)
    # x + (1 - t) v is the softmax mixture of group 0's entries (up to the 0.05 floor)
    remaining = (1 - t).clamp_min(0.05)[:, None, None]
    x1_hat = x[:, :, 0] + remaining * v[:, :, 0]
    torch.testing.assert_close(x1_hat, logits[0].softmax(-1) @ books[0], atol=1e-5, rtol=1e-5)
    assert not torch.allclose(x1_hat, x[:, :, 0])  # the check is not vacuous


def test_the_head_temperature_sharpens_or_flattens_the_codebook_mixture():
    model, books, x, t, cond = _codebook_field()
    model = _randomise(model).eval()
    with torch.no_grad():
        model.codebooks.copy_(books)
    t = torch.tensor([0.0, 0.5, 0.9])
    remaining = (1 - t).clamp_min(0.05)[:, None, None]
    with torch.no_grad():
        v, logits = model.velocity_and_logits(x, t, **cond)
        torch.testing.assert_close(model(x, t, **cond, head_temperature=1.0), v)

        def endpoint(temperature):
            return x[:, :, 0] + remaining * model(x, t, **cond,
                                                  head_temperature=temperature)[:, :, 0]

        # T -> 0: each frame's likeliest entry of group 0; T large: the codebook mean
        likeliest = books[0][logits[:, :, 0].argmax(-1)]
        torch.testing.assert_close(endpoint(1e-4), likeliest, atol=1e-4, rtol=1e-4)
        mean = books[0].mean(0).expand_as(likeliest)
        torch.testing.assert_close(endpoint(1e4), mean, atol=1e-3, rtol=1e-3)
        torch.testing.assert_close(endpoint(0.5), (logits[:, :, 0] / 0.5).softmax(-1) @ books[0],
                                   atol=1e-5, rtol=1e-5)
        # the returned logits are the trained ones, whatever the temperature
        _, again = model.velocity_and_logits(x, t, **cond, head_temperature=0.5)
        torch.testing.assert_close(again, logits)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="head_temperature must be > 0"):
            model(x, t, **cond, head_temperature=bad)
    linear = FlowField(preset_config("tiny", group_dim=D, text_dim=16, pooled_dim=16,
                                     velocity_head="linear"))
    with pytest.raises(ValueError, match="needs the codebook head"):
        linear(x, t, **cond, head_temperature=0.5)


def test_codebook_head_config_and_shape_errors():
    with pytest.raises(ValueError, match="velocity_head"):
        preset_config("tiny", velocity_head="softmax")
    with pytest.raises(ValueError, match="min_remaining_time"):
        preset_config("tiny", velocity_head="codebook", min_remaining_time=0.0)
    cfg = preset_config("tiny", group_dim=D, num_codes=16, velocity_head="codebook")
    with pytest.raises(ValueError, match="codebooks must be"):
        FlowField(cfg, torch.zeros(P, 8, D))


@pytest.mark.parametrize("name", ["self_condition", "clip_position", "clip_length"])
@pytest.mark.parametrize("value", ["no", 1, None])
def test_field_switches_refuse_anything_but_a_bool(name, value):
    with pytest.raises(ValueError, match=f"{name} must be True or False, got {value!r}"):
        preset_config("cpu", **{name: value})


@pytest.mark.parametrize("option", ["clip_position", "clip_length"])
def test_a_clip_feature_starts_as_the_field_without_it_and_reads_each_clip_alone(option):
    cfg, x, t, cond = _inputs()
    with_option = preset_config("tiny", group_dim=D, text_dim=16, pooled_dim=16,
                                velocity_head="linear", **{option: True})
    torch.manual_seed(0)
    plain = _randomise(FlowField(cfg)).eval()
    model = FlowField(with_option).eval()
    # zero-initialised: at the start it is the field without the option, weight for weight
    missing, unexpected = model.load_state_dict(plain.state_dict(), strict=False)
    assert missing == [f"{option}.project.weight"] and unexpected == []
    torch.testing.assert_close(model(x, t, **cond), plain(x, t, **cond), rtol=0, atol=0)

    with torch.no_grad():
        getattr(model, option).project.weight.normal_(
            0, 0.2, generator=torch.Generator().manual_seed(2))
    frame_mask = torch.ones(3, 12, dtype=torch.bool)
    frame_mask[0, 7:] = False
    v = model(x, t, frame_mask=frame_mask, **cond)
    # positions and length are the clip's valid frames', not the padded batch's: a padded clip
    # gives what it gives alone
    alone = model(x[:1, :7], t[:1], **{k: val[:1] for k, val in cond.items()})
    torch.testing.assert_close(alone[0], v[0, :7], atol=1e-5, rtol=1e-5)
    assert torch.count_nonzero(v[0, 7:]) == 0
    # and the field reads it: same weights otherwise, different velocity
    assert not torch.allclose(v, plain(x, t, frame_mask=frame_mask, **cond), atol=1e-4)


def test_clip_position_features_are_each_frame_s_fraction_of_its_own_clip():
    from mogeflow.flow.model import clip_position_features, timestep_features

    frame_mask = torch.ones(3, 12, dtype=torch.bool)
    frame_mask[0, 7:] = False
    features = clip_position_features(frame_mask, 32)
    # a padded clip's last valid frame reads the same position as a full clip's
    ends = timestep_features(torch.ones(1), 32)[0]
    torch.testing.assert_close(features[0, 6], ends)
    torch.testing.assert_close(features[1, 11], ends)
    torch.testing.assert_close(features[:, 0], timestep_features(torch.zeros(3), 32))


def test_clip_length_features_read_the_valid_frame_count_as_a_position_index():
    from mogeflow.flow.model import clip_length_features, timestep_features

    frame_mask = torch.ones(3, 12, dtype=torch.bool)
    frame_mask[0, 7:] = False
    frame_mask[2, 3:] = False
    features = clip_length_features(frame_mask, 32)
    lengths = torch.tensor([7., 12., 3.])
    torch.testing.assert_close(features, timestep_features(lengths / 1000, 32))
    # the highest frequency turns one radian a frame
    torch.testing.assert_close(features[:, 0], torch.cos(lengths))
