"""Reports of the sweeps: summary tables, best-eta selection and figures, for the tabular
learners (Fig 3) and the maze agents (Fig 7) alike.

Training writes its records (`arrays.npz`, `agents.npz`); everything here reads them and
writes `summary.csv` and the figures, so a finished or interrupted run can be redrawn
without training (`redraw`, `softdmp redraw`).
"""
from __future__ import annotations

import json
import math
import pathlib

import numpy as np

from softdmp_jax import plots, results
from softdmp_jax.envs.layout import load_layout
from softdmp_jax.policies import METHODS, is_maxpain

# Methods in the order of the paper's legends; the first three carry an eta grid.
METHOD_ORDER = ("sql", "softdmp_one", "softdmp_sep", "dqn", "dmp")
# What a maze sweep records per agent and episode (agents.npz), and its diagnostics
EPISODE_FIELDS = ("length", "collisions", "ret", "success", "bumps", "count")
DIAG_FIELDS = ("updates", "acted_plus", "value_sum", "value_n")
# what a verdict needs before it counts, and the criterion of an agent that learnt
# the task: its last-quarter success (docs/reproduction.md)
MIN_SEEDS, MIN_SUCCESS = 10, 0.8


def eta_text(run: dict) -> str:
  """A run's etas as the tables print them: "eta" for SQL/DQN, "(eta+, eta-)" otherwise."""
  if not is_maxpain(run["method"]):
    return plots.eta_label(run["eta"])
  return f"({plots.eta_label(run['eta_plus'])}, {plots.eta_label(run['eta_minus'])})"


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


def past_record_warning(cfg, per_run) -> str | None:
  """A warning naming the configurations with agents that finished more episodes than the
  record keeps (`learning.max_episodes`), or None. Their own last quarter and its rise
  (seeds.csv, summary.csv) are those of the recorded episodes, the first max_episodes, so they
  do not say where the agent ended."""
  cap = cfg["learning"]["max_episodes"]
  past = {run["label"]: int((per_run[i]["count"] > cap).sum()) for i, run in enumerate(cfg["run"])}
  past = {k: n for k, n in past.items() if n}
  if not past:
    return None
  most = max(int(per_run[i]["count"].max()) for i in range(len(cfg["run"])))
  which, n = "; ".join(f"{k}: {n}" for k, n in past.items()), sum(past.values())
  return (f"{n} agent{'s' * (n > 1)} finished more episodes than learning.max_episodes = "
          f"{cap} records ({which}); their own last quarter is over their first {cap} "
          f"episodes, not their last (up to {most} finished: raise learning.max_episodes)")


def draw_report(cfg, layout, out_dir, agents, steps_done, interrupted,
                log=print) -> tuple[list, list]:
  """summary.csv, claims.csv (the paper's claims: `claims`) and the figures of one maze
  sweep; returns (best rows, names of the files besides summary.csv). `log` gets a warning
  where some agent finished more episodes than the record keeps (`past_record_warning`)."""
  learning, seeds = cfg["learning"], cfg["learning"]["seeds"]
  # files written before the diagnostics lack them: their summary keeps its old columns
  fields = [k for k in EPISODE_FIELDS + DIAG_FIELDS + ("replay_added",) if k in agents]
  per_run = split_runs({k: agents[k] for k in fields}, seeds, range(len(cfg["run"])))
  if warning := past_record_warning(cfg, per_run):
    log(f"  warning: {warning}")
  rows, curves = summarize(cfg, per_run)
  results.save_csv(out_dir / "summary.csv", rows)
  results.save_csv(out_dir / "seeds.csv", per_seed_rows(cfg, per_run))
  stopped = f"at step {steps_done} of {learning['n_steps']}" if interrupted else ""
  verdicts = claims(cfg, per_run, rows, layout.name,
                    stopped=stopped and f"interrupted {stopped}")
  if verdicts:
    results.save_csv(out_dir / "claims.csv", verdicts)
  best = best_per_method(rows)
  name = cfg["experiment"]["name"]
  status = f"INTERRUPTED {stopped}; " if stopped else ""
  # a shipped sweep is named after its maze; a user's may train another name on it
  where = name if name == layout.name else f"{name} ({layout.name})"
  robots = learning.get("robots", 1)  # a config without the key has one robot per agent
  per_agent = f"{robots} robots per agent, " if robots > 1 else ""
  title = (f"{status}{per_agent}{seeds} seeds (mean, band ±1 std; moving average "
           f"{learning['smooth']})")
  figures = []
  if best:
    fig = plots.learning_curves({plots.method_label(r): curves[r["label"]] for r in best},
                                learning["smooth"], f"{where}: best eta per method, {title}")
    results.save_figure(out_dir / "learning_curves.png", fig)
    plots.plt.close(fig)
    with_seeds = [{**r, "seed_points": tuple(curves[r["label"]][k].mean(1) for k in
                                             ("step length", "collisions"))}
                  if curves[r["label"]]["step length"].shape[1] else r for r in best]
    fig = plots.method_scatter(rows, with_seeds, f"{where}: {status}average over learning, "
                               f"{seeds} seeds (diamonds: each seed of the best); lower left "
                               "is better")
    results.save_figure(out_dir / "scatter.png", fig)
    plots.plt.close(fig)
    figures = ["learning_curves.png", "scatter.png"]
    if "success" in agents:
      fig = success_figure(cfg, per_run, best, f"{where}: {status}goal reached per seed "
                           f"(dashed: the {MIN_SUCCESS:.0%} criterion)")
      results.save_figure(out_dir / "success.png", fig)
      plots.plt.close(fig)
      figures.append("success.png")
  return best, ["seeds.csv", *figures] + (["claims.csv"] if verdicts else [])


