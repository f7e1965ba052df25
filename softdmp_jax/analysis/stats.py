"""Statistics of per-seed values: intervals of a mean and of a difference of means, and
the better / worse / tie outcome of a comparison."""
from __future__ import annotations

import math

import numpy as np



def bootstrap_ci(per_seed: np.ndarray, level: float = 0.95, n: int = 10_000,
                 seed: int = 0) -> tuple[float, float]:
  """The `level` percentile-bootstrap interval of the mean of per-seed values (NaN if none)."""
  x = np.asarray(per_seed, np.float64)
  x = x[np.isfinite(x)]
  if len(x) == 0:
    return math.nan, math.nan
  means = np.random.default_rng(seed).choice(x, (n, len(x))).mean(1)
  lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
  return float(lo), float(hi)


def difference_ci(a: np.ndarray, b: np.ndarray, level: float = 0.95, n: int = 10_000,
                  seed: int = 0, paired: bool = False) -> tuple[float, float, float]:
  """mean(a) - mean(b) of two sets of per-seed values and its percentile-bootstrap interval.
  Unpaired: seeds resampled within each set. paired: a[j] and b[j] come from the same seed
  (the same PRNG key), so seeds are resampled jointly and the interval is that of the mean
  per-seed difference; the seed's shared randomness then cancels. Non-finite values (pairs)
  are dropped; NaN if nothing is left."""
  a, b = (np.asarray(x, np.float64) for x in (a, b))
  if paired:
    if a.shape != b.shape:
      raise ValueError(f"paired per-seed values need one value per seed in each set, got "
                       f"{a.shape} and {b.shape}")
    keep = np.isfinite(a) & np.isfinite(b)
    if not keep.any():
      return math.nan, math.nan, math.nan
    lo, hi = bootstrap_ci(a[keep] - b[keep], level, n, seed)  # the mean per-seed difference
    return float(a[keep].mean() - b[keep].mean()), lo, hi
  a, b = a[np.isfinite(a)], b[np.isfinite(b)]
  if not len(a) or not len(b):
    return math.nan, math.nan, math.nan
  rng = np.random.default_rng(seed)
  diffs = rng.choice(a, (n, len(a))).mean(1) - rng.choice(b, (n, len(b))).mean(1)
  lo, hi = np.quantile(diffs, [(1 - level) / 2, (1 + level) / 2])
  return float(a.mean() - b.mean()), float(lo), float(hi)


def compare(a: np.ndarray, b: np.ndarray, paired: bool = False) -> dict:
  """Whether a is lower than b (both metrics are "lower is better"): "better" if the 95%
  interval of mean(a) - mean(b) lies below 0, "worse" if above, else "tie"."""
  diff, lo, hi = difference_ci(a, b, paired=paired)
  outcome = ("better" if hi < 0 else "worse" if lo > 0 else "tie") if math.isfinite(diff) \
      else "no data"
  return {"difference": diff, "ci95": f"[{lo:.2f}, {hi:.2f}]", "outcome": outcome}
