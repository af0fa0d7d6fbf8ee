"""Training: the one loop (`fit`) and the pieces it is made of.

- `loop`: `fit`, `TrainTask`, `LoopConfig`, `StepOutput`, `FitResult`.
- `checkpoint`: atomic, resumable checkpoints with every RNG state (`weights_only` loads).
- `ema`, `schedule`: the weight average and the learning-rate function.
- `distributed`: torchrun context, collectives, `GlobalBatchSampler`.
- `progress`, `history`: the progress bar, the JSON-lines metric history and its plateau test.
"""

from mogeflow.training.checkpoint import (
    Checkpoint,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    seed_everything,
    set_rng_state,
)
from mogeflow.training.distributed import (
    DistContext,
    GlobalBatchSampler,
    all_gather_cat,
    all_reduce_mean,
    all_reduce_sum_,
    init_distributed,
    is_main,
    log,
    shutdown_distributed,
    unwrap,
    world_size,
    wrap_ddp,
)
from mogeflow.training.ema import EMA
from mogeflow.training.history import Plateau, append_jsonl, plateau, read_jsonl
from mogeflow.training.loop import (
    CHECKPOINT,
    HISTORY,
    FitResult,
    LoopConfig,
    StepOutput,
    TrainTask,
    fit,
)
from mogeflow.training.progress import Progress
from mogeflow.training.schedule import lr_at, set_lr

__all__ = [
    "CHECKPOINT", "HISTORY", "EMA", "Checkpoint", "DistContext", "FitResult", "GlobalBatchSampler",
    "LoopConfig", "Plateau", "Progress", "StepOutput", "TrainTask", "all_gather_cat",
    "all_reduce_mean", "all_reduce_sum_", "append_jsonl", "fit", "init_distributed", "is_main",
    "load_checkpoint", "log", "lr_at", "plateau", "read_jsonl", "rng_state", "save_checkpoint",
    "seed_everything", "set_lr", "set_rng_state", "shutdown_distributed", "unwrap", "world_size",
    "wrap_ddp",
]
