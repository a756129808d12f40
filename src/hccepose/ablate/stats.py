"""Error bars for ablation arms: scores per (seed, test instance), a two-way bootstrap and paired tests.

An arm's scores form a matrix ``X`` of shape (seeds, instances): ``X[s, i]`` is test instance i's score with
the network of seed s (ADD(-S): 1 when correct, else 0; AR: the share of the BOP19 thresholds at which it is
matched, so that the mean of ``X[s]`` is that seed's AR). The arm's score is the mean of ``X``.

- Bootstrap (:func:`bootstrap_means`): each replicate draws the seeds with replacement and, independently,
  the instances with replacement, and takes the mean over the drawn cells; the 95 % interval is the 2.5 and
  97.5 percentiles of the replicates. Both sources of noise are in it: which networks training happened to
  produce, and which test images happened to be drawn.
- A difference of two arms (:func:`compare`) is the mean of ``X_a - X_b`` over cells paired by seed and
  instance (the same seed, data order and test instance), bootstrapped the same way with the same draws for
  both arms. Two paired tests beside it: a paired t-test over the seeds' means (seeds - 1 degrees of
  freedom: the seed-to-seed noise) and the Wilcoxon signed-rank test over the instances' seed-averaged
  differences (the test-set noise).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats as sps

#: bootstrap replicates and the interval's level
REPLICATES = 2000
LEVEL = 0.95


def _matrix(x: np.ndarray | list, name: str = "scores") -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"{name} must be a (seeds, instances) matrix with at least one of each, got shape "
                         f"{x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} has non-finite values")
    return x


def bootstrap_means(x: np.ndarray, replicates: int = REPLICATES, seed: int = 0) -> np.ndarray:
    """``replicates`` means of ``x`` (seeds, instances) over seeds and instances drawn with replacement (the
    draws depend only on ``seed`` and the shape, so two arms of one shape get the same draws)."""
    x = _matrix(x)
    n_seeds, n_inst = x.shape
    rng = np.random.default_rng(seed)
    seed_counts = rng.multinomial(n_seeds, np.full(n_seeds, 1.0 / n_seeds), size=replicates)  # (B, S)
    inst_counts = rng.multinomial(n_inst, np.full(n_inst, 1.0 / n_inst), size=replicates)  # (B, N)
    per_seed = inst_counts @ x.T  # (B, S): each replicate's instance draw summed per seed
    return (per_seed * seed_counts).sum(axis=1) / (n_seeds * n_inst)


def interval(samples: np.ndarray, level: float = LEVEL) -> list[float]:
    """The central ``level`` percentile interval of bootstrap samples."""
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(samples, [alpha, 1.0 - alpha])
    return [float(lo), float(hi)]


def summarise(x: np.ndarray, replicates: int = REPLICATES, seed: int = 0) -> dict:
    """mean, per-seed means, their standard deviation (ddof 1; None with one seed) and the bootstrap interval."""
    x = _matrix(x)
    seeds = x.mean(axis=1)
    return {"mean": float(x.mean()), "per_seed": [float(v) for v in seeds],
            "std_seeds": float(np.std(seeds, ddof=1)) if len(seeds) > 1 else None,
            "ci95": interval(bootstrap_means(x, replicates, seed)), "seeds": int(x.shape[0]),
            "instances": int(x.shape[1])}


def paired_t_seeds(a: np.ndarray, b: np.ndarray) -> float | None:
    """Two-sided p of the paired t-test of the seeds' mean scores (None with fewer than two seeds; 1.0 when
    every seed's difference is the same zero)."""
    da = _matrix(a).mean(axis=1) - _matrix(b).mean(axis=1)
    if len(da) < 2:
        return None
    if np.allclose(da, da[0]):
        return 1.0 if abs(da[0]) < 1e-15 else 0.0  # no spread: the difference is exact
    return float(sps.ttest_rel(_matrix(a).mean(axis=1), _matrix(b).mean(axis=1)).pvalue)


def wilcoxon_instances(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided p of the Wilcoxon signed-rank test of the instances' differences averaged over seeds (zero
    differences dropped; 1.0 when all are zero)."""
    d = (_matrix(a) - _matrix(b)).mean(axis=0)
    if not np.any(np.abs(d) > 1e-12):
        return 1.0
    return float(sps.wilcoxon(d, zero_method="wilcox").pvalue)


def compare(a: np.ndarray, b: np.ndarray, replicates: int = REPLICATES, seed: int = 0) -> dict:
    """The difference mean(a) - mean(b) of two arms scored on the same (seed, instance) cells: its value, its
    bootstrap interval, the per-seed differences and the two paired tests (module docstring)."""
    a, b = _matrix(a, "a"), _matrix(b, "b")
    if a.shape != b.shape:
        raise ValueError(f"paired arms need the same (seeds, instances) shape, got {a.shape} and {b.shape}")
    d = a - b
    return {"diff": float(d.mean()), "ci95": interval(bootstrap_means(d, replicates, seed)),
            "per_seed": [float(v) for v in d.mean(axis=1)], "p_seeds_t": paired_t_seeds(a, b),
            "p_instances_wilcoxon": wilcoxon_instances(a, b)}


def verdict(diff: dict, paper_diff: float | None) -> str:
    """How our difference a - b stands to the paper's: ``holds`` (our interval excludes 0 on the paper's side),
    ``reversed`` (it excludes 0 on the other side), ``noise`` (it contains 0); ``no paper number`` without one;
    ``paper tie`` when the paper's two numbers are equal."""
    if paper_diff is None or (isinstance(paper_diff, float) and math.isnan(paper_diff)):
        return "no paper number"
    if paper_diff == 0:
        return "paper tie"
    lo, hi = diff["ci95"]
    if lo > 0 or hi < 0:
        return "holds" if (lo > 0) == (paper_diff > 0) else "reversed"
    return "noise"
