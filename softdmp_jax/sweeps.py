"""Run one validated sweep config (softdmp_jax.config) and write its results folder."""
from __future__ import annotations

import datetime as dt
import math
import pathlib
import time
from collections import defaultdict

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from softdmp_jax import plots, results
from softdmp_jax.parallel import batch_mesh, pad_batch, sharded
from softdmp_jax.config import tabular_config
from softdmp_jax.tabular.learning import TabularHParams, make_train
from softdmp_jax.tabular.mdp import TabularMDP, chain, grid_maze
from softdmp_jax.tabular.qvi import q_value_iteration


def build_mdp(cfg: dict) -> TabularMDP:
  """The MDP of a config's [mdp] section (parsing the maze file: errors come before any
  compilation)."""
  if cfg["kind"] == "chain":
    return chain(cfg["n_states"], cfg["edge_reward"])
  return grid_maze(cfg["maze"], bump_reward=cfg["bump_reward"], goal_reward=cfg["goal_reward"])


def check_inputs(cfg: dict):
  """Load what a config names (the MDP, or the maze layout) so that a bad file fails with
  its own message before anything compiles. Returns the MDP or the MazeLayout."""
  if cfg["experiment"]["kind"] == "maze_learning":
    from softdmp_jax.envs.layout import load_layout

    return load_layout(cfg["env"]["maze"])
  return build_mdp(cfg["mdp"])


def run_sweep(cfg: dict, out_root: str | pathlib.Path = "results", progress: bool = True,
              log=print, resume: bool = False) -> pathlib.Path:
  """Run a resolved config; returns the results folder results/NAME/.

  resume: a sweep that already finished with this config is not run again; a maze-learning
  sweep continues from its newest checkpoint (tabular sweeps take seconds and rerun)."""
  if cfg["experiment"]["kind"] == "maze_learning":
    return run_maze_sweeps([cfg], out_root, progress, log, resume)[0]
  out_dir = pathlib.Path(out_root) / cfg["experiment"]["name"]
  task = check_inputs(cfg)
  if resume and (out_dir / "manifest.json").is_file() and results.same_config(
      out_dir / "config.json", cfg):
    log(f"{out_dir}: already finished with this config; nothing to resume")
    return out_dir
  kind = cfg["experiment"]["kind"]
  if jax.process_index() != 0:
    log(f"process {jax.process_index()}: {kind} sweeps run whole on process 0")
    return out_dir
  started = dt.datetime.now(dt.timezone.utc)
  t0 = time.perf_counter()
  results.save_json(out_dir / "config.json", cfg)
  (out_dir / "manifest.json").unlink(missing_ok=True)  # present only once this run finishes
  runner = {"qvi": _run_qvi, "tabular_learning": _run_tabular_learning}[kind]
  extra = runner(cfg, task, out_dir, progress, log)
  results.save_json(out_dir / "manifest.json",
                    results.manifest(started, time.perf_counter() - t0, extra))
  return out_dir


def run_maze_sweeps(cfgs: list[dict], out_root: str | pathlib.Path = "results",
                    progress: bool = True, log=print, resume: bool = False) -> list[pathlib.Path]:
  """Run one maze-learning config, or several as one batch of agents (`deep.sweep.
  joint_problem` says which may), each robot in its own config's maze; every config gets the
  results folder, summary, figures and manifest it would get alone. A joint run's shared
  checkpoints live in results/NAME1+NAME2+.../ until it completes. Returns the folders."""
  from softdmp_jax.deep.sweep import joint_problem, run_maze_learning

  problem = joint_problem(cfgs) if len(cfgs) > 1 else None
  if problem:
    raise ValueError(f"these sweeps cannot run as one program: {problem}")
  root = pathlib.Path(out_root)
  out_dirs = [root / c["experiment"]["name"] for c in cfgs]
  layouts = [check_inputs(c) for c in cfgs]
  if resume and all((d / "manifest.json").is_file() and results.same_config(d / "config.json", c)
                    for d, c in zip(out_dirs, cfgs)):
    log(f"{', '.join(map(str, out_dirs))}: already finished with the same config; nothing to "
        f"resume")
    return out_dirs
  work_dir = (out_dirs[0] if len(cfgs) == 1 else
              root / "+".join(c["experiment"]["name"] for c in cfgs))
  started = dt.datetime.now(dt.timezone.utc)
  t0 = time.perf_counter()
  for d, c in zip(out_dirs, cfgs):
    results.save_json(d / "config.json", c)
    (d / "manifest.json").unlink(missing_ok=True)  # present only once this run finishes
  extras = run_maze_learning(cfgs, layouts, out_dirs, work_dir, progress, log, resume=resume)
  if extras is not None:  # process 0 writes the manifests
    wall = time.perf_counter() - t0
    for d, extra in zip(out_dirs, extras):
      results.save_json(d / "manifest.json", results.manifest(started, wall, extra))
  return out_dirs


