"""The trained prior as one module (vector field + length predictor) and its folder on disk.

A prior folder holds `config.json` (architecture, text encoder, partner fingerprints) and
`model.safetensors` (the EMA weights used for sampling, plus the codebook statistics it was
trained with). Loading it against a tokenizer or text encoder other than the ones it was
trained with raises `FingerprintMismatch` naming both.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from mogeflow.configs import config_from_dict, config_to_dict
from mogeflow.fingerprint import check_fingerprint, fingerprint_files
from mogeflow.flow.codespace import CodeSpace
from mogeflow.flow.length import LengthPredictor
from mogeflow.flow.model import FlowField, FlowFieldConfig
from mogeflow.text.encoders import TextEncoderConfig

PRIOR_FORMAT = "mogeflow-prior-1"


class FlowPrior(nn.Module):
    """The trainable part: `field` (v_theta) and `length` (frames from the pooled text)."""

    def __init__(self, field_config: FlowFieldConfig, codebooks: torch.Tensor | None = None
                 ) -> None:
        super().__init__()
        self.field = FlowField(field_config, codebooks)
        self.length = LengthPredictor(field_config.pooled_dim)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, *, text_tokens: torch.Tensor,
                text_mask: torch.Tensor, text_pooled: torch.Tensor, frame_mask: torch.Tensor,
                length_pooled: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Velocity (B, T, P, D), length logits (B, 40) and the codebook head's code logits
        (B, T, P, K; None for the linear head) in one call (one DDP forward)."""
        v, code_logits = self.field.velocity_and_logits(
            x_t, t, text_tokens=text_tokens, text_mask=text_mask, text_pooled=text_pooled,
            frame_mask=frame_mask)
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


def save_prior(directory: str | Path, prior: FlowPrior, space: CodeSpace, *,
               text_config: TextEncoderConfig, tokenizer_fingerprint: str,
               text_fingerprint: str, train: dict | None = None,
               tokenizer_dir: str | Path | None = None) -> Path:
    """Write `prior`'s weights (pass the EMA copy) and config into `directory`.

    `tokenizer_dir` records where the tokenizer lives, so the folder alone can be opened by
    `MoGeFlowPipeline.from_pretrained` (the tokenizer is still checked by fingerprint).
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in prior.state_dict().items()}
    tensors.update({f"code_space.{k}": v.cpu() for k, v in space.state_dict().items()})
    tmp = directory / ".model.safetensors.tmp"
    save_file(tensors, str(tmp))
    tmp.replace(directory / "model.safetensors")
    config = {"format": PRIOR_FORMAT, "field": config_to_dict(prior.field.config),
              "text": config_to_dict(text_config), "tokenizer_fingerprint": tokenizer_fingerprint,
              "text_fingerprint": text_fingerprint, "train": train or {},
              "tokenizer_dir": str(Path(tokenizer_dir).resolve()) if tokenizer_dir else None}
    (directory / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    return directory


def read_prior_folder(directory: Path, fmt: str, writer: str, kind: str = "prior"
                      ) -> tuple[dict, Path, Path]:
    """(config dict, weights path, config path) of a prior folder of format `fmt`.

    Shared by every prior kept as config.json + model.safetensors (the flow prior, the masked
    baseline); `kind` and `writer` name the folder and what writes it, for the error message.
    """
    config_path, weights = directory / "config.json", directory / "model.safetensors"
    for path in (config_path, weights):
        if not path.is_file():
            raise FileNotFoundError(f"{path} is missing: {directory} is not a {kind} folder "
                                    f"written by {writer}")
    config = json.loads(config_path.read_text())
    if config.get("format") != fmt:
        raise ValueError(f"{config_path} is not a {fmt} config")
    return config, weights, config_path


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
    """Read a prior folder; check it against the tokenizer and text encoder it will run with."""
    directory = Path(directory)
    config, weights, config_path = read_prior_folder(directory, PRIOR_FORMAT,
                                                     "save_prior / train_flow")
    info = PriorInfo(field=config_from_dict(FlowFieldConfig, config["field"]),
                     text=config_from_dict(TextEncoderConfig, config["text"]),
                     tokenizer_fingerprint=config["tokenizer_fingerprint"],
                     text_fingerprint=config["text_fingerprint"],
                     fingerprint=fingerprint_files([weights, config_path]),
                     train=config["train"], tokenizer_dir=config.get("tokenizer_dir"))
    check_partners(info, tokenizer_fingerprint, text_fingerprint, f"the prior in {directory}")
    tensors = load_file(str(weights))
    space_state = {k.split(".", 1)[1]: tensors.pop(k) for k in list(tensors)
                   if k.startswith("code_space.")}
    space = CodeSpace([torch.zeros(2, info.field.group_dim)] * info.field.num_groups)
    space.load_state_dict(space_state)
    prior = FlowPrior(info.field)
    prior.load_state_dict(tensors)
    return prior.eval().requires_grad_(False).to(device), space.to(device), info
