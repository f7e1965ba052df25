"""Run one validated sweep config (softdmp_jax.config) and write its results folder."""
from __future__ import annotations

import datetime as dt
import pathlib
import time
from collections import defaultdict

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from softdmp_jax import report, results
from softdmp_jax.parallel import batch_mesh, pad_batch, sharded
from softdmp_jax.policies import learner_of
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
  rows, figures = report.qvi_report(cfg, mdp, out_dir, etas, res)
  if not all(r["converged"] for r in rows):
    log("  warning: some etas hit max_iters before tol; see summary.csv")
  log(f"  wrote {out_dir}/ (summary.csv, arrays.npz, {', '.join(figures)})")
  return {"figures": figures}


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
    groups[learner_of(run["method"])].append((i, run))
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

  report.tabular_report(cfg, mdp.name, out_dir, per_run)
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