# ---------------------------------------------------------------- QVI (Figs 1, 2, 5)

def _run_qvi(cfg, mdp, out_dir, progress, log):
  c = cfg["qvi"]
  etas = np.asarray(c["eta"], np.float32)
  solve = sharded(lambda e: q_value_iteration(mdp, e, c["gamma"], c["tol"], c["max_iters"]))
  log(f"QVI on {mdp.name}: {len(etas)} etas, gamma={c['gamma']}, "
      f"{len(jax.devices())} device(s)")
  t = time.perf_counter()
  res = jax.device_get(solve(jnp.asarray(etas)))
  log(f"  solved in {time.perf_counter() - t:.2f} s (including compilation)")
  results.save_npz(out_dir / "arrays.npz", eta=etas, q=res.q, v=res.v,
                   iterations=res.iterations, residual=res.residual,
                   cells=np.asarray(mdp.cells), absorbing=np.asarray(mdp.absorbing))
  start = int(mdp.start)
  rows = [{"eta": plots.eta_label(float(e)), "gamma": c["gamma"], "iterations": int(res.iterations[i]),
           "residual": float(res.residual[i]), "converged": bool(res.residual[i] <= c["tol"]),
           "v_min": float(res.v[i].min()), "v_mean": float(res.v[i].mean()),
           "v_max": float(res.v[i].max()), "v_start": float(res.v[i][start])}
          for i, e in enumerate(etas)]
  results.save_csv(out_dir / "summary.csv", rows)
  if not all(r["converged"] for r in rows):
    log("  warning: some etas hit max_iters before tol; see summary.csv")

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
  log(f"  wrote {out_dir}/ (summary.csv, arrays.npz, {', '.join(f for f, _ in figures)})")
  return {"figures": [f for f, _ in figures]}


# ---------------------------------------------------------- tabular learning (Fig 3)

def _hparams(method, runs, seeds, learning):
  """Stack the group's (run x seed) hyperparameters into one batch. Each value comes from the
  first of `keys` a run sets, else `default`."""
  def rep(*keys, default=None):
    first = lambda r: next((r[k] for k in keys if r.get(k) is not None), default)
    return np.repeat([first(r) for r in runs], seeds).astype(np.float32)

  alpha = rep("alpha", default=learning["alpha"])
  gamma = rep("gamma", default=learning["gamma"])
  eps = np.full(len(runs) * seeds, learning["epsilon"], np.float32)
  if method == "sql":
    return TabularHParams.sql(rep("eta"), alpha, gamma, eps)
  return TabularHParams.maxpain(
      rep("eta_plus"), rep("eta_minus"), alpha,
      rep("alpha_minus", "alpha", default=learning["alpha"]), gamma,
      rep("gamma_minus", "gamma", default=learning["gamma"]), eps)


