"""Reports of the sweeps: summary tables, claims and figures, for the tabular learners
(Fig 3) and the deep agents (Fig 7) alike.

Training writes its records (`arrays.npz`, `agents.npz`: `results.AGENT_FIELDS`); everything
here reads them, with the sweep's typed `Spec`, and writes `summary.csv`, `seeds.csv`,
`claims.csv` and the figures, so a finished or interrupted run can be redrawn without training
(`sweeps.redraw`, `softdmp redraw`).
"""
from __future__ import annotations

import math

import numpy as np

from softdmp_jax import plots, results
from softdmp_jax.analysis.claims import claims
from softdmp_jax.analysis.summaries import (MIN_SUCCESS, best_per_method, eta_text,
                                            own_last_quarter, past_record_warning,
                                            per_seed_rows, plotted_episodes, split_runs,
                                            summarize)
from softdmp_jax.envs.layout import load_layout
from softdmp_jax.results import DIAG_FIELDS, EPISODE_FIELDS
from softdmp_jax.spec import Spec


def task_name(spec: Spec) -> str:
  """What a deep sweep trained on, as its report names it: the maze layout's name, or the
  adapter's env name."""
  if spec.kind == "env_learning":
    return spec.env.name
  return load_layout(spec.maze).name


def draw_report(spec: Spec, task: str, out_dir, agents, steps_done, interrupted,
                log=print) -> tuple[list, list]:
  """summary.csv, claims.csv (the paper's claims: `claims`) and the figures of one deep sweep on
  `task` (`task_name`); returns (best rows, names of the files besides summary.csv). `log`
  gets a warning where some agent finished more episodes than the record keeps
  (`past_record_warning`)."""
  seeds = spec.seeds.count
  # files written before the diagnostics lack them: their summary keeps its old columns
  fields = [k for k in EPISODE_FIELDS + DIAG_FIELDS + ("replay_added",) if k in agents]
  per_run = split_runs({k: agents[k] for k in fields}, seeds, range(len(spec.runs)))
  if warning := past_record_warning(spec, per_run):
    log(f"  warning: {warning}")
  rows, curves = summarize(spec, per_run)
  results.save_csv(out_dir / "summary.csv", rows)
  seed_rows = per_seed_rows(spec, per_run)
  results.save_csv(out_dir / "seeds.csv", seed_rows)
  stopped = f"at step {steps_done} of {spec.learner.n_steps}" if interrupted else ""
  verdicts = claims(spec, per_run, rows, task, stopped=stopped and f"interrupted {stopped}")
  if verdicts:
    results.save_csv(out_dir / "claims.csv", verdicts)
  best = best_per_method(rows)
  name = spec.name
  status = f"INTERRUPTED {stopped}; " if stopped else ""
  # a shipped sweep is named after its maze; a user's may train another name on it
  where = name if name == task else f"{name} ({task})"
  robots = spec.learner.robots
  per_agent = f"{robots} robots per agent, " if robots > 1 else ""
  title = (f"{status}{per_agent}{seeds} seeds (mean, band ±1 std; moving average "
           f"{spec.smooth})")
  figures = []
  if best:
    fig = plots.learning_curves({plots.method_label(r): curves[r["label"]] for r in best},
                                spec.smooth, f"{where}: best eta per method, {title}")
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
      fig = success_figure(spec, per_run, best, f"{where}: {status}goal reached per seed "
                           f"(dashed: the {MIN_SUCCESS:.0%} criterion)")
      results.save_figure(out_dir / "success.png", fig)
      plots.plt.close(fig)
      figures.append("success.png")
  if any(r.get("acting_plus_frac") not in (None, "") for r in seed_rows):
    fig = plots.mechanism(seed_rows, f"{where}: {status}what the MaxPain agents acted on, "
                          "each seed a point")
    results.save_figure(out_dir / "mechanism.png", fig)
    plots.plt.close(fig)
    figures.append("mechanism.png")
  return best, ["seeds.csv", *figures] + (["claims.csv"] if verdicts else [])


