"""Is a frozen codebook a geometry-bearing decoder interface? (paper Tables 3 and 4b)

Two diagnostics, on any frozen tokenizer:

* **Metric alignment.** Per code interface (a PartVQ group, or one RVQ layer), the codes
  used at least `n_min` times get a local motion prototype: the mean of the normalised
  features of that interface's dims over the exact temporal window each occurrence covers
  (latent step t covers frames [4t, 4t+4); only windows fully inside the clip count).
  Spearman's rho between codebook L2 distances and prototype L2 distances over all pairs of
  supported codes measures alignment; permuting the code-to-prototype association (which
  keeps usage statistics) is the shuffled control; a bootstrap over codes gives a 95%
  interval.
* **Decoder-causal replacement.** In real code sequences, replace one group's code at one
  step by its nearest / middle-ranked / farthest other code of that codebook (and a random
  one), decode, and measure how much the decoded motion changes: over the whole body, over
  the group's dims, over the group's dims in the replaced window, and in joint positions.

Everything returns dataclasses of plain numbers (`to_dict()` for JSON); plots live in
`mogeflow.diagnostics.plots`.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.stats import rankdata

from mogeflow.distances import euclidean_distances
from mogeflow.motion import joints_from_features

REPLACEMENTS = ("nearest", "middle", "farthest", "random")


@dataclass(frozen=True)
class CodeInterface:
    """One codebook the diagnostics probe.

    Attributes:
        name: group or layer name.
        column: which column of the (B, T/4, P) code array holds its codes.
        codebook: (K, d) frozen entries.
        dims: feature dims its prototypes are measured on.
    """

    name: str
    column: int
    codebook: np.ndarray
    dims: np.ndarray


@dataclass
class Prototypes:
    """Supported codes of one interface and their local motion prototypes."""

    interface: str
    codebook_size: int
    counts: np.ndarray          # (K,) occurrences of every code (windows inside clips)
    supported: np.ndarray       # (K+,) indices of codes with count >= n_min
    prototypes: np.ndarray      # (K+, F) mean normalised features per supported code
    n_min: int


@dataclass
class AlignmentRow:
    """One row of the metric-alignment table (the paper's Table 3 columns and more)."""

    group: str
    supported: int
    codebook_size: int
    rho: float
    rho_ci95: tuple[float, float]
    shuffled_rho_mean: float
    shuffled_rho_std: float
    n_min: int
    n_pairs: int


@dataclass
class AlignmentTable:
    rows: list[AlignmentRow]
    n_perm: int
    n_boot: int
    seed: int

    @property
    def mean_rho(self) -> float:
        valid = [r.rho for r in self.rows if np.isfinite(r.rho)]
        return float(np.mean(valid)) if valid else float("nan")

    @property
    def mean_shuffled_rho(self) -> float:
        valid = [r.shuffled_rho_mean for r in self.rows if np.isfinite(r.shuffled_rho_mean)]
        return float(np.mean(valid)) if valid else float("nan")

    def to_dict(self) -> dict:
        return {"rows": [asdict(r) for r in self.rows], "n_perm": self.n_perm,
                "n_boot": self.n_boot, "seed": self.seed, "mean_rho": self.mean_rho,
                "mean_shuffled_rho": self.mean_shuffled_rho}

    def to_markdown(self) -> str:
        lines = ["| group | supported / K | rho [95% CI] | shuffled rho (mean +- std) | n_min |",
                 "| --- | --- | --- | --- | --- |"]
        for r in self.rows:
            lines.append(f"| {r.group} | {r.supported} / {r.codebook_size} | {r.rho:.3f} "
                         f"[{r.rho_ci95[0]:.3f}, {r.rho_ci95[1]:.3f}] | "
                         f"{r.shuffled_rho_mean:.3f} +- {r.shuffled_rho_std:.3f} | {r.n_min} |")
        lines.append(f"| **mean** | | {self.mean_rho:.3f} | {self.mean_shuffled_rho:.3f} | |")
        return "\n".join(lines)


@dataclass
class ReplacementRow:
    """Mean (and 95% half-width) decoded change for one replacement rank."""

    replacement: str
    n: int
    code_distance: float
    code_distance_hw: float
    body_change: float
    body_change_hw: float
    group_change: float
    group_change_hw: float
    window_change: float
    window_change_hw: float
    joint_change_mm: float
    joint_change_mm_hw: float


@dataclass
class ReplacementTable:
    rows: list[ReplacementRow]
    per_group: dict[str, list[ReplacementRow]] = field(default_factory=dict)
    seed: int = 0

    def row(self, replacement: str) -> ReplacementRow:
        return next(r for r in self.rows if r.replacement == replacement)

    def is_monotone(self, column: str = "body_change", separated: bool = False) -> bool:
        """near < mid < far in `column`; with `separated`, the 95% intervals do not overlap."""
        rows = [self.row(r) for r in ("nearest", "middle", "farthest")]
        means = [getattr(r, column) for r in rows]
        hws = [getattr(r, column + "_hw") for r in rows]
        if separated:
            return all(means[i] + hws[i] < means[i + 1] - hws[i + 1] for i in range(2))
        return means[0] < means[1] < means[2]

    def to_dict(self) -> dict:
        return {"rows": [asdict(r) for r in self.rows], "seed": self.seed,
                "per_group": {g: [asdict(r) for r in rows] for g, rows in self.per_group.items()}}

    def to_markdown(self) -> str:
        lines = ["| replacement | code dist. | body change | group change | window change | "
                 "joint change (mm) |", "| --- | --- | --- | --- | --- | --- |"]
        for r in self.rows:
            lines.append(
                f"| {r.replacement} | {r.code_distance:.3f} +- {r.code_distance_hw:.3f} | "
                f"{r.body_change:.4f} +- {r.body_change_hw:.4f} | "
                f"{r.group_change:.4f} +- {r.group_change_hw:.4f} | "
                f"{r.window_change:.4f} +- {r.window_change_hw:.4f} | "
                f"{r.joint_change_mm:.1f} +- {r.joint_change_mm_hw:.1f} |")
        return "\n".join(lines)


def save_json(result, path: str | Path) -> Path:
    """Write a diagnostics result (anything with `to_dict`) as JSON."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result.to_dict(), indent=2, default=_json_default) + "\n")
    return path


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot serialise {type(value).__name__}")


# --- prototypes -----------------------------------------------------------------------------

def code_prototypes(
    features: list[np.ndarray],
    codes: list[np.ndarray],
    interface: CodeInterface,
    *,
    n_min: int = 20,
    downsample: int = 4,
    pool: str = "frames",
) -> Prototypes:
    """Local motion prototypes of the codes of one interface.

    Args:
        features: per clip (T_i, D) *normalised* features.
        codes: per clip (T_i // downsample, P) codes.
        interface: which column, codebook and dims.
        n_min: codes with fewer occurrences are unsupported.
        pool: "frames" averages the window's frames (the paper's definition, one vector of
            |dims| per occurrence); "window" keeps the window's frames in order
            (downsample * |dims|), which also compares dynamics within the window.
    """
    if pool not in ("frames", "window"):
        raise ValueError(f"pool must be 'frames' or 'window', got {pool!r}")
    if len(features) != len(codes):
        raise ValueError(f"got {len(features)} feature clips but {len(codes)} code sequences")
    k = interface.codebook.shape[0]
    width = len(interface.dims) * (downsample if pool == "window" else 1)
    sums = np.zeros((k, width))
    counts = np.zeros(k, dtype=np.int64)
    for x, z in zip(features, codes, strict=True):
        steps = min(len(z), len(x) // downsample)  # windows fully inside the clip
        if steps == 0:
            continue
        windows = x[: steps * downsample, interface.dims].reshape(steps, downsample, -1)
        windows = windows.mean(1) if pool == "frames" else windows.reshape(steps, -1)
        column = z[:steps, interface.column]
        np.add.at(sums, column, windows)
        counts += np.bincount(column, minlength=k)
    supported = np.flatnonzero(counts >= n_min)
    return Prototypes(interface=interface.name, codebook_size=k, counts=counts,
                      supported=supported, prototypes=sums[supported] / counts[supported, None],
                      n_min=n_min)


def _pair_distances(x: np.ndarray) -> np.ndarray:
    """(N, F) -> (N, N) Euclidean distance matrix (float64)."""
    x = x.astype(np.float64)
    return euclidean_distances(x, x)


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    denom = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / denom) if denom > 0 else float("nan")


def metric_alignment(
    codebook: np.ndarray,
    prototypes: np.ndarray,
    *,
    n_perm: int = 1000,
    n_boot: int = 1000,
    seed: int = 0,
) -> tuple[float, tuple[float, float], np.ndarray]:
    """Spearman rho of codebook vs prototype pair distances, its bootstrap CI, shuffled rhos.

    Args:
        codebook: (N, d) entries of the supported codes.
        prototypes: (N, F) their prototypes, same order.
    Returns:
        (rho, (lo, hi) 95% bootstrap interval over codes, (n_perm,) shuffled-control rhos).
    """
    n = len(codebook)
    if n != len(prototypes):
        raise ValueError(f"{n} codebook entries but {len(prototypes)} prototypes")
    if n < 3:
        return float("nan"), (float("nan"), float("nan")), np.full(n_perm, np.nan)
    rng = np.random.default_rng(seed)
    iu = np.triu_indices(n, 1)
    d_code, d_motion = _pair_distances(codebook), _pair_distances(prototypes)
    code_ranks = rankdata(d_code[iu])
    motion_ranks = np.zeros((n, n))
    motion_ranks[iu] = rankdata(d_motion[iu])
    motion_ranks += motion_ranks.T
    rho = _pearson(code_ranks, motion_ranks[iu])
    # A permutation of codes permutes the pair values, so ranks need not be recomputed.
    shuffled = np.array([_pearson(code_ranks, motion_ranks[np.ix_(p, p)][iu])
                         for p in (rng.permutation(n) for _ in range(n_perm))])
    boot = []
    for _ in range(n_boot):
        idx = rng.choice(n, n, replace=True)
        a, b = np.triu_indices(n, 1)
        keep = idx[a] != idx[b]
        da, dm = d_code[idx[a[keep]], idx[b[keep]]], d_motion[idx[a[keep]], idx[b[keep]]]
        boot.append(_pearson(rankdata(da), rankdata(dm)))
    lo, hi = np.nanpercentile(boot, [2.5, 97.5]) if n_boot else (np.nan, np.nan)
    return rho, (float(lo), float(hi)), shuffled


def alignment_table(
    features: list[np.ndarray],
    codes: list[np.ndarray],
    interfaces: list[CodeInterface],
    *,
    n_min: int = 20,
    n_perm: int = 1000,
    n_boot: int = 1000,
    seed: int = 0,
    pool: str = "frames",
) -> AlignmentTable:
    """The metric-alignment table over every interface (group or RVQ layer)."""
    rows = []
    for i, interface in enumerate(interfaces):
        proto = code_prototypes(features, codes, interface, n_min=n_min, pool=pool)
        rho, ci, shuffled = metric_alignment(interface.codebook[proto.supported],
                                             proto.prototypes, n_perm=n_perm, n_boot=n_boot,
                                             seed=seed + i)
        m = len(proto.supported)
        rows.append(AlignmentRow(
            group=interface.name, supported=m, codebook_size=proto.codebook_size, rho=rho,
            rho_ci95=ci, shuffled_rho_mean=float(np.nanmean(shuffled)) if m >= 3 else np.nan,
            shuffled_rho_std=float(np.nanstd(shuffled)) if m >= 3 else np.nan, n_min=n_min,
            n_pairs=m * (m - 1) // 2))
    return AlignmentTable(rows=rows, n_perm=n_perm, n_boot=n_boot, seed=seed)


# --- replacement ----------------------------------------------------------------------------

def ranked_neighbours(codebook: np.ndarray, code: int) -> np.ndarray:
    """Other codes of the codebook, nearest first, by L2 distance to `code`'s entry."""
    d = np.linalg.norm(codebook - codebook[code], axis=1)
    order = np.argsort(d, kind="stable")
    return order[order != code]


def replacement_codes(codebook: np.ndarray, code: int, rng: np.random.Generator
                      ) -> dict[str, int]:
    """The nearest, middle-ranked, farthest and a uniformly random other code."""
    ranked = ranked_neighbours(codebook, code)
    return {"nearest": int(ranked[0]), "middle": int(ranked[len(ranked) // 2]),
            "farthest": int(ranked[-1]), "random": int(rng.choice(ranked))}


def _half_width(x: np.ndarray) -> float:
    return float(1.96 * x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def replacement_table(
    decode,
    normalize,
    codes: list[np.ndarray],
    interfaces: list[CodeInterface],
    *,
    skeleton: str = "humanml3d",
    n_samples: int = 200,
    downsample: int = 4,
    seed: int = 0,
) -> ReplacementTable:
    """Decoder-causal replacement over sampled (clip, group, step) sites.

    Args:
        decode: codes (B, T/4, P) long tensor -> raw features (B, T, D) tensor.
        normalize: raw features -> normalised features (the space the changes are measured in).
        codes: per clip (T_i/4, P) code sequences (from encoding real clips).
        interfaces: the groups; their dims define group/window changes.
        n_samples: number of (clip, group, step) sites.
    """
    rng = np.random.default_rng(seed)
    sites = []
    for _ in range(n_samples):
        clip = int(rng.integers(len(codes)))
        g = int(rng.integers(len(interfaces)))
        step = int(rng.integers(len(codes[clip])))
        sites.append((clip, g, step))
    records = {name: [] for name in REPLACEMENTS}
    per_group = {iface.name: {name: [] for name in REPLACEMENTS} for iface in interfaces}
    for clip, g, step in sites:
        iface = interfaces[g]
        base = codes[clip]
        original = int(base[step, iface.column])
        swaps = replacement_codes(iface.codebook, original, rng)
        variants = [base]
        for name in REPLACEMENTS:
            v = base.copy()
            v[step, iface.column] = swaps[name]
            variants.append(v)
        with torch.no_grad():
            raw = decode(torch.as_tensor(np.stack(variants), dtype=torch.long))
            norm = normalize(raw)
        raw = raw.double()
        joints = joints_from_features(raw, skeleton)
        frames = slice(step * downsample, (step + 1) * downsample)
        dims = torch.as_tensor(iface.dims)
        for i, name in enumerate(REPLACEMENTS, 1):
            diff = (norm[i] - norm[0]).abs()
            row = (
                float(np.linalg.norm(iface.codebook[swaps[name]] - iface.codebook[original])),
                float(diff.mean()),
                float(diff[:, dims].mean()),
                float(diff[frames][:, dims].mean()),
                float(1000 * (joints[i] - joints[0])[frames].norm(dim=-1).mean()),
            )
            records[name].append(row)
            per_group[iface.name][name].append(row)

    def summarise(name: str, rows: list) -> ReplacementRow:
        a = np.array(rows, dtype=np.float64).reshape(-1, 5)
        stats = []
        for c in range(5):
            stats += [float(a[:, c].mean()) if len(a) else float("nan"), _half_width(a[:, c])]
        return ReplacementRow(name, len(a), *stats)

    return ReplacementTable(
        rows=[summarise(n, records[n]) for n in REPLACEMENTS],
        per_group={g: [summarise(n, r[n]) for n in REPLACEMENTS] for g, r in per_group.items()
                   if any(r.values())},
        seed=seed)


# --- off-lattice statistics ------------------------------------------------------------------

@dataclass
class OffLatticeRow:
    group: str
    nn_spacing_median: float
    distance_median: float
    relative_median: float
    relative_p90: float
    on_lattice_fraction: float


def off_lattice(states: np.ndarray, codebooks: list[np.ndarray], names: list[str],
                mask: np.ndarray | None = None, tol: float = 1e-4) -> list[OffLatticeRow]:
    """How far continuous states sit from the lattice of codes, per group.

    Args:
        states: (B, T, P, d) continuous states (encoder outputs or flow terminal states).
        codebooks: P arrays (K, d).
        mask: (B, T) valid steps.
    Returns per group: the median nearest-neighbour spacing between codes, the median distance
    of a state to its nearest code, that distance relative to the spacing (median, 90th
    percentile) and the fraction of states within `tol` (relative) of a code.
    """
    rows = []
    valid = np.ones(states.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    for p, (codebook, name) in enumerate(zip(codebooks, names, strict=True)):
        d_codes = _pair_distances(codebook)
        np.fill_diagonal(d_codes, np.inf)
        spacing = float(np.median(d_codes.min(1)))
        x = states[..., p, :][valid].astype(np.float64)
        dist = euclidean_distances(x, codebook.astype(np.float64)).min(1)
        rel = dist / spacing
        rows.append(OffLatticeRow(name, spacing, float(np.median(dist)), float(np.median(rel)),
                                  float(np.percentile(rel, 90)), float((rel < tol).mean())))
    return rows
