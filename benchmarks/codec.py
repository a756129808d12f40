"""Sub-bin vs bin-centre HCCE decoding on noisy codes; prints one JSON object.

Codes of random coordinates get Gaussian noise (sigma on every level -- profile "uniform" -- or
sigma * 2^(i - L) at level i -- profile "finer", the finest level noisiest --, then clipped to [0, 1] as a sigmoid
output would be) and, optionally, random level flips ``C -> 1 - C`` with probability ``p * 2^(i - L)`` at level
i (finer levels flip more often). Errors are reported in bins (units of 2^-L) for the baseline (bin-centre
decoding, ``subbin=False``) and for sub-bin decoding, in the same run on the same codes.

Run: ``python benchmarks/codec.py [--n 100000] [--levels 8] [--seed 0]``

Measured (defaults, 8 levels; mean error in bins, bin-centre -> sub-bin): clean 0.25 -> 0.00; uniform sigma 0.02
0.44 -> 0.23, 0.05 1.47 -> 1.32, 0.1 5.14 -> 5.06; finer-level noise sigma 0.05 0.26 -> 0.08, 0.1 0.29 -> 0.16,
0.3 0.54 -> 0.51; with 5 % finest-level flips and no noise 0.62 -> 0.40. Sub-bin is never worse by more than
0.2 % (RMS or mean) in any case, so ``decode`` uses it by default (``codec.DEFAULT_SUBBIN``).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from hccepose.core import codec


def _stats(err_bins: np.ndarray) -> dict[str, float]:
    return {
        "mean": float(err_bins.mean()),
        "rms": float(np.sqrt((err_bins**2).mean())),
        "median": float(np.median(err_bins)),
        "p95": float(np.percentile(err_bins, 95)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="coordinates (points x 3 axes)")
    ap.add_argument("--levels", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    L = args.levels
    x = rng.random((args.n, 3))
    clean = codec.encode(x, "hcce", L)
    flip_rate = 2.0 ** (np.arange(1, L + 1) - L)  # per level, finest = 1
    flip_rate = np.tile(flip_rate, 3)
    cases = []
    profiles = {"uniform": np.ones(3 * L), "finer": flip_rate}  # sigma per level: equal, or sigma * 2^(i - L)
    for profile, sigma_scale in profiles.items():
        for p_flip in (0.0, 0.05, 0.2):
            for sigma in (0.0, 0.02, 0.05, 0.1, 0.2, 0.3):
                noisy = clean + sigma * sigma_scale * rng.standard_normal(clean.shape)
                flips = rng.random(clean.shape) < p_flip * flip_rate
                noisy = np.clip(np.where(flips, 1.0 - noisy, noisy), 0.0, 1.0)
                base = np.abs(codec.decode(noisy, "hcce", L, subbin=False) - x) * 2**L
                sub = np.abs(codec.decode(noisy, "hcce", L, subbin=True) - x) * 2**L
                b, s = _stats(base), _stats(sub)
                cases.append({
                    "noise_profile": profile,
                    "sigma": sigma,
                    "p_flip_finest": p_flip,
                    "bin_centre_bins": b,
                    "subbin_bins": s,
                    "subbin_over_baseline_mean": s["mean"] / b["mean"],
                    "subbin_over_baseline_rms": s["rms"] / b["rms"],
                })
    print(json.dumps({"levels": L, "n": args.n, "seed": args.seed, "unit": "bins of 2^-levels",
                      "cases": cases}, indent=1))


if __name__ == "__main__":
    main()