def _run_tabular_learning(cfg, mdp, out_dir, progress, log):
  learning = cfg["learning"]
  seeds = learning["seeds"]
  groups = defaultdict(list)
  for i, run in enumerate(cfg["run"]):
    groups[run["program"]].append((i, run))
  n_dev = batch_mesh().size
  log(f"tabular learning on {mdp.name}: {len(cfg['run'])} configurations x {seeds} seeds, "
      f"{learning['n_steps']} steps each, {len(groups)} compiled program(s), {n_dev} device(s)")
  # Seed j uses the same key in every configuration (common random numbers).
  seed_keys = jax.vmap(lambda j: jax.random.fold_in(jax.random.key(learning["seed"]), j))(
      jnp.arange(seeds))
  per_run = {}
  steps_done, t_learn = 0, 0.0
  for method, members in groups.items():
    runs = [r for _, r in members]
    tcfg = tabular_config(learning, method)
    trainer = make_train(mdp, tcfg)
    hp = _hparams(method, runs, seeds, learning)
    keys = jnp.tile(seed_keys, len(runs))
    (hp, keys), n = pad_batch((hp, keys), n_dev)
    init = sharded(trainer.init)
    chunk = sharded(lambda st, h: trainer.run(st, h, 1))
    state = init(keys, hp)
    t = time.perf_counter()
    bar = tqdm(range(tcfg.num_chunks), desc=f"{method} ({n} agents)", unit="chunk",
               disable=not progress, leave=True)
    try:
      for _ in bar:
        state = chunk(state, hp)
        jax.block_until_ready(state.q)
    except KeyboardInterrupt:
      _save_group(out_dir / "groups" / f"{method}.partial.npz", state, n, runs, seeds)
      log(f"\ninterrupted: finished groups and this group's progress so far are in {out_dir}/groups/")
      raise
    dt_group = time.perf_counter() - t
    t_learn += dt_group
    steps_done += n * tcfg.num_chunks * tcfg.chunk_steps
    rec = _save_group(out_dir / "groups" / f"{method}.npz", state, n, runs, seeds)
    for k, (i, run) in enumerate(members):
      sl = slice(k * seeds, (k + 1) * seeds)
      per_run[i] = {"length": rec.length[sl], "ret": rec.ret[sl], "success": rec.success[sl],
                    "count": rec.count[sl]}
    log(f"  {method}: {n} agents in {dt_group:.1f} s "
        f"({n * tcfg.n_steps / dt_group / 1e6:.2f} M agent-steps/s incl. compilation)")

  rows, curves = [], {}
  cap = learning["max_episodes"]
  for i, run in enumerate(cfg["run"]):
    d = per_run[i]
    n_ep = np.minimum(d["count"], cap)
    common = int(n_ep.min())
    lengths, rets, succ = d["length"][:, :common], d["ret"][:, :common], d["success"][:, :common]
    curves[run["label"]] = {"step length": lengths, "reward": rets}
    tail = slice(common - max(1, common // 4), common)
    etas = (plots.eta_label(run["eta"]) if run["program"] == "sql" else
            f"({plots.eta_label(run['eta_plus'])}, {plots.eta_label(run['eta_minus'])})")
    rows.append({
        "label": run["label"], "method": run["method"], "eta": etas, "seeds": seeds,
        "episodes_mean": float(d["count"].mean()), "episodes_plotted": common,
        "step_length_mean": float(lengths.mean()) if common else math.nan,
        "reward_mean": float(rets.mean()) if common else math.nan,
        "success_rate": float(succ.mean()) if common else math.nan,
        "step_length_last_quarter": float(lengths[:, tail].mean()) if common else math.nan,
        "reward_last_quarter": float(rets[:, tail].mean()) if common else math.nan,
        "reward_last_quarter_seed_std": float(rets[:, tail].mean(1).std()) if common else math.nan,
    })
  results.save_csv(out_dir / "summary.csv", rows)
  results.save_npz(out_dir / "arrays.npz", **{
      f"run{i}_{k}": v for i, d in per_run.items() for k, v in d.items()})
  fig = plots.learning_curves(curves, learning["smooth"],
                              f"{mdp.name}: tabular learning, {seeds} seeds "
                              f"(moving average {learning['smooth']}, band ±1 std)")
  results.save_figure(out_dir / "learning_curves.png", fig)
  plots.plt.close(fig)
  log(f"  wrote {out_dir}/ (summary.csv, arrays.npz, learning_curves.png, groups/)")
  return {"agent_steps": steps_done, "learning_wall_s": round(t_learn, 3),
          "figures": ["learning_curves.png"]}


def _save_group(path, state, n, runs, seeds):
  """Write one compiled group's results; returns its episode records on the host."""
  rec = jax.device_get(state.records)
  cut = lambda x: np.asarray(x)[:n]
  results.save_npz(path, labels=np.asarray([r["label"] for r in runs]), seeds=seeds,
                   steps=cut(state.steps), q=cut(state.q), length=cut(rec.length),
                   ret=cut(rec.ret), success=cut(rec.success), count=cut(rec.count))
  return rec