def success_figure(cfg, per_run, best, title: str):
  """plots.success_curves of the best configuration per method: every seed's own episodes,
  its last-quarter success in the legend (`own_last_quarter`, as seeds.csv has it)."""
  cap, index = cfg["learning"]["max_episodes"], {r["label"]: i for i, r in enumerate(cfg["run"])}
  panels, finals = {}, {}
  for r in best:
    d = per_run[index[r["label"]]]
    label = plots.method_label(r)
    panels[label] = [d["success"][j, :min(c, cap)].astype(float)
                     for j, c in enumerate(d["count"])]
    finals[label] = own_last_quarter(d["success"], d["count"], cap).tolist()
  episodes = min((len(s) for p in panels.values() for s in p), default=0)
  window = max(cfg["learning"]["smooth"], episodes // 20, 1)
  return plots.success_curves(panels, finals, window, MIN_SUCCESS, title,
                              cfg["learning"].get("first_seed", 0))


def per_seed_rows(cfg, per_run) -> list[dict]:
  """One row per agent (seeds.csv): its seed, episodes, and its own last quarter's success,
  step length and collisions (`own_last_quarter`), beside what its modules trained on, so
  that a configuration's mean can be read back to the agents it averages."""
  cap, first = cfg["learning"]["max_episodes"], cfg["learning"].get("first_seed", 0)
  rows = []
  for i, run in enumerate(cfg["run"]):
    d = per_run[i]
    own = {k: own_last_quarter(d[k], d["count"], cap)
           for k in ("success", "length", "collisions")}
    rise = own_last_quarter_rise(d["success"], d["count"], cap)
    has_diag = "updates" in d  # files written before the diagnostics lack them
    untrained = untrained_modules(run["method"], d["updates"]) if has_diag else None
    for j in range(len(d["count"])):
      row = {"label": run["label"], "method": run["method"], "eta": eta_text(run),
             "seed": first + j, "episodes": int(d["count"][j]),
             "episodes_recorded": int(min(d["count"][j], cap)),
             "success_own_last_quarter": float(own["success"][j]),
             "step_length_own_last_quarter": float(own["length"][j]),
             "collisions_own_last_quarter": float(own["collisions"][j]),
             "success_rise_own_last_quarter": float(rise[j]),
             "reached_min_success": bool(own["success"][j] >= MIN_SUCCESS)}
      if has_diag:
        row.update({"updates_plus": int(d["updates"][j, 0]),
                    "updates_minus": (int(d["updates"][j, 1]) if is_maxpain(run["method"])
                                      else ""),
                    "untrained_module": bool(untrained[j])})
      if "replay_added" in d:  # transitions routed to each buffer
        sep = run["method"] == "softdmp_sep"
        row.update({"routed_positive": int(d["replay_added"][j, 0]),
                    "routed_negative": int(d["replay_added"][j, 1]) if sep else ""})
      rows.append(row)
  return rows


def redraw(out_dir, smooth: int | None = None, log=print) -> list[str]:
  """Redraw a maze sweep's summary.csv and figures from the files it wrote (config.json,
  agents[.partial].npz, manifest[.partial].json), without training: to look again at a
  finished or interrupted run, or with another moving-average window (`smooth`). The agents
  and the manifest are left as they are. Returns the names of the files written."""
  out_dir = pathlib.Path(out_dir)
  for interrupted, stem in ((False, ""), (True, ".partial")):
    agents_path, manifest_path = out_dir / f"agents{stem}.npz", out_dir / f"manifest{stem}.json"
    if agents_path.is_file() and manifest_path.is_file():
      break
  else:
    raise FileNotFoundError(f"{out_dir}: no agents.npz and manifest.json (nor their .partial "
                            "versions): not the results folder of a maze sweep")
  cfg_path = out_dir / "config.json"
  if not cfg_path.is_file():
    raise FileNotFoundError(f"{out_dir}: no config.json beside {agents_path.name}")
  try:
    cfg = json.loads(cfg_path.read_text())
    steps_done = json.loads(manifest_path.read_text())["timing"]["steps_done"]
  except (KeyError, TypeError, json.JSONDecodeError) as err:
    raise ValueError(f"{out_dir}: {manifest_path.name} or config.json unreadable "
                     f"({type(err).__name__}: {err})") from None
  if not isinstance(cfg, dict) or cfg.get("experiment", {}).get("kind") != "maze_learning":
    raise ValueError(f"{cfg_path}: not a maze_learning sweep's config")
  if smooth is not None:
    cfg = {**cfg, "learning": {**cfg.get("learning", {}), "smooth": smooth}}
  with np.load(agents_path) as f:
    agents = {k: f[k] for k in f.files}
  try:
    layout = load_layout(cfg["env"]["maze"])
    _, figures = draw_report(cfg, layout, out_dir, agents, steps_done, interrupted, log)
  except KeyError as err:  # files of another version, or edited by hand
    raise ValueError(f"{out_dir}: config.json or {agents_path.name} lacks {err}") from None
  log(f"  redrew {out_dir}/ (summary.csv{', ' + ', '.join(figures) if figures else ''}) "
      f"from {agents_path.name}")
  return ["summary.csv", *figures]


def summarize(cfg, per_run) -> tuple[list[dict], dict]:
  """One row per configuration (means over its seeds) and its per-episode curves."""
  cap = cfg["learning"]["max_episodes"]
  rows, curves = [], {}
  for i, run in enumerate(cfg["run"]):
    d = per_run[i]
    common, tail = plotted_episodes(d["count"], cap)
    length = d["length"][:, :common].astype(np.float64)
    coll = d["collisions"][:, :common].astype(np.float64)
    curves[run["label"]] = {"step length": length, "collisions": coll}
    etas = eta_text(run)
    nan = math.nan
    per_seed = lambda x: x.mean(1) if common else np.full(len(x), nan)
    rows.append({
        "label": run["label"], "method": run["method"], "eta": etas,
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


def untrained_modules(method: str, updates: np.ndarray) -> np.ndarray:
  """Per agent, whether a module its method uses made no gradient update. updates: [N, 2]."""
  live = np.array([True, is_maxpain(method)])
  return np.any((np.asarray(updates) == 0) & live, axis=1)


def diagnostics(run: dict, d: dict, length, coll, common: int, tail) -> dict:
  """A configuration's diagnostic columns: seed intervals, last-quarter success and bumps,
  what each module trained on (updates, routed transitions) and how the agents acted."""
  nan = math.nan
  seed_len = length.mean(1) if common else np.full(len(length), nan)
  seed_coll = coll.mean(1) if common else np.full(len(coll), nan)
  bumps = d["bumps"][:, :common].astype(np.float64)
  added = d["replay_added"].astype(np.float64)
  maxpain = is_maxpain(run["method"])
  values = d["value_sum"] / np.maximum(d["value_n"][:, None, :], 1)  # [N, module, state]
  acted = np.maximum(d["value_n"].sum(1).astype(np.float64), 1)  # robot-steps acted in
  lo_l, hi_l = bootstrap_ci(seed_len)
  lo_c, hi_c = bootstrap_ci(seed_coll)
  untrained = untrained_modules(run["method"], d["updates"])
  own = own_last_quarter(d["success"], d["count"], d["success"].shape[1])
  rise = own_last_quarter_rise(d["success"], d["count"], d["success"].shape[1])
  lo_r, hi_r = bootstrap_ci(rise)
  return {
      "step_length_ci95": f"[{lo_l:.1f}, {hi_l:.1f}]",
      "collisions_ci95": f"[{lo_c:.1f}, {hi_c:.1f}]",
      "success_last_quarter": float(d["success"][:, tail].mean()) if common else nan,
      # each agent's own last quarter, the 80% criterion's reading (docs/reproduction.md)
      "success_own_last_quarter": seed_mean(own),
      "success_own_ci95": "[{:.2f}, {:.2f}]".format(*bootstrap_ci(own)),
      "seeds_at_min_success": int((own >= MIN_SUCCESS).sum()),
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
      "routed_negative_frac": (float((added[:, 1] / np.maximum(added.sum(1), 1)).mean())
                               if run["method"] == "softdmp_sep" else ""),
      "acting_plus_frac": float((d["acted_plus"] / acted).mean()) if maxpain else "",
      "contact_state_frac": float((d["value_n"][:, 1] / acted).mean()),
      "v_plus_free": float(values[:, 0, 0].mean()),
      "v_plus_contact": float(values[:, 0, 1].mean()),
      "v_minus_abs_free": float(values[:, 1, 0].mean()) if maxpain else "",
      "v_minus_abs_contact": float(values[:, 1, 1].mean()) if maxpain else "",
  }


def best_per_method(rows: list[dict]) -> list[dict]:
  """For each method, the configuration with the shortest average step length over learning
  (the paper shows the best eta per method; ties broken by fewer collisions)."""
  out = []
  for method in METHOD_ORDER:
    cand = [r for r in rows if r["method"] == method and not math.isnan(r["step_length_mean"])]
    if cand:
      out.append(min(cand, key=lambda r: (r["step_length_mean"], r["collisions_mean"])))
  return out


def tabular_report(cfg: dict, name: str, out_dir, per_run: dict) -> None:
  """summary.csv, arrays.npz and learning_curves.png of a tabular learning sweep (Fig 3).
  per_run: {run index: {"length", "ret", "success", "count"}, each [seeds, ...]}."""
  learning = cfg["learning"]
  seeds = learning["seeds"]
  rows, curves = [], {}
  for i, run in enumerate(cfg["run"]):
    d = per_run[i]
    common, tail = plotted_episodes(d["count"], learning["max_episodes"])
    lengths, rets, succ = d["length"][:, :common], d["ret"][:, :common], d["success"][:, :common]
    curves[run["label"]] = {"step length": lengths, "reward": rets}
    nan = math.nan
    rows.append({
        "label": run["label"], "method": run["method"], "eta": eta_text(run), "seeds": seeds,
        "episodes_mean": float(d["count"].mean()), "episodes_plotted": common,
        "step_length_mean": float(lengths.mean()) if common else nan,
        "reward_mean": float(rets.mean()) if common else nan,
        "success_rate": float(succ.mean()) if common else nan,
        "step_length_last_quarter": float(lengths[:, tail].mean()) if common else nan,
        "reward_last_quarter": float(rets[:, tail].mean()) if common else nan,
        "reward_last_quarter_seed_std": float(rets[:, tail].mean(1).std()) if common else nan,
    })
  results.save_csv(out_dir / "summary.csv", rows)
  results.save_npz(out_dir / "arrays.npz", **{
      f"run{i}_{k}": v for i, d in per_run.items() for k, v in d.items()})
  fig = plots.learning_curves(curves, learning["smooth"],
                              f"{name}: tabular learning, {seeds} seeds "
                              f"(moving average {learning['smooth']}, band ±1 std)")
  results.save_figure(out_dir / "learning_curves.png", fig)
  plots.plt.close(fig)


def qvi_report(cfg: dict, mdp, out_dir, etas: np.ndarray, res, greedy_steps=None
               ) -> tuple[list[dict], list[str]]:
  """arrays.npz, summary.csv and the figures of a QVI sweep (Figs 1, 2, 5): the chain's
  values per eta, or the grid's values and two-end policies at the extreme etas.
  greedy_steps: per eta, the steps the greedy policy on Q*_eta takes from the start to the
  goal (-1: never; tabular.qvi.greedy_steps_to_goal), a summary column where given. Returns
  (summary rows, figure names)."""
  c = cfg["qvi"]
  results.save_npz(out_dir / "arrays.npz", eta=etas, q=res.q, v=res.v,
                   iterations=res.iterations, residual=res.residual,
                   cells=np.asarray(mdp.cells), absorbing=np.asarray(mdp.absorbing))
  start = int(mdp.start)
  rows = [{"eta": plots.eta_label(float(e)), "gamma": c["gamma"],
           "iterations": int(res.iterations[i]),
           "residual": float(res.residual[i]), "converged": bool(res.residual[i] <= c["tol"]),
           "v_min": float(res.v[i].min()), "v_mean": float(res.v[i].mean()),
           "v_max": float(res.v[i].max()), "v_start": float(res.v[i][start]),
           **({} if greedy_steps is None else {"greedy_steps_to_goal": int(greedy_steps[i])})}
          for i, e in enumerate(etas)]
  results.save_csv(out_dir / "summary.csv", rows)
  figures = []
  if cfg["mdp"]["kind"] == "chain":
    fig = plots.chain_values(etas, res.v, f"{mdp.name}: V* of soft QVI (gamma={c['gamma']})")
    figures.append(("chain_values.png", fig))
  else:
    lo, hi = int(np.argmin(etas)), int(np.argmax(etas))
    name = lambda i: "max" if etas[i] == np.inf else "min" if etas[i] == -np.inf else (
        f"eta={plots.eta_label(float(etas[i]))}")
    fig = plots.grid_values(mdp, {f'"{name(hi)}" operator': res.v[hi],
                                  f'"{name(lo)}" operator': res.v[lo]},
                            f"{mdp.name}: V* (gamma={c['gamma']})")
    figures.append(("grid_values.png", fig))
    q_hi, q_lo = res.q[hi], res.q[lo]
    panels = {f"(a) argmax Q^{name(hi)}": plots.tied_actions(q_hi, True),
              f"(b) argmin Q^{name(hi)}": plots.tied_actions(q_hi, False),
              f"(c) argmax Q^{name(lo)}": plots.tied_actions(q_lo, True),
              f"(d) argmin Q^{name(lo)}": plots.tied_actions(q_lo, False)}
    figures.append(("grid_policies.png", plots.grid_policies(
        mdp, panels, f"{mdp.name}: two-end policies (black bar: stop)")))
  for fname, fig in figures:
    results.save_figure(out_dir / fname, fig)
    plots.plt.close(fig)
  return rows, [f for f, _ in figures]


# ------------------------------------------------------------- the paper's claims (Fig 7)

# The paper's best eta per method and maze ([softDMP] Section V.C); a MaxPain grid point is
# (eta, -eta).
PAPER_BEST_ETA = {
    "sql": {"umaze": "0", "tmaze": "0", "three_room": "0"},
    "softdmp_sep": {"umaze": "(1000, -1000)", "tmaze": "(100, -100)",
                    "three_room": "(1000, -1000)"},
    "softdmp_one": {"umaze": "(1000, -1000)", "tmaze": "(10, -10)", "three_room": "(10, -10)"},
}
METRICS = ("length", "collisions")  # episode length (steps) and collisions, lower is better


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


def _verdict(outcomes: list[str], need: int | None = None) -> str:
  """supported: every comparison (or `need` of them) better; contradicted: as many worse;
  mixed: some of each; else inconclusive."""
  need = len(outcomes) if need is None else need
  better, worse = outcomes.count("better"), outcomes.count("worse")
  if better >= need and not worse:
    return "supported"
  if worse >= need:
    return "contradicted"
  return "mixed" if better and worse else "inconclusive"


def claims(cfg: dict, per_run: dict, rows: list[dict], maze: str,
           stopped: str | None = None) -> list[dict]:
  """A verdict for each of the paper's Fig 7 claims on one maze, from per-seed averages over
  learning, with every comparison it rests on (a 95% bootstrap interval of the difference,
  paired by seed, over the first `episodes` episodes, those every seed of both
  configurations has).

  The claims: (1) SQL and the softDMPs (each at its best eta) beat DQN and DMP on step length
  and collisions; (2) softDMP-sep beats softDMP-one at most etas; (3) the best eta per method
  is the paper's; (4) SQL at eta = 0 avoids collisions well (better than DQN, no worse than
  any other SQL eta). Each row says whether its evidence is `final` or `provisional` (fewer
  than MIN_SEEDS seeds, an agent with a module that never trained, or a best method below
  MIN_SUCCESS success over each agent's own last quarter of episodes, the mean that
  summary.csv's success_own_last_quarter gives, or a run that stopped before its budget:
  `stopped` says where, "interrupted at step 32000 of 60000")."""
  cap = cfg["learning"]["max_episodes"]
  episodes_of, common_of, success_of = {}, {}, {}
  for i, run in enumerate(cfg["run"]):
    d = per_run[i]
    common, _ = plotted_episodes(d["count"], cap)
    episodes_of[run["label"]] = {field: d[field].astype(np.float64) for field in METRICS}
    common_of[run["label"]] = common
    # whether the agents learnt the task is read where each ended, its own last quarter (the
    # 80% criterion's reading, summary.csv's success_own_last_quarter), not over the episodes
    # every seed has: a seed that finishes few episodes would put that window early in the run
    success_of[run["label"]] = seed_mean(own_last_quarter(d["success"], d["count"], cap))

  def per_seed(label, metric, n):
    x = episodes_of[label][metric]
    return x[:, :n].mean(1) if n else np.full(len(x), np.nan)
  by_label = {r["label"]: r for r in rows}
  best = {r["method"]: r for r in best_per_method(rows)}
  out = []

  def add(claim, comparison, a, b, metric):
    # paired: seed j of every configuration ran from the same key (the same initial networks
    # and exploration draws), and the seed decides much of the outcome (docs/reproduction.md).
    # Over the episodes both have: runs are budgets of steps, and a configuration that
    # finishes more episodes would otherwise be judged on later ones than the other
    n = min(common_of[a["label"]], common_of[b["label"]])
    res = compare(per_seed(a["label"], metric, n), per_seed(b["label"], metric, n),
                  paired=True)
    out.append({"maze": maze, "claim": claim, "comparison": comparison, "metric": metric,
                "a": a["label"], "b": b["label"], "episodes": n, **res})
    return res["outcome"]

  def verdict_row(claim, text, outcomes, need=None, involved=(), absent=()):
    out.append({"maze": maze, "claim": claim, "comparison": "VERDICT", "metric": "",
                "a": "", "b": "", "episodes": "", "difference": "", "ci95": "",
                "outcome": _verdict(outcomes, need) if outcomes else "no data",
                "evidence": evidence(involved, absent), "detail": text})

  def evidence(labels, absent=()) -> str:
    notes = [f"{', '.join(absent)} not in this sweep"] if absent else []
    if not labels:  # nothing to compare: say what is missing, not "0 seeds"
      return "no data: " + "; ".join(notes or ["no configuration to compare"])
    if stopped:  # its last quarter is not the trained agents' (exploration may not be over)
      notes.append(stopped)
    seeds = min((by_label[x]["seeds"] for x in labels), default=0)
    if seeds < MIN_SEEDS:
      notes.append(f"{seeds} seeds (< {MIN_SEEDS})")
    if any("untrained_seeds" not in by_label[x] for x in labels):
      notes.append("module training not recorded (agents.npz without diagnostics)")
    untrained = sum(int(by_label[x].get("untrained_seeds") or 0) for x in labels)
    if untrained:
      notes.append(f"{untrained} agents with an untrained module")
    top = max((success_of[x] for x in labels if math.isfinite(success_of[x])), default=math.nan)
    if not top >= MIN_SUCCESS:
      notes.append(f"best own-last-quarter success {top:.2f} (< {MIN_SUCCESS})")
    return "final" if not notes else "provisional: " + "; ".join(notes)

  # (1) SQL and the softDMPs beat DQN and DMP
  outcomes, involved = [], []
  hard = ("dqn", "dmp")  # the methods at infinite etas; the paper's soft ones should beat them
  for m in (m for m in METHODS if m not in hard):
    for base in hard:
      if m in best and base in best:
        involved += [best[m]["label"], best[base]["label"]]
        for metric in METRICS:
          outcomes.append(add(1, f"{m} best vs {base}", best[m], best[base], metric))
  verdict_row(1, "SQL, softDMP-one and softDMP-sep (best eta each) have shorter episodes and "
              "fewer collisions than DQN and DMP", outcomes, involved=set(involved),
              absent=[m for m in METHODS if m not in best])
  # (2) sep beats one at the same eta
  ones = {r["eta"]: r for r in rows if r["method"] == "softdmp_one"}
  per_eta, involved = [], []
  for r in rows:
    if r["method"] == "softdmp_sep" and r["eta"] in ones:
      involved += [r["label"], ones[r["eta"]]["label"]]
      both = [add(2, f"sep vs one at eta {r['eta']}", r, ones[r["eta"]], metric)
              for metric in METRICS]
      per_eta.append("better" if both == ["better"] * 2 else
                     "worse" if "worse" in both and "better" not in both else "tie")
  verdict_row(2, "softDMP-sep beats softDMP-one on both metrics at most etas "
              f"({per_eta.count('better')} of {len(per_eta)} etas better, "
              f"{per_eta.count('worse')} worse)", per_eta, need=len(per_eta) // 2 + 1,
              involved=set(involved),
              absent=[m for m in ("softdmp_one", "softdmp_sep") if m not in best])
  # (3) the best eta per method
  for m, paper in PAPER_BEST_ETA.items():
    if m not in best or maze not in paper:
      continue
    ours = best[m]
    theirs = next((r for r in rows if r["method"] == m and r["eta"] == paper[maze]), None)
    if theirs is None:
      continue
    etas_run = sum(r["method"] == m for r in rows)
    same = ours["label"] == theirs["label"]
    outcome = "supported" if same else add(3, f"{m}: our best vs the paper's eta", ours,
                                           theirs, "length")
    # the paper's eta is trivially the best of a sweep that ran no other
    verdict = ("no data" if etas_run < 2 else "supported" if same else
               "contradicted" if outcome == "better" else "inconclusive")
    out.append({"maze": maze, "claim": 3, "comparison": "VERDICT", "metric": "length",
                "a": ours["label"], "b": theirs["label"], "episodes": "", "difference": "",
                "ci95": "",
                "outcome": verdict,
                "evidence": (evidence({ours["label"], theirs["label"]}) if etas_run > 1 else
                             "no data: one eta of this method in the sweep"),
                "detail": f"{m}: best eta here {ours['eta']}, the paper's {paper[maze]}"
                          + (" (the only eta of this method in the sweep)" if etas_run < 2
                             else "")})
  # (4) SQL at eta 0 avoids collisions
  zero = next((r for r in rows if r["method"] == "sql" and r["eta"] == "0"), None)
  if zero is not None and "dqn" in best:
    vs_dqn = add(4, "sql eta=0 vs dqn", zero, best["dqn"], "collisions")
    others = [add(4, f"sql eta=0 vs sql eta={r['eta']}", zero, r, "collisions")
              for r in rows if r["method"] == "sql" and r is not zero]
    outcome = ("contradicted" if vs_dqn == "worse" or "worse" in others else
               "supported" if vs_dqn == "better" else "inconclusive")
    out.append({"maze": maze, "claim": 4, "comparison": "VERDICT", "metric": "collisions",
                "a": zero["label"], "b": "", "episodes": "", "difference": "", "ci95": "",
                "outcome": outcome,
                "evidence": evidence({zero["label"], best["dqn"]["label"]}),
                "detail": "SQL at eta = 0 collides less than DQN and no more than any other "
                          f"SQL eta (vs DQN: {vs_dqn}; vs other etas: "
                          f"{others.count('better')} better, {others.count('worse')} worse)"})
  for row in out:
    row.setdefault("evidence", "")
    row.setdefault("detail", "")
  return out
