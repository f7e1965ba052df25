"""The analysis statistics mean what their labels say (analysis.stats)."""
import numpy as np
import pytest

from softdmp_jax.analysis.stats import compare, difference, holm, mean_ci, outcome


@pytest.mark.parametrize("draw", ["normal", "two_clusters"])
def test_95_percent_intervals_cover_the_mean_95_percent_of_the_time(draw):
  """On simulated seeds with a known mean (10 per configuration, as the reports have), the
  intervals of a mean and of a paired difference cover the truth in 93-97% of 2,000 draws.
  Two clusters: a seed either finds the task (0.9) or not (0.2), 60:40, plus noise."""
  rng = np.random.default_rng(0)
  n, draws = 10, 2000

  def seeds(size):
    if draw == "normal":
      return rng.normal(0.5, 0.2, size), 0.5
    found = rng.random(size) < 0.6
    return np.where(found, 0.9, 0.2) + rng.normal(0, 0.05, size), 0.6 * 0.9 + 0.4 * 0.2

  covered_mean = covered_diff = 0
  for _ in range(draws):
    x, mu = seeds(n)
    lo, hi = mean_ci(x)
    covered_mean += lo <= mu <= hi
    shared, _ = seeds(n)  # a seed effect both configurations share, cancelled by pairing
    a, b = shared + rng.normal(0.1, 0.1, n), shared + rng.normal(0.0, 0.1, n)
    d = difference(a, b, paired=True)
    covered_diff += d["low"] <= 0.1 <= d["high"]
  assert 0.93 <= covered_mean / draws <= 0.97, covered_mean / draws
  assert 0.93 <= covered_diff / draws <= 0.97, covered_diff / draws


def test_paired_difference_is_scipys_ttest_rel_and_welch_unpaired():
  from scipy import stats

  rng = np.random.default_rng(1)
  a, b = rng.normal(1.0, 1.0, 12), rng.normal(0.0, 1.0, 12)
  d = difference(a, b, paired=True)
  ref = stats.ttest_rel(a, b)
  assert d["p"] == pytest.approx(ref.pvalue) and d["n"] == 12
  assert (d["low"], d["high"]) == pytest.approx(tuple(ref.confidence_interval()))
  assert d["difference"] == pytest.approx((a - b).mean())
  w = difference(a, b)
  assert w["p"] == pytest.approx(stats.ttest_ind(a, b, equal_var=False).pvalue)
  a[3] = np.nan  # the pair is dropped
  assert difference(a, b, paired=True)["n"] == 11
  with pytest.raises(ValueError, match="one value per seed"):
    difference(a, b[:5], paired=True)
  assert np.isnan(difference([1.0], [2.0], paired=True)["p"])
  same = difference(np.ones(5), np.zeros(5), paired=True)  # every seed 1 lower: no variance
  assert same["difference"] == 1.0 and same["p"] == 0.0 and outcome(-1.0, 0.0) == "better"
  lo, hi = mean_ci(rng.exponential(1.0, 40), method="bca")
  assert lo < hi
  with pytest.raises(ValueError, match="unknown interval method"):
    mean_ci([1.0, 2.0], method="percentile")


def test_holm_adjusts_within_a_family():
  # the textbook example: 0.01, 0.04, 0.03, 0.005 -> 0.03, 0.06, 0.06, 0.02
  np.testing.assert_allclose(holm([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02])
  np.testing.assert_allclose(holm([0.5, np.nan, 0.9]), [1.0, np.nan, 1.0])
  assert holm([]).shape == (0,)


def test_an_outcome_is_read_at_its_p_value():
  rng = np.random.default_rng(2)
  low, high = rng.normal(100, 5, 12), rng.normal(200, 5, 12)
  r = compare(low, high, paired=True)
  assert r["outcome"] == "better" and r["p_value"] < 1e-6
  assert compare(high, low, paired=True)["outcome"] == "worse"
  assert outcome(-3.0, 0.2) == "tie" and outcome(np.nan, 0.01) == "no data"


def test_a_success_interval_stays_within_0_and_1():
  """Four agents that always reach the goal and one at 60% over its last quarter: the t
  interval of their mean passes 1, and the summary cuts it at 1 (a rate lies in [0, 1])."""
  from conftest import synthetic_agents
  from softdmp_jax.analysis import report
  from softdmp_jax.analysis.summaries import own_last_quarter
  from softdmp_jax.config import build_spec, load_config

  cfg = load_config("tmaze", ["learning.max_episodes=40", "learning.seeds=5"])
  agents = synthetic_agents(cfg, np.random.default_rng(0))
  per_run = report.split_runs(agents, 5, range(len(cfg["run"])))
  d = per_run[0]
  d["count"][:] = 40
  d["success"][:] = True
  d["success"][4, 30:34] = False  # seed 4: 6 of its last 10 episodes
  own = own_last_quarter(d["success"], d["count"], 40)
  assert mean_ci(own)[1] > 1.0
  rows, _ = report.summarize(build_spec(cfg), per_run)
  lo, hi = (float(x) for x in rows[0]["success_own_ci95"].strip("[]").split(","))
  assert 0.0 <= lo < hi == 1.0


def test_mechanism_readings_per_seed(tmaze_sweep, tmp_path):
  """seeds.csv carries each MaxPain agent's mechanism readings over its last quarter where the
  run recorded it (else the whole run, and says so), read from its counters, and the report
  draws them (mechanism.png)."""
  import csv
  import shutil

  from softdmp_jax import results
  from softdmp_jax.sweeps import redraw

  rows = list(csv.DictReader(open(tmaze_sweep / "seeds.csv")))
  agents = np.load(tmaze_sweep / "agents.npz")
  assert (tmaze_sweep / "mechanism.png").is_file()
  dmp = [(i, r) for i, r in enumerate(rows) if r["method"] == "dmp"]
  assert dmp and all(r["window"] == "last quarter" for _, r in dmp)
  for i, r in dmp:
    acted = agents["tail_value_n"][i].sum()
    assert float(r["acting_plus_frac"]) == pytest.approx(agents["tail_acted_plus"][i] / acted)
    assert float(r["v_plus_free"]) == pytest.approx(
        agents["tail_value_sum"][i, 0, 0] / agents["tail_value_n"][i, 0], rel=1e-6)
  assert all(r["acting_plus_frac"] == "" for r in rows if r["method"] == "sql")
  # a folder written without the last-quarter counters reads the whole run
  old = tmp_path / "tmaze"
  shutil.copytree(tmaze_sweep, old)
  kept = {k: v for k, v in agents.items() if k not in results.TAIL_FIELDS}
  results.save_npz(old / "agents.npz", **kept)
  redraw(old, log=lambda *_: None)
  rows = list(csv.DictReader(open(old / "seeds.csv")))
  i, r = next((i, r) for i, r in enumerate(rows) if r["method"] == "softdmp_sep")
  assert r["window"] == "whole run"
  assert float(r["acting_plus_frac"]) == pytest.approx(
      agents["acted_plus"][i] / agents["value_n"][i].sum())
