"""The one training loop: its own semantics on a toy task, then every trainer that uses it
resumes bit-identically (2 x 10 steps == 20) and trains the same under 2 DDP processes as under
one on the same global batch (the masked prior and the evaluator here; the flow prior and the
tokenizer in their own modules)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp
from eval_corpus import fixture_corpus as fixture_corpus_fixture
from eval_corpus import one_thread as one_thread_fixture

from mogeflow.fingerprint import FingerprintMismatch
from mogeflow.training import (
    CHECKPOINT,
    HISTORY,
    LoopConfig,
    StepOutput,
    TrainTask,
    fit,
    init_distributed,
    plateau,
    read_jsonl,
    shutdown_distributed,
)
from mogeflow.training.history import Panel
from mogeflow.training.plots import history_figure

HERE = Path(__file__).resolve().parent
fixture_corpus = fixture_corpus_fixture
one_thread = one_thread_fixture


@dataclass
class _ToyConfig:
    steps: int = 20
    batch_size: int = 8
    lr: float = 0.3
    warmup_steps: int = 2
    ema_decay: float | None = 0.9
    val_every: int = 5
    checkpoint_every: int = 10
    grad_clip: float = 1.0
    seed: int = 3
    note: str = "not a loop setting"


class _Regression(TrainTask):
    """y = x @ w_true + noise from the step's generator: a loss the loop must drive down."""

    name = "toy"

    def __init__(self, config: _ToyConfig, partner: str = "a" * 64):
        torch.manual_seed(config.seed)
        self.model, self.config, self.num_samples = torch.nn.Linear(4, 1), config, 64
        self.x = torch.linspace(-1, 1, 256).reshape(64, 4)
        self.y = self.x @ torch.tensor([[1.0], [-2.0], [0.5], [3.0]])
        self.partner = partner

    def loss(self, model, step, sampler):
        idx = sampler.local_indices(step)
        noise = 0.01 * torch.randn(len(idx), 1, generator=sampler.step_generator(step))
        loss = (model(self.x[idx]) - self.y[idx] - noise).pow(2).mean()
        return StepOutput(loss, {"mse": loss.detach()})

    def validate(self, model, step):
        return {"mse": float((model(self.x) - self.y).pow(2).mean())}

    def partners(self):
        return {"data_fingerprint": self.partner}


def _fit(config, out, **kw):
    return fit(_Regression(config, kw.pop("partner", "a" * 64)), LoopConfig.of(config), out,
               ctx=init_distributed("cpu"), progress=False, **kw)


def test_loop_settings_come_from_the_trainer_config_and_are_checked():
    loop = LoopConfig.of(_ToyConfig())
    assert (loop.steps, loop.lr, loop.ema_decay, loop.log_every) == (20, 0.3, 0.9, 1)
    for bad, match in ((dict(steps=0), "steps must be >= 1"), (dict(lr=float("nan")), "lr"),
                       (dict(ema_decay=1.0), "ema_decay"), (dict(val_every=-1), "val_every"),
                       (dict(schedule="linear"), "lr schedule")):
        with pytest.raises(ValueError, match=match):
            dataclasses.replace(loop, **bad)


def test_fit_learns_validates_and_averages_with_warm_up(tmp_path):
    result = _fit(_ToyConfig(), tmp_path)
    assert result.finished and result.step == 20
    history = read_jsonl(tmp_path / HISTORY)
    assert history == result.history and [r["step"] for r in history] == list(range(1, 21))
    val = [r for r in history if "val_mse" in r]
    assert [r["step"] for r in val] == [5, 10, 15, 20]
    untrained = _Regression(_ToyConfig())
    assert val[-1]["val_mse"] < 0.05 * untrained.validate(untrained.model, 0)["mse"]
    assert all(r["grad_norm"] >= 0 and r["lr"] > 0 for r in history)
    # warm-up: after 20 steps the 0.9-decay average has left the initialisation behind
    init = _Regression(_ToyConfig()).model.weight
    w, avg = result.model.weight, result.averaged.weight
    assert (avg - w).norm() < 0.5 * (init - w).norm()
    assert not torch.equal(avg, w)


def test_stop_and_resume_is_bit_identical_and_rewrites_the_history(tmp_path):
    straight = _fit(_ToyConfig(), tmp_path / "a")
    stopped = _fit(_ToyConfig(), tmp_path / "b", stop_at=10)
    assert not stopped.finished and stopped.step == 10
    # a record logged after the checkpoint (as a crash would leave) must not survive resume
    with open(tmp_path / "b" / HISTORY, "a") as f:
        f.write(json.dumps({"step": 11, "mse": -1.0}) + "\n")
    resumed = _fit(_ToyConfig(), tmp_path / "b")
    for a, b in ((straight.model, resumed.model), (straight.averaged, resumed.averaged)):
        for (k, ta), tb in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
            assert torch.equal(ta, tb), k
    assert resumed.history == straight.history == read_jsonl(tmp_path / "b" / HISTORY)
    # a finished run called again trains nothing
    again = _fit(_ToyConfig(), tmp_path / "b")
    assert again.step == 20 and torch.equal(again.model.weight, straight.model.weight)


