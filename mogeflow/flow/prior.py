"""The trained prior as one module (vector field + length predictor) and its folder on disk.

A prior folder holds `config.json` (architecture, text encoder, partner fingerprints),
`model.safetensors` (the EMA weights used for sampling, plus the codebook statistics it was
trained with) and `fingerprint.json` (`mogeflow.fingerprint`: a changed byte in either file
refuses to load, naming the file). Loading it against a tokenizer or text encoder other
than the ones it was trained with raises `FingerprintMismatch` naming both.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from mogeflow.configs import config_to_dict
from mogeflow.fingerprint import (
    Artifact,
    check_fingerprint,
    json_file,
    read_artifact,
    safetensors_file,
    stored_as,
    write_artifact,
)
from mogeflow.flow.codespace import CodeSpace
from mogeflow.flow.length import MIN_FRAMES, LengthPredictor
from mogeflow.flow.model import FlowField, FlowFieldConfig
from mogeflow.text.encoders import TextEncoderConfig

PRIOR_KIND = "prior"
PRIOR_FORMAT = "mogeflow-prior-2"
CONFIG_FILE, WEIGHTS_FILE = "config.json", "model.safetensors"


class FlowPrior(nn.Module):
    """The trainable part: `field` (v_theta) and `length` (frames from the pooled text)."""

    def __init__(self, field_config: FlowFieldConfig, codebooks: torch.Tensor | None = None,
                 min_frames: int = MIN_FRAMES) -> None:
        super().__init__()
        self.field = FlowField(field_config, codebooks)
        self.length = LengthPredictor(field_config.pooled_dim, min_frames=min_frames)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, *, text_tokens: torch.Tensor,
                text_mask: torch.Tensor, text_pooled: torch.Tensor, frame_mask: torch.Tensor,
                length_pooled: torch.Tensor, self_cond: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Velocity (B, T, P, D), length logits (B, L) and the codebook head's code logits
        (B, T, P, K; None for the linear head) in one call (one DDP forward). `self_cond`:
        (B, T, P, D) endpoint estimate of a self-conditioning field (None = zeros)."""
        v, code_logits = self.field.velocity_and_logits(
            x_t, t, text_tokens=text_tokens, text_mask=text_mask, text_pooled=text_pooled,
            frame_mask=frame_mask, self_cond=self_cond)
        return v, self.length(length_pooled), code_logits


@dataclass
class PriorInfo:
    """What a prior folder says about itself besides its weights."""

    field: FlowFieldConfig
    text: TextEncoderConfig
    tokenizer_fingerprint: str
    text_fingerprint: str
    fingerprint: str
    train: dict
    tokenizer_dir: str | None = None
    min_frames: int = MIN_FRAMES


def prior_files(prior: FlowPrior, space: CodeSpace, *, text_config: TextEncoderConfig,
                tokenizer_fingerprint: str, text_fingerprint: str, train: dict | None = None,
                tokenizer_dir: str | Path | None = None,
                weights_dtype: torch.dtype | None = None) -> dict[str, bytes]:
    """The files of a prior folder (see module docstring), unsealed. `weights_dtype` (e.g.
    torch.float16) stores the network's weights in that precision; the code-space
    statistics stay float32, since the terminal projection measures distances with them."""
    tensors = {**stored_as(prior.state_dict(), weights_dtype),
               **{f"code_space.{k}": v for k, v in space.state_dict().items()}}
    config = {"field": config_to_dict(prior.field.config), "text": config_to_dict(text_config),
              "tokenizer_fingerprint": tokenizer_fingerprint,
              "text_fingerprint": text_fingerprint, "train": train or {},
              "min_frames": prior.length.min_frames,
              "weights_stored_as": str(weights_dtype or torch.float32).removeprefix("torch."),
              "tokenizer_dir": str(Path(tokenizer_dir).resolve()) if tokenizer_dir else None}
    return {CONFIG_FILE: json_file(config), WEIGHTS_FILE: safetensors_file(tensors)}


