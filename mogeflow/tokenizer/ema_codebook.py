"""One EMA-updated codebook: nearest-entry quantisation of d-dimensional vectors.

Axis letters: N vectors, K codebook entries, d code dimension.
Quantisation runs in fp32 whatever the autocast state. In a DDP run the EMA statistics, the
initialisation and the dead-code reset use the whole global batch (all-reduce / all-gather),
so N processes update the codebook exactly as one process on the same global batch would.
"""

from __future__ import annotations

import torch
from torch import nn

from mogeflow.distances import squared_distances
from mogeflow.tokenizer.outputs import QuantizerOutput
from mogeflow.training import all_gather_cat, all_reduce_sum_


class EMACodebook(nn.Module):
    """K entries of dimension d, updated by exponential moving averages (not by gradients).

    - Initialised from the first training batch's vectors (random distinct rows).
    - EMA of per-entry counts and sums with `decay`; entries = sums / Laplace-smoothed counts.
    - Dead entries (EMA count < `dead_threshold`) are reset to random vectors of the batch.
    - Straight-through: the output carries the entries' values and the inputs' gradients.
    """

    def __init__(self, *, num_codes: int = 128, dim: int = 128, decay: float = 0.99,
                 dead_threshold: float = 1.0, eps: float = 1e-5):
        super().__init__()
        self.num_codes, self.dim = num_codes, dim
        self.decay, self.dead_threshold, self.eps = decay, dead_threshold, eps
        self.register_buffer("embedding", torch.zeros(num_codes, dim))
        self.register_buffer("cluster_size", torch.zeros(num_codes))
        self.register_buffer("embed_sum", torch.zeros(num_codes, dim))
        self.register_buffer("initialized", torch.zeros((), dtype=torch.bool))

    def nearest(self, x: torch.Tensor) -> torch.Tensor:
        """(N, d) -> (N,) index of the nearest entry (squared Euclidean distance)."""
        return squared_distances(x.float(), self.embedding).argmin(1)

    def lookup(self, codes: torch.Tensor) -> torch.Tensor:
        """(...) long -> (..., d) entries."""
        return self.embedding[codes]

    def _random_rows(self, x: torch.Tensor, n: int) -> torch.Tensor:
        if x.shape[0] >= n:
            idx = torch.randperm(x.shape[0], device=x.device)[:n]
        else:
            idx = torch.randint(0, x.shape[0], (n,), device=x.device)
        return x[idx]

    @torch.no_grad()
    def _initialize(self, x_all: torch.Tensor) -> None:
        self.embedding.copy_(self._random_rows(x_all, self.num_codes))
        self.embed_sum.copy_(self.embedding)
        self.cluster_size.fill_(1.0)
        self.initialized.fill_(True)

    @torch.no_grad()
    def _ema_update(self, x: torch.Tensor, codes: torch.Tensor, x_all: torch.Tensor) -> None:
        onehot = torch.zeros(x.shape[0], self.num_codes, device=x.device)
        onehot.scatter_(1, codes[:, None], 1.0)
        counts = all_reduce_sum_(onehot.sum(0))
        sums = all_reduce_sum_(onehot.t() @ x)
        self.cluster_size.mul_(self.decay).add_(counts, alpha=1 - self.decay)
        self.embed_sum.mul_(self.decay).add_(sums, alpha=1 - self.decay)
        n = self.cluster_size.sum()
        smoothed = (self.cluster_size + self.eps) / (n + self.num_codes * self.eps) * n
        self.embedding.copy_(self.embed_sum / smoothed[:, None])
        dead = self.cluster_size < self.dead_threshold
        if dead.any():
            fresh = self._random_rows(x_all, int(dead.sum()))
            self.embedding[dead] = fresh
            self.embed_sum[dead] = fresh * self.dead_threshold
            self.cluster_size[dead] = self.dead_threshold

    def forward(self, z: torch.Tensor) -> QuantizerOutput:
        """(N, d) latents -> quantized (N, d) straight-through, codes (N,), and the commit loss,
        perplexity and usage (scalars) of this batch (the whole global batch under DDP)."""
        with torch.autocast(device_type=z.device.type, enabled=False):
            x = z.float()
            gathered = None
            if self.training:
                gathered = all_gather_cat(x.detach())
                if not bool(self.initialized):
                    self._initialize(gathered)
            codes = self.nearest(x)
            q = self.embedding[codes].clone()  # the entries as they were when chosen
            if self.training:
                self._ema_update(x.detach(), codes, gathered)
            commit = (x - q.detach()).pow(2).mean()
            counts = torch.bincount(codes, minlength=self.num_codes).float()
            counts = all_reduce_sum_(counts) if self.training else counts
            prob = counts / counts.sum().clamp_min(1.0)
            perplexity = torch.exp(-(prob * torch.log(prob.clamp_min(1e-10))).sum())
            usage = (counts > 0).float().mean()
            q = x + (q - x).detach()
        return QuantizerOutput(quantized=q.to(z.dtype), codes=codes, commit_loss=commit,
                               perplexity=perplexity, usage=usage)
