"""Statistics of per-seed values: an interval of a mean, the paired (or Welch) difference of
two configurations with its interval and p-value, and Holm's correction within a claim.

The intervals are Student t intervals (`scipy.stats.ttest_1samp` / `ttest_rel` /
`ttest_ind(equal_var=False)` and their `confidence_interval`): over 10 seeds a percentile
bootstrap covers the true mean in only about 87-91% of cases, the t interval in 95% for
normal seeds and in 93-97% for two-cluster ones (tests/test_stats.py, 2,000 draws each).
`mean_ci(..., method="bca")` gives scipy's BCa bootstrap interval instead, for skewed values
with many seeds. Non-finite values (pairs, when paired) are dropped; NaN where too few are
left (fewer than 2).
"""
from __future__ import annotations

import math

import numpy as np
from scipy import stats as _st

LEVEL = 0.95
ALPHA = 1 - LEVEL


def _finite(x) -> np.ndarray:
  x = np.asarray(x, np.float64)
  return x[np.isfinite(x)]


def mean_ci(per_seed, level: float = LEVEL, method: str = "t") -> tuple[float, float]:
  """The `level` interval of the mean of per-seed values: "t" (Student) or "bca" (scipy's
  bias-corrected and accelerated bootstrap, 10,000 resamples, fixed seed). NaN below 2
  values; a point where every value is equal."""
  x = _finite(per_seed)
  if len(x) < 2:
    return math.nan, math.nan
  if np.ptp(x) == 0:
    return float(x[0]), float(x[0])
  if method == "t":
    ci = _st.ttest_1samp(x, 0.0).confidence_interval(level)
  elif method == "bca":
    ci = _st.bootstrap((x,), np.mean, confidence_level=level, method="BCa", n_resamples=10_000,
                       random_state=np.random.default_rng(0)).confidence_interval
  else:
    raise ValueError(f"unknown interval method {method!r}; choose t or bca")
  return float(ci.low), float(ci.high)


def difference(a, b, paired: bool = False, level: float = LEVEL) -> dict:
  """mean(a) - mean(b) of two sets of per-seed values, its `level` interval and two-sided
  p-value. paired: a[j] and b[j] come from the same seed (the same PRNG key), so the test is
  on the per-seed differences (`ttest_rel`) and the seed's shared randomness cancels;
  unpaired: Welch's t test. Returns {"difference", "low", "high", "p", "n"}."""
  a, b = (np.asarray(x, np.float64) for x in (a, b))
  nan = {"difference": math.nan, "low": math.nan, "high": math.nan, "p": math.nan, "n": 0}
  if paired:
    if a.shape != b.shape:
      raise ValueError(f"paired per-seed values need one value per seed in each set, got "
                       f"{a.shape} and {b.shape}")
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    if len(a) < 2:
      return nan
    d = a - b
    if np.ptp(d) == 0:  # every seed the same difference: the t statistic is undefined
      p = 1.0 if d[0] == 0 else 0.0
      return {"difference": float(d[0]), "low": float(d[0]), "high": float(d[0]), "p": p,
              "n": len(d)}
    res = _st.ttest_rel(a, b)
  else:
    a, b = _finite(a), _finite(b)
    if len(a) < 2 or len(b) < 2:
      return nan
    if np.ptp(a) == 0 and np.ptp(b) == 0:
      diff = float(a[0] - b[0])
      return {"difference": diff, "low": diff, "high": diff, "p": 1.0 if diff == 0 else 0.0,
              "n": min(len(a), len(b))}
    res = _st.ttest_ind(a, b, equal_var=False)
  ci = res.confidence_interval(level)
  return {"difference": float(a.mean() - b.mean()), "low": float(ci.low),
          "high": float(ci.high), "p": float(res.pvalue), "n": len(a)}


def holm(pvalues) -> np.ndarray:
  """Holm's step-down adjusted p-values of a family of tests (NaN entries stay NaN and do not
  count): the k-th smallest of m is multiplied by m - k + 1, made monotone, capped at 1."""
  p = np.asarray(pvalues, np.float64)
  out = np.full(p.shape, np.nan)
  ok = np.flatnonzero(np.isfinite(p))
  m = len(ok)
  if not m:
    return out
  order = ok[np.argsort(p[ok], kind="stable")]
  adjusted = np.maximum.accumulate(p[order] * (m - np.arange(m)))
  out[order] = np.minimum(adjusted, 1.0)
  return out


def outcome(diff: float, p: float, alpha: float = ALPHA) -> str:
  """Lower is better on every metric compared: "better" where a is significantly lower than b
  (p < alpha), "worse" where significantly higher, "tie" otherwise, "no data" without a
  test."""
  if not (math.isfinite(diff) and math.isfinite(p)):
    return "no data"
  if p >= alpha:
    return "tie"
  return "better" if diff < 0 else "worse" if diff > 0 else "tie"


def compare(a, b, paired: bool = False) -> dict:
  """One comparison of per-seed values, uncorrected: the difference, its 95% interval, the
  p-value and the outcome at that p (claims correct a claim's p-values with `holm`)."""
  r = difference(a, b, paired=paired)
  return {"difference": r["difference"], "ci95": f"[{r['low']:.2f}, {r['high']:.2f}]",
          "p_value": r["p"], "outcome": outcome(r["difference"], r["p"])}