def test_resume_refuses_other_settings_and_other_partners(tmp_path):
    _fit(_ToyConfig(), tmp_path, stop_at=10)
    with pytest.raises(ValueError, match=r"other _ToyConfig settings \(differing: \['lr'\]\)"):
        _fit(_ToyConfig(lr=0.1), tmp_path)
    with pytest.raises(FingerprintMismatch, match="data"):
        _fit(_ToyConfig(), tmp_path, partner="b" * 64)
    start_over = _fit(_ToyConfig(lr=0.1), tmp_path, resume=False)
    assert start_over.finished and read_jsonl(tmp_path / HISTORY)[0]["step"] == 1
    with pytest.raises(ValueError, match="stop_at"):
        _fit(_ToyConfig(), tmp_path / "c", stop_at=0)


def test_no_ema_exports_the_trained_weights_and_no_folder_writes_nothing(tmp_path):
    result = _fit(_ToyConfig(ema_decay=None), None)
    assert result.averaged is result.model and result.finished
    assert not any(tmp_path.iterdir())


def test_history_figure_draws_every_trainer_panel_and_refuses_foreign_keys():
    history = [{"step": s, "mse": 1.0 / s, **({"val_mse": 2.0 / s} if s % 5 == 0 else {})}
               for s in range(1, 21)]
    fig = history_figure(history, (Panel("loss", ("mse", "val_mse"), log=True),))
    lines = fig.axes[0].get_lines()
    assert [len(line.get_xdata()) for line in lines] == [20, 4]
    with pytest.raises(ValueError, match="none of the panels' keys"):
        history_figure(history, (Panel("loss", ("flow",)),))


def _mpjpe_curve(steps: int, every: int = 250, seed: int = 0) -> list[dict]:
    """Validation MPJPE shaped like the cpu PartVQ's (124 mm at step 500, falling towards
    ~25 mm), with +-0.5 mm of run-to-run noise."""
    g = torch.Generator().manual_seed(seed)
    return [{"step": s, "val_mpjpe_mm": 25.0 + 140.0 * math.exp(-s / 1500)
             + 0.5 * float(torch.randn((), generator=g))} for s in range(every, steps + 1, every)]


def test_plateau_tells_a_falling_curve_from_a_flat_one():
    # the 2000-step tokenizer was still falling (60 mm at its end); 12000 steps have levelled
    falling = plateau(_mpjpe_curve(2000, every=100), "val_mpjpe_mm")
    levelled = plateau(_mpjpe_curve(12000), "val_mpjpe_mm")
    assert (falling.first, falling.last, falling.points) == (1600, 2000, 5)
    assert not falling.flat and falling.change < -2 * falling.noise
    assert levelled.flat and (levelled.first, levelled.points) == (9750, 10)
    assert abs(levelled.relative_change) < 0.05
    # the benches write it as JSON
    assert json.loads(json.dumps({**dataclasses.asdict(levelled), "flat": levelled.flat}))["flat"]


def test_plateau_needs_four_points_in_its_window():
    history = [{"step": s, "val_l1": 1.0 / s} for s in (500, 1000, 1500, 2000)]
    with pytest.raises(ValueError, match="1 records of 'val_l1' in the last 20%"):
        plateau(history, "val_l1")
    with pytest.raises(ValueError, match="no record of 'val_mse'"):
        plateau(history, "val_mse")


# ---- every trainer through the loop: resume and DDP ---------------------------------------


def _masked_run(out: str, cache: str, steps: int = 20, stop_at: int | None = None):
    sys.path.insert(0, str(HERE))
    from flow_fakes import FakeTextEncoder, FakeTokenizer, code_caption_set

    from mogeflow.baselines.masked import MaskedTrainConfig, train_masked
    from mogeflow.flow.train import FlowTrainConfig

    tok = FakeTokenizer()
    config = MaskedTrainConfig.matching(
        FlowTrainConfig.for_preset("tiny", steps=steps, batch_size=8, val_every=10,
                                   val_batches=1, checkpoint_every=10))
    return train_masked(tok, code_caption_set(tok, 24), code_caption_set(tok, 8, seed=1),
                        config, out, text_encoder=FakeTextEncoder(), cache_dir=cache,
                        device="cpu", stop_at=stop_at, progress=False)