def save_prior(directory: str | Path, prior: FlowPrior, space: CodeSpace, *,
               text_config: TextEncoderConfig, tokenizer_fingerprint: str,
               text_fingerprint: str, train: dict | None = None,
               tokenizer_dir: str | Path | None = None) -> Path:
    """Write `prior`'s weights (pass the EMA copy) and config into `directory`, atomically.

    `tokenizer_dir` records where the tokenizer lives, so the folder alone can be opened by
    `MoGeFlowPipeline.from_pretrained` (the tokenizer is still checked by fingerprint).
    """
    files = prior_files(prior, space, text_config=text_config,
                        tokenizer_fingerprint=tokenizer_fingerprint,
                        text_fingerprint=text_fingerprint, train=train,
                        tokenizer_dir=tokenizer_dir)
    write_artifact(directory, files, kind=PRIOR_KIND, format=PRIOR_FORMAT)
    return Path(directory)


def read_prior_folder(directory: str | Path, *, kind: str, format: str, writer: str
                      ) -> tuple[Artifact, dict, dict[str, torch.Tensor]]:
    """(verified artifact, parsed config.json, model.safetensors tensors) of a prior folder.

    The one reader of every prior kept as config.json + model.safetensors (the flow prior,
    the masked baseline); `kind`, `format` and `writer` say which one is expected.
    """
    art = read_artifact(directory, kind=kind, format=format, writer=writer)
    return art, art.json(CONFIG_FILE), art.tensors(WEIGHTS_FILE)


def check_partners(info, tokenizer_fingerprint: str | None, text_fingerprint: str | None,
                   owner: str) -> None:
    """Refuse a prior (`info` with tokenizer/text fingerprints) for other partners."""
    for expected, actual, what in ((info.tokenizer_fingerprint, tokenizer_fingerprint,
                                    "tokenizer"),
                                   (info.text_fingerprint, text_fingerprint, "text encoder")):
        if actual is not None:
            check_fingerprint(expected, actual, what=what, expected_from=owner,
                              actual_from=f"the {what} it was loaded with")


def load_prior(directory: str | Path, *, tokenizer_fingerprint: str | None = None,
               text_fingerprint: str | None = None, device: torch.device | str = "cpu"
               ) -> tuple[FlowPrior, CodeSpace, PriorInfo]:
    """Read a prior folder (every byte verified); check it against the tokenizer and text
    encoder it will run with."""
    art, config, tensors = read_prior_folder(directory, kind=PRIOR_KIND, format=PRIOR_FORMAT,
                                             writer="save_prior / train_flow")
    info = PriorInfo(field=art.config(FlowFieldConfig, config, "field", CONFIG_FILE),
                     text=art.config(TextEncoderConfig, config, "text", CONFIG_FILE),
                     tokenizer_fingerprint=art.field(config, "tokenizer_fingerprint",
                                                     CONFIG_FILE),
                     text_fingerprint=art.field(config, "text_fingerprint", CONFIG_FILE),
                     fingerprint=art.fingerprint, train=art.field(config, "train", CONFIG_FILE),
                     tokenizer_dir=config.get("tokenizer_dir"),
                     # folders written before KIT-ML lengths all predicted 40..196
                     min_frames=config.get("min_frames", MIN_FRAMES))
    check_partners(info, tokenizer_fingerprint, text_fingerprint, f"the prior in {directory}")
    space_state = {k.split(".", 1)[1]: tensors.pop(k) for k in list(tensors)
                   if k.startswith("code_space.")}
    space = CodeSpace([torch.zeros(2, info.field.group_dim)] * info.field.num_groups)
    art.load_state(space, space_state, WEIGHTS_FILE)
    prior = FlowPrior(info.field, min_frames=info.min_frames)
    art.load_state(prior, tensors, WEIGHTS_FILE)
    return prior.eval().requires_grad_(False).to(device), space.to(device), info
