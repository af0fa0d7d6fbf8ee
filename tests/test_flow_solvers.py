"""Path, solvers and guidance: exact answers on known fields."""

import pytest
import torch

from mogeflow.flow.guidance import GuidedVelocity
from mogeflow.flow.path import RectifiedPath
from mogeflow.flow.solvers import SOLVERS, integrate
from mogeflow.text.encoders import TextEmbedding


@pytest.mark.parametrize("solver", sorted(SOLVERS))
@pytest.mark.parametrize("steps", [1, 3, 10])
def test_constant_field_reaches_endpoint_exactly(solver, steps):
    x_0 = torch.randn(4, 5, dtype=torch.float64)
    c = torch.randn(4, 5, dtype=torch.float64)
    x_1 = integrate(lambda x, t: c, x_0, steps=steps, solver=solver)
    torch.testing.assert_close(x_1, x_0 + c, rtol=0, atol=1e-12)


@pytest.mark.parametrize("steps", [1, 4, 7])
def test_time_linear_field_exact_answers(steps):
    # dx/dt = 2t: true x(1) = x_0 + 1; Euler's left sums give exactly (N - 1) / N,
    # the second-order solvers integrate a linear function exactly.
    x_0 = torch.zeros(3, 2, dtype=torch.float64)
    field = lambda x, t: 2 * t[:, None].expand_as(x)  # noqa: E731
    euler = integrate(field, x_0, steps=steps, solver="euler")
    torch.testing.assert_close(euler, x_0 + (steps - 1) / steps, rtol=0, atol=1e-12)
    for solver in ("heun", "midpoint"):
        torch.testing.assert_close(integrate(field, x_0, steps=steps, solver=solver),
                                   x_0 + 1.0, rtol=0, atol=1e-12)


@pytest.mark.parametrize("solver,order", [("euler", 1), ("heun", 2), ("midpoint", 2)])
def test_convergence_order_on_exponential(solver, order):
    # dx/dt = x from x_0 = 1: x(1) = e. Halving dt divides the error by 2^order.
    x_0 = torch.ones(1, 1, dtype=torch.float64)
    errs = [abs(float(integrate(lambda x, t: x, x_0, steps=n, solver=solver)) - torch.e)
            for n in (20, 40)]
    assert errs[0] / errs[1] == pytest.approx(2 ** order, rel=0.08)


def test_straight_path_sample():
    x_0, x_1 = torch.randn(3, 4, 2), torch.randn(3, 4, 2)
    t = torch.tensor([0.0, 0.25, 1.0])
    s = RectifiedPath().sample(x_0, x_1, t)
    torch.testing.assert_close(s.x_t[0], x_0[0])
    torch.testing.assert_close(s.x_t[1], 0.75 * x_0[1] + 0.25 * x_1[1])
    torch.testing.assert_close(s.x_t[2], x_1[2])
    torch.testing.assert_close(s.dx_t, x_1 - x_0)
    # following the target velocity from x_t for the remaining time lands on x_1
    torch.testing.assert_close(s.x_t + (1 - t)[:, None, None] * s.dx_t, x_1)
    with pytest.raises(ValueError, match="t must be"):
        RectifiedPath().sample(x_0, x_1, t[:2])


def test_bad_solver_and_steps():
    x = torch.zeros(1, 1)
    with pytest.raises(ValueError, match="unknown solver"):
        integrate(lambda x, t: x, x, steps=2, solver="rk4")
    for steps in (0, -1, 2.5):
        with pytest.raises(ValueError, match="steps"):
            integrate(lambda x, t: x, x, steps=steps)


class _TextShiftModel(torch.nn.Module):
    """v = pooled text mean broadcast over x, plus x: conditional and unconditional differ."""

    def __init__(self):
        super().__init__()
        self.calls = 0

    def forward(self, x, t, *, text_tokens, text_mask, text_pooled, frame_mask):
        self.calls += 1
        shift = text_pooled.mean(-1).view(-1, *([1] * (x.dim() - 1)))
        return (x + shift) * frame_mask[..., None, None]


def _emb(b, value):
    return TextEmbedding(torch.full((b, 3, 4), value), torch.ones(b, 3, dtype=torch.bool),
                         torch.full((b, 4), value))


def test_guidance_convention_and_single_batched_forward():
    model = _TextShiftModel()
    x = torch.randn(2, 5, 6, 8)
    t = torch.full((2,), 0.3)
    mask = torch.ones(2, 5, dtype=torch.bool)
    cond, uncond = _emb(2, 3.0), _emb(1, -1.0)
    v_c = model(x, t, **cond.as_conditions(), frame_mask=mask)
    v_u = model(x, t, **_emb(2, -1.0).as_conditions(), frame_mask=mask)
    for s in (0.0, 1.0, 2.5, 6.0):
        model.calls = 0
        v = GuidedVelocity(model, cond, uncond, s, mask)(x, t)
        assert model.calls == 1
        torch.testing.assert_close(v, v_u + s * (v_c - v_u))
    torch.testing.assert_close(GuidedVelocity(model, cond, uncond, 1.0, mask)(x, t), v_c)
    torch.testing.assert_close(GuidedVelocity(model, cond, uncond, 0.0, mask)(x, t), v_u)
    with pytest.raises(ValueError, match="guidance"):
        GuidedVelocity(model, cond, uncond, -0.5, mask)


def test_guidance_interval_guides_inside_and_runs_the_conditional_field_alone_outside():
    model = _TextShiftModel()
    x = torch.randn(2, 5, 6, 8)
    mask = torch.ones(2, 5, dtype=torch.bool)
    cond, uncond = _emb(2, 3.0), _emb(1, -1.0)
    guided = GuidedVelocity(model, cond, uncond, 4.0, mask, interval=(0.25, 0.75))
    for at, inside in ((0.1, False), (0.25, True), (0.5, True), (0.75, True), (0.9, False)):
        t = torch.full((2,), at)
        v_c = model(x, t, **cond.as_conditions(), frame_mask=mask)
        v_u = model(x, t, **_emb(2, -1.0).as_conditions(), frame_mask=mask)
        model.calls = 0
        v = guided(x, t)
        assert model.calls == 1
        torch.testing.assert_close(v, v_u + 4.0 * (v_c - v_u) if inside else v_c)
    # rows at different times: each row guided by its own t
    t = torch.tensor([0.1, 0.5])
    v_c = model(x, t, **cond.as_conditions(), frame_mask=mask)
    v_u = model(x, t, **_emb(2, -1.0).as_conditions(), frame_mask=mask)
    v = guided(x, t)
    torch.testing.assert_close(v[0], v_c[0])
    torch.testing.assert_close(v[1], (v_u + 4.0 * (v_c - v_u))[1])
    for bad in ((0.5, 0.5), (0.8, 0.2), (-0.1, 0.5), (0.2, 1.5)):
        with pytest.raises(ValueError, match="guidance interval"):
            GuidedVelocity(model, cond, uncond, 4.0, mask, interval=bad)