_EVALUATOR = dict(steps=20, batch_size=16, val_every=10, checkpoint_every=10, warmup_steps=2,
                  lr=3e-3)


def _evaluator_run(dataset_root: str, out: str, stop_at: int | None = None,
                   dropout: float = 0.2):
    from mogeflow.data.dataset import MotionDataset
    from mogeflow.eval.evaluator import EvaluatorConfig
    from mogeflow.eval.train_evaluator import EvaluatorTrainConfig, train_evaluator

    config = EvaluatorTrainConfig(
        model=EvaluatorConfig(movement_hidden=16, movement_latent=16, text_hidden=16,
                              motion_hidden=16, embed_dim=16, dropout=dropout), **_EVALUATOR)
    return train_evaluator(MotionDataset(dataset_root, use_cache=False, progress=False),
                           config, out_dir=out, stop_at=stop_at, progress=False)


def _weights(path: Path) -> dict:
    return torch.load(path / CHECKPOINT, weights_only=True)["model"]


def _assert_same(a: dict, b: dict, exact: bool) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if exact:
            assert torch.equal(a[k], b[k]), k
        else:
            torch.testing.assert_close(b[k], a[k], atol=1e-5, rtol=1e-4)


@pytest.mark.slow
def test_masked_prior_resumes_bit_identically(tmp_path, one_thread):
    cache = str(tmp_path / "cache")
    _masked_run(str(tmp_path / "a"), cache)
    assert _masked_run(str(tmp_path / "b"), cache, stop_at=10) is None
    assert _masked_run(str(tmp_path / "b"), cache) is not None
    _assert_same(_weights(tmp_path / "a"), _weights(tmp_path / "b"), exact=True)
    assert read_jsonl(tmp_path / "a" / HISTORY) == read_jsonl(tmp_path / "b" / HISTORY)


@pytest.mark.slow
def test_evaluator_resumes_bit_identically(fixture_corpus, tmp_path, one_thread):
    root = str(fixture_corpus.path)
    full = _evaluator_run(root, str(tmp_path / "a"))
    assert _evaluator_run(root, str(tmp_path / "b"), stop_at=10) is None
    resumed = _evaluator_run(root, str(tmp_path / "b"))
    _assert_same(full.state_dict(), resumed.state_dict(), exact=True)
    assert full.fingerprint == resumed.fingerprint


def _ddp_worker(rank: int, world: int, rendezvous: str, kind: str, args: tuple) -> None:
    import torch.distributed as dist

    torch.set_num_threads(1)
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    dist.init_process_group("gloo", init_method=f"file://{rendezvous}", rank=rank,
                            world_size=world)
    try:
        (_masked_run if kind == "masked" else _evaluator_run)(*args)
    finally:
        dist.barrier()
        shutdown_distributed()
        for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
            os.environ.pop(key, None)


def _two_processes(tmp_path: Path, kind: str, args: tuple) -> None:
    # fork: the workers inherit the loaded modules instead of importing them again
    mp.start_processes(_ddp_worker, args=(2, str(tmp_path / "rendezvous"), kind, args),
                       nprocs=2, start_method="fork")


@pytest.mark.slow
def test_masked_prior_two_processes_match_one(tmp_path, one_thread):
    cache = str(tmp_path / "cache")
    _masked_run(str(tmp_path / "one"), cache, steps=6)
    _two_processes(tmp_path, "masked", (str(tmp_path / "two"), cache, 6))
    _assert_same(_weights(tmp_path / "one"), _weights(tmp_path / "two"), exact=False)
    one, two = (read_jsonl(tmp_path / d / HISTORY) for d in ("one", "two"))
    assert [r["ce"] for r in one] == pytest.approx([r["ce"] for r in two], rel=1e-4)


@pytest.mark.slow
def test_evaluator_two_processes_match_one(fixture_corpus, tmp_path, one_thread):
    # each process draws its own dropout masks, so the runs are equal in distribution only;
    # without dropout the gathered in-batch negatives make them equal to float precision
    root = str(fixture_corpus.path)
    _evaluator_run(root, str(tmp_path / "one"), dropout=0.0)
    _two_processes(tmp_path, "evaluator", (root, str(tmp_path / "two"), None, 0.0))
    _assert_same(_weights(tmp_path / "one"), _weights(tmp_path / "two"), exact=False)
    one, two = (read_jsonl(tmp_path / d / HISTORY) for d in ("one", "two"))
    assert [r["loss"] for r in one] == pytest.approx([r["loss"] for r in two], rel=1e-4)
