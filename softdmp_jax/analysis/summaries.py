"""Per-configuration and per-seed summaries of a deep sweep's agents (`agents.npz`): means
over learning, each agent's own last quarter, the rise test, diagnostics of which module
trained on what, and the best eta per method."""
from __future__ import annotations

import math

import numpy as np

from softdmp_jax import plots
from softdmp_jax.analysis.stats import mean_ci
from softdmp_jax.policies import REPORT_ORDER, is_maxpain, method_info
from softdmp_jax.spec import Run, Spec


# what a verdict needs before it counts, and the criterion of an agent that learnt
# the task: its last-quarter success (docs/reproduction.md)
MIN_SEEDS, MIN_SUCCESS = 10, 0.8


def eta_text(run: Run) -> str:
  """A run's etas as the tables print them: "eta" for SQL/DQN, "(eta+, eta-)" otherwise."""
  if not is_maxpain(run.method):
    return plots.eta_label(run.eta)
  return f"({plots.eta_label(run.eta_plus)}, {plots.eta_label(run.eta_minus)})"


def plotted_episodes(count: np.ndarray, cap: int) -> tuple[int, slice]:
  """The episodes every seed of a configuration has (the curves' length) and the slice of
  their last quarter (at least one episode)."""
  common = int(np.minimum(count, cap).min())
  return common, slice(common - max(1, common // 4), common)


def _own_mean(x: np.ndarray, start: np.ndarray, stop: np.ndarray) -> np.ndarray:
  """Per agent i, the mean of x[i, start_i:stop_i]; NaN where that window is empty."""
  x = np.asarray(x, np.float64)
  idx = np.arange(x.shape[1])
  window = (idx[None] >= start[:, None]) & (idx[None] < stop[:, None])
  with np.errstate(invalid="ignore"):
    return np.where(stop > start, (x * window).sum(1) / np.maximum(window.sum(1), 1), np.nan)


def own_last_quarter(x: np.ndarray, count: np.ndarray, cap: int) -> np.ndarray:
  """Per agent, the mean of x [agents, cap] over the last quarter (at least one episode) of
  its own recorded episodes, min(count, cap) of them: an agent that finished more episodes
  is judged on later ones than the configuration's common last quarter. NaN for an agent
  with no episode."""
  n = np.minimum(np.asarray(count), cap)
  return _own_mean(x, np.maximum(n - np.maximum(1, n // 4), 0), n)


def goal_episodes(success: np.ndarray, count: np.ndarray, cap: int) -> np.ndarray:
  """Per agent, how many of its recorded episodes, min(count, cap) of them, reached the goal
  (0: it never found the goal, not even while exploring)."""
  n = np.minimum(np.asarray(count), cap)
  recorded = np.arange(np.shape(success)[1])[None] < n[:, None]
  return (np.asarray(success, np.float64) * recorded).sum(1).round().astype(int)


def seed_mean(per_seed: np.ndarray) -> float:
  """The mean of per-agent values over the agents that have one (NaN where none has)."""
  x = np.asarray(per_seed, np.float64)
  return float(np.nanmean(x)) if np.isfinite(x).any() else math.nan


def own_last_quarter_rise(x: np.ndarray, count: np.ndarray, cap: int) -> np.ndarray:
  """Per agent, how much its curve still rises: the mean of x [agents, cap] over the second
  half of the last quarter of its own recorded episodes minus the mean over the first half
  (its last eighth against its seventh). NaN for an agent with fewer than 8 episodes."""
  n = np.minimum(np.asarray(count), cap)
  h = n // 4 // 2
  return np.where(h > 0, _own_mean(x, n - h, n) - _own_mean(x, n - 2 * h, n - h), np.nan)


def split_runs(agents: dict, seeds: int, runs) -> dict[int, dict]:
  """agents.npz's arrays (configurations x seeds on the leading axis, run-major) per
  configuration: {j: {name: array[seeds, ...]}} for the j-th run index of `runs`."""
  return {j: {k: v[i * seeds:(i + 1) * seeds] for k, v in agents.items()}
          for j, i in enumerate(runs)}


def past_record_warning(spec: Spec, per_run) -> str | None:
  """A warning naming the configurations with agents that finished more episodes than the
  record keeps (`learning.max_episodes`), or None. Their own last quarter and its rise
  (seeds.csv, summary.csv) are those of the recorded episodes, the first max_episodes, so they
  do not say where the agent ended."""
  cap = spec.learner.max_episodes
  past = {label: int((per_run[i]["count"] > cap).sum()) for i, label in enumerate(spec.labels)}
  past = {k: n for k, n in past.items() if n}
  if not past:
    return None
  most = max(int(per_run[i]["count"].max()) for i in range(len(spec.runs)))
  which, n = "; ".join(f"{k}: {n}" for k, n in past.items()), sum(past.values())
  return (f"{n} agent{'s' * (n > 1)} finished more episodes than learning.max_episodes = "
          f"{cap} records ({which}); their own last quarter is over their first {cap} "
          f"episodes, not their last (up to {most} finished: raise learning.max_episodes)")


def per_seed_rows(spec: Spec, per_run) -> list[dict]:
  """One row per agent (seeds.csv): its seed, episodes, and its own last quarter's success,
  step length and collisions (`own_last_quarter`), beside what its modules trained on, so
  that a configuration's mean can be read back to the agents it averages."""
  cap, first = spec.learner.max_episodes, spec.seeds.first
  rows = []
  for i, run in enumerate(spec.runs):
    d = per_run[i]
    own = {k: own_last_quarter(d[k], d["count"], cap)
           for k in ("success", "length", "collisions")}
    rise = own_last_quarter_rise(d["success"], d["count"], cap)
    at_goal = goal_episodes(d["success"], d["count"], cap)
    has_diag = "updates" in d  # files written before the diagnostics lack them
    untrained = untrained_modules(run.method, d["updates"]) if has_diag else None
    for j in range(len(d["count"])):
      row = {"label": run.label, "method": run.method, "eta": eta_text(run),
             "seed": first + j, "episodes": int(d["count"][j]),
             "episodes_recorded": int(min(d["count"][j], cap)),
             "goal_episodes": int(at_goal[j]),
             "success_own_last_quarter": float(own["success"][j]),
             "step_length_own_last_quarter": float(own["length"][j]),
             "collisions_own_last_quarter": float(own["collisions"][j]),
             "success_rise_own_last_quarter": float(rise[j]),
             "reached_min_success": bool(own["success"][j] >= MIN_SUCCESS)}
      if has_diag:
        row.update({"updates_plus": int(d["updates"][j, 0]),
                    "updates_minus": (int(d["updates"][j, 1]) if is_maxpain(run.method)
                                      else ""),
                    "untrained_module": bool(untrained[j])})
      if "replay_added" in d:  # transitions routed to each buffer
        sep = method_info(run.method).separate_buffers
        row.update({"routed_positive": int(d["replay_added"][j, 0]),
                    "routed_negative": int(d["replay_added"][j, 1]) if sep else ""})
      if "value_n" in d:
        row.update(mechanism_of_seed(run, d, j))
      rows.append(row)
  return rows


def summarize(spec: Spec, per_run) -> tuple[list[dict], dict]:
  """One row per configuration (means over its seeds) and its per-episode curves."""
  cap = spec.learner.max_episodes
  rows, curves = [], {}
  for i, run in enumerate(spec.runs):
    d = per_run[i]
    common, tail = plotted_episodes(d["count"], cap)
    length = d["length"][:, :common].astype(np.float64)
    coll = d["collisions"][:, :common].astype(np.float64)
    curves[run.label] = {"step length": length, "collisions": coll}
    etas = eta_text(run)
    nan = math.nan
    per_seed = lambda x: x.mean(1) if common else np.full(len(x), nan)
    rows.append({
        "label": run.label, "method": run.method, "eta": etas,
        "seeds": int(len(d["count"])), "episodes_mean": float(d["count"].mean()),
        "episodes_plotted": common,
        "step_length_mean": float(per_seed(length).mean()),
        "step_length_seed_std": float(per_seed(length).std()),
        "collisions_mean": float(per_seed(coll).mean()),
        "collisions_seed_std": float(per_seed(coll).std()),
        "collision_rate_per_step": float(coll.sum() / max(length.sum(), 1.0)),
        "success_rate": float(d["success"][:, :common].mean()) if common else nan,
        "return_mean": float(d["ret"][:, :common].mean()) if common else nan,
        "step_length_last_quarter": float(length[:, tail].mean()) if common else nan,
        "collisions_last_quarter": float(coll[:, tail].mean()) if common else nan,
    })
    if "updates" in d:
      rows[-1].update(diagnostics(run, d, length, coll, common, tail))
  return rows, curves


def untrained_modules(method: str, updates: np.ndarray) -> np.ndarray:
  """Per agent, whether a module its method uses made no gradient update. updates: [N, 2]."""
  live = np.array([True, is_maxpain(method)])
  return np.any((np.asarray(updates) == 0) & live, axis=1)


def diagnostics(run: Run, d: dict, length, coll, common: int, tail) -> dict:
  """A configuration's diagnostic columns: seed intervals, last-quarter success and bumps,
  what each module trained on (updates, routed transitions) and how the agents acted."""
  nan = math.nan
  seed_len = length.mean(1) if common else np.full(len(length), nan)
  seed_coll = coll.mean(1) if common else np.full(len(coll), nan)
  bumps = d["bumps"][:, :common].astype(np.float64)
  maxpain = is_maxpain(run.method)
  lo_l, hi_l = mean_ci(seed_len)
  lo_c, hi_c = mean_ci(seed_coll)
  untrained = untrained_modules(run.method, d["updates"])
  own = own_last_quarter(d["success"], d["count"], d["success"].shape[1])
  rise = own_last_quarter_rise(d["success"], d["count"], d["success"].shape[1])
  lo_r, hi_r = mean_ci(rise)
  return {
      "step_length_ci95": f"[{lo_l:.1f}, {hi_l:.1f}]",
      "collisions_ci95": f"[{lo_c:.1f}, {hi_c:.1f}]",
      "success_last_quarter": float(d["success"][:, tail].mean()) if common else nan,
      # each agent's own last quarter, the 80% criterion's reading (docs/reproduction.md)
      "success_own_last_quarter": seed_mean(own),
      # a success rate lies in [0, 1]: the t interval's ends are cut there (no coverage lost)
      "success_own_ci95": "[{:.2f}, {:.2f}]".format(*np.clip(mean_ci(own), 0.0, 1.0)),
      "seeds_at_min_success": int((own >= MIN_SUCCESS).sum()),
      # agents that did not reach the goal once in their own last quarter (those that never
      # reached it at all among them, seeds.csv's goal_episodes 0): they are in the mean
      # above, and `softdmp table` flags them
      "seeds_at_zero_success": int((own == 0).sum()),
      # a learning curve that has not flattened: success still rising within the last quarter.
      # False only means no rise was detected; a slow rise can hide in the seeds' noise
      # (docs/reproduction.md)
      "success_rise_own_last_quarter": seed_mean(rise),
      "success_rise_ci95": f"[{lo_r:+.3f}, {hi_r:+.3f}]",
      "success_still_rising": bool(lo_r > 0),
      # agents that finished more episodes than the record keeps (learning.max_episodes): their
      # "own last quarter" above is that of their first max_episodes episodes, not their last
      "seeds_past_record": int((d["count"] > d["success"].shape[1]).sum()),
      "bumps_mean": float(bumps.mean()) if common else nan,
      "bumps_last_quarter": float(bumps[:, tail].mean()) if common else nan,
      "untrained_seeds": int(untrained.sum()),
      "updates_plus_min": int(d["updates"][:, 0].min()),
      "updates_minus_min": int(d["updates"][:, 1].min()) if maxpain else "",
      **readings(run, d, added="replay_added"),
      **(tail_diagnostics(run, d) if "tail_from" in d else {}),
  }


def mechanism_of_seed(run: Run, d: dict, j: int) -> dict:
  """Agent j's mechanism readings (seeds.csv, the mechanism figure): the share of its
  robot-steps acting from pi+ (MaxPain), its states in wall contact, and V+ and |V-| at the
  backup's etas in free and contact states (NaN where it met none), over its last quarter of
  control steps where the
  run recorded it (results.TAIL_FIELDS), else over the whole run; `window` says which."""
  tail = "tail_from" in d and d["tail_from"][j] >= 0
  pre = "tail_" if tail else ""
  n = d[pre + "value_n"][j].astype(np.float64)
  # [module, (free, contact)]; NaN where the agent was never in that kind of state
  values = np.where(n > 0, d[pre + "value_sum"][j] / np.maximum(n, 1), np.nan)
  acted = max(n.sum(), 1.0)
  maxpain = is_maxpain(run.method)
  return {"window": "last quarter" if tail else "whole run",
          "acting_plus_frac": float(d[pre + "acted_plus"][j] / acted) if maxpain else "",
          "contact_state_frac": float(n[1] / acted),
          "v_plus_free": float(values[0, 0]), "v_plus_contact": float(values[0, 1]),
          "v_minus_abs_free": float(values[1, 0]) if maxpain else "",
          "v_minus_abs_contact": float(values[1, 1]) if maxpain else ""}


def readings(run: Run, d: dict, added: str, prefix: str = "") -> dict:
  """A configuration's mean mechanism readings over its agents (READINGS), from their
  counters over one window (prefix "": the whole run; "tail_": the last quarter's), `added`
  naming the transitions written per buffer: the share routed to the negative buffer
  (softDMP-sep), of robot-steps acting from pi+ (MaxPain) and in wall contact, and V+ and |V-|
  at the backup's etas in free and contact states. Counters a method has no use for are not
  read."""
  maxpain = is_maxpain(run.method)
  value_n = d[prefix + "value_n"]
  values = d[prefix + "value_sum"] / np.maximum(value_n[:, None, :], 1)  # [N, module, state]
  acted = np.maximum(value_n.sum(1).astype(np.float64), 1)  # robot-steps acted in
  routed = lambda a: float((a[:, 1] / np.maximum(a.sum(1), 1)).mean())
  out = (routed(d[added].astype(np.float64)) if method_info(run.method).separate_buffers
         else "",
         float((d[prefix + "acted_plus"] / acted).mean()) if maxpain else "",
         float((value_n[:, 1] / acted).mean()),
         float(values[:, 0, 0].mean()), float(values[:, 0, 1].mean()),
         float(values[:, 1, 0].mean()) if maxpain else "",
         float(values[:, 1, 1].mean()) if maxpain else "")
  return dict(zip(READINGS, out))


READINGS = ("routed_negative_frac", "acting_plus_frac", "contact_state_frac", "v_plus_free",
            "v_plus_contact", "v_minus_abs_free", "v_minus_abs_contact")
TAIL_COLUMNS = ("tail_from_step", "untrained_seeds_last_quarter",
                *(f"{k}_last_quarter" for k in READINGS))


def tail_diagnostics(run: Run, d: dict) -> dict:
  """The mechanism's columns over the run's last quarter of control steps (results.
  TAIL_FIELDS), where the verdicts read the agents: which modules still trained, what went to
  the negative buffer, how often pi+ acted and what the modules' values were. Empty strings
  where no agent reached its last quarter (an interrupted run)."""
  started = d["tail_from"] >= 0
  if not started.any():
    return dict.fromkeys(TAIL_COLUMNS, "")
  d = {k: d[k][started] for k in d if k.startswith("tail_")}
  window = readings(run, d, added="tail_added", prefix="tail_")
  # the earliest step any agent's counters began at (a resumed, extended run's may be before
  # its own last quarter)
  return {"tail_from_step": int(d["tail_from"].min()),
          "untrained_seeds_last_quarter": int(untrained_modules(run.method,
                                                                d["tail_updates"]).sum()),
          **{f"{k}_last_quarter": v for k, v in window.items()}}


def best_per_method(rows: list[dict]) -> list[dict]:
  """For each method, the configuration with the shortest average step length over learning
  (the paper shows the best eta per method; ties broken by fewer collisions)."""
  out = []
  for method in REPORT_ORDER:
    cand = [r for r in rows if r["method"] == method and not math.isnan(r["step_length_mean"])]
    if cand:
      out.append(min(cand, key=lambda r: (r["step_length_mean"], r["collisions_mean"])))
  return out


SOFTDMP = ("softdmp_one", "softdmp_sep")


def report_agents(seed_rows: list[dict]) -> list[dict]:
  """The agents a report animates (`softdmp rollout --report`): the median-seed agent of the
  best configuration and of the best softDMP configuration. Best: the highest mean own
  last-quarter success over seeds (seeds.csv's `success_own_last_quarter`), ties to the
  shorter own last-quarter step length; the median seed: the lower median of the
  configuration's seeds by own last-quarter step length. One agent when the best
  configuration is a softDMP. Returns [{"label", "seed", "why"}]."""
  runs: dict[str, list[dict]] = {}
  for r in seed_rows:
    runs.setdefault(r["label"], []).append(r)
  score = lambda rows: (-np.mean([float(r["success_own_last_quarter"]) for r in rows]),
                        np.mean([float(r["step_length_own_last_quarter"]) for r in rows]))
  ranked = sorted(runs, key=lambda label: score(runs[label]))
  if not ranked:
    raise ValueError("no agents to choose from")
  picks = [(ranked[0], "best configuration")]
  soft = [label for label in ranked if runs[label][0]["method"] in SOFTDMP]
  if soft and soft[0] != ranked[0]:
    picks.append((soft[0], "best softDMP"))
  out = []
  for label, why in picks:
    rows = sorted(runs[label], key=lambda r: (float(r["step_length_own_last_quarter"]),
                                              int(r["seed"])))
    out.append({"label": label, "seed": int(rows[(len(rows) - 1) // 2]["seed"]), "why": why})
  return out