def success_figure(spec: Spec, per_run, best, title: str):
  """plots.success_curves of the best configuration per method: every seed's own episodes,
  its last-quarter success in the legend (`own_last_quarter`, as seeds.csv has it)."""
  cap, index = spec.learner.max_episodes, {label: i for i, label in enumerate(spec.labels)}
  panels, finals = {}, {}
  for r in best:
    d = per_run[index[r["label"]]]
    label = plots.method_label(r)
    panels[label] = [d["success"][j, :min(c, cap)].astype(float)
                     for j, c in enumerate(d["count"])]
    finals[label] = own_last_quarter(d["success"], d["count"], cap).tolist()
  episodes = min((len(s) for p in panels.values() for s in p), default=0)
  window = max(spec.smooth, episodes // 20, 1)
  return plots.success_curves(panels, finals, window, MIN_SUCCESS, title, spec.seeds.first)


def tabular_report(spec: Spec, name: str, out_dir, per_run: dict) -> None:
  """summary.csv, arrays.npz and learning_curves.png of a tabular learning sweep (Fig 3).
  per_run: {run index: {"length", "ret", "success", "count"}, each [seeds, ...]}."""
  seeds = spec.seeds.count
  # every method's TabularConfig is built from the one [learning] section: one record length
  cap = next(iter(spec.learner.values())).max_episodes
  rows, curves = [], {}
  for i, run in enumerate(spec.runs):
    d = per_run[i]
    common, tail = plotted_episodes(d["count"], cap)
    lengths, rets, succ = d["length"][:, :common], d["ret"][:, :common], d["success"][:, :common]
    curves[run.label] = {"step length": lengths, "reward": rets}
    nan = math.nan
    rows.append({
        "label": run.label, "method": run.method, "eta": eta_text(run), "seeds": seeds,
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
  fig = plots.learning_curves(curves, spec.smooth,
                              f"{name}: tabular learning, {seeds} seeds "
                              f"(moving average {spec.smooth}, band ±1 std)")
  results.save_figure(out_dir / "learning_curves.png", fig)
  plots.plt.close(fig)


def qvi_report(spec: Spec, mdp, out_dir, etas: np.ndarray, res, greedy_steps=None
               ) -> tuple[list[dict], list[str]]:
  """arrays.npz, summary.csv and the figures of a QVI sweep (Figs 1, 2, 5): the chain's
  values per eta, or the grid's values and two-end policies at the extreme etas.
  greedy_steps: per eta, the steps the greedy policy on Q*_eta takes from the start to the
  goal (-1: never; tabular.qvi.greedy_steps_to_goal), a summary column where given. Returns
  (summary rows, figure names)."""
  c = spec.qvi
  results.save_npz(out_dir / "arrays.npz", eta=etas, q=res.q, v=res.v,
                   iterations=res.iterations, residual=res.residual,
                   cells=np.asarray(mdp.cells), absorbing=np.asarray(mdp.absorbing))
  start = int(mdp.start)
  rows = [{"eta": plots.eta_label(float(e)), "gamma": c.gamma,
           "iterations": int(res.iterations[i]),
           "residual": float(res.residual[i]), "converged": bool(res.residual[i] <= c.tol),
           "v_min": float(res.v[i].min()), "v_mean": float(res.v[i].mean()),
           "v_max": float(res.v[i].max()), "v_start": float(res.v[i][start]),
           **({} if greedy_steps is None else {"greedy_steps_to_goal": int(greedy_steps[i])})}
          for i, e in enumerate(etas)]
  results.save_csv(out_dir / "summary.csv", rows)
  figures = []
  if spec.mdp.kind == "chain":
    fig = plots.chain_values(etas, res.v, f"{mdp.name}: V* of soft QVI (gamma={c.gamma})")
    figures.append(("chain_values.png", fig))
  else:
    lo, hi = int(np.argmin(etas)), int(np.argmax(etas))
    name = lambda i: "max" if etas[i] == np.inf else "min" if etas[i] == -np.inf else (
        f"eta={plots.eta_label(float(etas[i]))}")
    fig = plots.grid_values(mdp, {f'"{name(hi)}" operator': res.v[hi],
                                  f'"{name(lo)}" operator': res.v[lo]},
                            f"{mdp.name}: V* (gamma={c.gamma})")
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


def qvi_behaviour_report(mdp, out_dir, eta_sql, pairs, outcomes) -> list[dict]:
  """behaviour.csv of a QVI sweep with MaxPain pairs: per method, eta and reading, what its
  behaviour policy at the exact fixed points does from the start (tabular.qvi.
  behaviour_outcomes): the probability of the goal within the horizon, the expected steps and
  bumps, and for MaxPain the share of steps acting from pi+. On a grid, behaviour.png maps
  each pair's w and its greedy walk's visits. Returns the rows."""
  readings = ("soft", "greedy")
  rows = []
  for method, etas in (("sql", [plots.eta_label(float(e)) for e in eta_sql]),
                       ("maxpain", [f"({plots.eta_label(p)}, {plots.eta_label(m)})"
                                    for p, m in pairs])):
    o = outcomes[method]
    for i, eta in enumerate(etas):
      for j, reading in enumerate(readings):
        rows.append({"method": method, "eta": eta, "reading": reading,
                     "reach": float(o["reach"][i, j]), "steps": float(o["steps"][i, j]),
                     "bumps": float(o["bumps"][i, j]),
                     "from_plus": float(o["from_plus"][i, j]) if "from_plus" in o else "",
                     "converged": bool(o["converged"][i])})
  results.save_csv(out_dir / "behaviour.csv", rows)
  if mdp.cells:
    o, greedy = outcomes["maxpain"], readings.index("greedy")
    panels = {f"({plots.eta_label(p)}, {plots.eta_label(m)}): pi+ on {o['from_plus'][i, greedy]:.2f} "
              f"of steps, goal {o['reach'][i, greedy]:.2f}": (o["w"][i], o["visits"][i, greedy])
              for i, (p, m) in enumerate(pairs)}
    fig = plots.grid_weights(mdp, panels, f"{mdp.name}: where MaxPain acts from pi+ (light) "
                             "and where its greedy walk goes (dots)")
    results.save_figure(out_dir / "behaviour.png", fig)
    plots.plt.close(fig)
  return rows
