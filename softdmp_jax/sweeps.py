"""Run checked sweeps (softdmp_jax.spec.Spec, from config.load_spec), in three stages that
each run once.

- prepare: the specs checked together (several maze sweeps must fit one program), every
  input they name loaded and checked (the MDP, or the maze layouts) and the results folders
  named; a bad input fails here, with one message, before anything compiles.
- train: the learners, chunk by chunk (QVI in one call): `_run_qvi`,
  `_run_tabular_learning`, `deep.sweep.run_maze_learning`.
- report: summaries and figures (softdmp_jax.analysis.report) into each `ResultsFolder`, then the
  manifest once the run is complete. `redraw` is this stage alone, from a folder's files.

`execute(prepare(specs, "results"))` is what `softdmp sweep` runs; `run_sweep` and
`run_maze_sweeps` are the same for one sweep and for several. Each also takes a resolved
config dict (config.load_config), which `prepare` turns into its Spec at the boundary.
"""
from __future__ import annotations

import dataclasses
import datetime as dt
import json
import pathlib
import time
from collections import defaultdict

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from softdmp_jax import results
from softdmp_jax.analysis import report
from softdmp_jax.config import ConfigError, build_spec, joint_problem
from softdmp_jax.interrupts import sigterm_as_ctrl_c
from softdmp_jax.parallel import batch_mesh, pad_batch, sharded
from softdmp_jax.policies import learner_of
from softdmp_jax.random import sweep_seed_keys
from softdmp_jax.results import ResultsFolder
from softdmp_jax.spec import DEEP_KINDS, MDPSpec, Spec, completed
from softdmp_jax.tabular.learning import TabularHParams, make_train
from softdmp_jax.tabular.mdp import TabularMDP, chain, grid_maze, layout_grid_maze
from softdmp_jax.tabular.qvi import behaviour_outcomes, greedy_steps_to_goal, q_value_iteration


def build_mdp(mdp: MDPSpec) -> TabularMDP:
  """The MDP of a sweep's [mdp] (parsing the maze file: errors come before any
  compilation)."""
  if mdp.kind == "chain":
    return chain(mdp.n_states, mdp.edge_reward)
  if mdp.kind == "layout":
    return layout_grid_maze(mdp.maze, bump_reward=mdp.bump_reward, goal_reward=mdp.goal_reward)
  return grid_maze(mdp.maze, bump_reward=mdp.bump_reward, goal_reward=mdp.goal_reward)


def load_task(spec: Spec):
  """What a sweep names, loaded and checked: the MDP, the maze's MazeLayout, or an
  adapter's env (its suite imported, its name checked)."""
  if spec.kind == "env_learning":
    from softdmp_jax.envs.adapters.gymnax import GymnaxEnv

    try:
      return GymnaxEnv(spec.env)
    except (ImportError, ValueError) as err:
      raise ConfigError(f"{spec.name}: env: {err}") from None
  if spec.kind == "maze_learning":
    from softdmp_jax.envs.layout import check_reachable, load_layout

    layout = load_layout(spec.maze)
    check_reachable(layout, spec.env.goal_reach)
    return layout
  return build_mdp(spec.mdp)


@dataclasses.dataclass(frozen=True)
class Plan:
  """A checked sweep, ready to train: its specs (several only for maze sweeps run as one
  program), what each one names (TabularMDP or MazeLayout), each one's results folder, and
  the folder of the shared checkpoints (the sweep's own for one, results/A+B/ for a joint
  run)."""

  specs: list
  tasks: list
  folders: list
  work: ResultsFolder

  @property
  def kind(self) -> str:
    return self.specs[0].kind


def prepare(specs: list[Spec | dict], out_root: str | pathlib.Path = "results") -> Plan:
  """Stage one: check the sweeps together and load their inputs. A resolved config dict
  becomes its Spec here (config.build_spec). Raises ConfigError (sweeps that cannot run as
  one program), MazeFormatError, LayoutError or FileNotFoundError (an input they name),
  each with one message."""
  specs = [s if isinstance(s, Spec) else build_spec(s) for s in specs]
  if not specs:
    raise ConfigError("no sweep config given")
  if len(specs) > 1:
    problem = joint_problem(specs)
    if problem:
      raise ConfigError(f"these sweeps cannot run as one program: {problem}")
  if specs[0].kind == "maze_learning":
    from softdmp_jax.envs.maze_env import warp_problem

    robots = sum(len(s.runs) * s.seeds.count for s in specs) * specs[0].learner.robots
    problem = warp_problem(specs[0].env, len(specs), robots)
    if problem:
      raise ConfigError(problem)
  root = pathlib.Path(out_root)
  folders = [ResultsFolder(root / s.name) for s in specs]
  work = folders[0] if len(specs) == 1 else ResultsFolder(
      root / "+".join(s.name for s in specs))
  return Plan(specs, [load_task(s) for s in specs], folders, work)


def execute(plan: Plan, progress: bool = True, log=print, resume: bool = False
            ) -> list[pathlib.Path]:
  """Stages two and three: train and report. Returns the results folders.

  resume: a sweep that already finished with the same config is not run again; a maze
  sweep continues from its newest checkpoint (tabular sweeps take seconds and rerun), and
  one that finished with `learning.keep_checkpoint` continues to a larger n_steps.
  Interrupted (Ctrl-C, SIGTERM), it writes what it has (partial files, see deep.sweep)
  and raises KeyboardInterrupt."""
  paths = [f.path for f in plan.folders]
  if resume and all(f.finished_with(s.resolved) for f, s in zip(plan.folders, plan.specs)):
    log(f"{', '.join(map(str, paths))}: already finished with the same config; nothing to "
        "resume")
    return paths
  deep = plan.specs[0].deep
  if not deep and jax.process_index() != 0:
    log(f"process {jax.process_index()}: {plan.kind} sweeps run whole on process 0")
    return paths
  if resume and deep:  # before begin() rewrites the folders
    from softdmp_jax.checkpoint import SweepCheckpoints

    SweepCheckpoints(plan.work.checkpoints, {}).check_within(plan.specs[0].learner)
  started, t0 = dt.datetime.now(dt.timezone.utc), time.perf_counter()
  for f, s in zip(plan.folders, plan.specs):
    f.begin(s.resolved)
  with sigterm_as_ctrl_c():
    if deep:
      from softdmp_jax.deep.sweep import run_maze_learning

      agents, timing, interrupted = run_maze_learning(
          plan.specs, plan.tasks, plan.folders, plan.work, progress=progress, log=log,
          resume=resume)
      extras = None if agents is None else [  # reported even when interrupted
          _report_deep(s, task, f, a, timing, interrupted, log)
          for s, task, f, a in zip(plan.specs, plan.tasks, plan.folders, agents)]
    else:
      runner = {"qvi": _run_qvi, "tabular_learning": _run_tabular_learning}[plan.kind]
      extras = [runner(plan.specs[0], plan.tasks[0], plan.folders[0].path, progress, log)]
      interrupted = False
  if interrupted:
    raise KeyboardInterrupt
  if extras is None:  # another process of a multi-process run: process 0 finishes it
    return paths
  wall = time.perf_counter() - t0
  keep = deep and plan.specs[0].checkpoints.keep
  for f, extra in zip(plan.folders, extras):
    f.finish(started, wall, extra, keep_checkpoint=keep and f is plan.work)
  if plan.work not in plan.folders:  # a joint run's shared checkpoints and shards
    plan.work.clear_work(keep)
    if not keep:
      (plan.work / "config.json").unlink(missing_ok=True)
      if plan.work.path.is_dir() and not any(plan.work.path.iterdir()):
        plan.work.path.rmdir()
  return paths


def _report_deep(spec: Spec, task, folder: ResultsFolder, agents: dict, timing: dict,
                 interrupted: bool, log) -> dict:
  """A deep sweep's agents.npz (agents.partial.npz if interrupted), summary, claims and
  figures; returns its manifest's extra."""
  agents_name, params_name = (f"{f}{folder.stem(interrupted)}.npz" for f in ("agents", "params"))
  agents, params = results.split_params(agents)
  results.save_npz(folder / agents_name, **agents)
  results.save_npz(folder / params_name, **params)
  best, figures = report.draw_report(spec, task.name, folder.path, agents,
                                     timing["steps_done"], interrupted, log)
  log(f"  wrote {folder.path}/ (summary.csv, "
      f"{', '.join([agents_name, params_name, *figures])})")
  extra = {"agent_steps": timing["agents"] * timing["steps_done"], "timing": timing,
           "interrupted": interrupted, "best": {r["method"]: r["label"] for r in best},
           "figures": figures}
  if interrupted:
    folder.save_partial_manifest(extra)
    log(f"  resume with: softdmp sweep ... --resume (newest checkpoint: chunk "
        f"{timing['newest_checkpoint']})")
  return extra


def run_sweep(spec: Spec | dict, out_root: str | pathlib.Path = "results",
              progress: bool = True, log=print, resume: bool = False) -> pathlib.Path:
  """Run one sweep; returns its results folder results/NAME/ (`execute`)."""
  return execute(prepare([spec], out_root), progress, log, resume)[0]


def run_maze_sweeps(specs: list[Spec | dict], out_root: str | pathlib.Path = "results",
                    progress: bool = True, log=print, resume: bool = False) -> list[pathlib.Path]:
  """Run one maze-learning sweep, or several as one batch of agents (each robot in its own
  sweep's maze; every sweep gets the folder it would get alone). Returns the folders."""
  return execute(prepare(specs, out_root), progress, log, resume)


# ---------------------------------------------------------------- QVI (Figs 1, 2, 5)

def _run_qvi(spec: Spec, mdp, out_dir, progress, log):
  c = spec.qvi
  etas = np.asarray(c.eta, np.float32)
  solve = sharded(lambda e: q_value_iteration(mdp, e, c.gamma, c.tol, c.max_iters))
  log(f"QVI on {mdp.name}: {len(etas)} etas, gamma={c.gamma}, "
      f"{len(jax.devices())} device(s)")
  t = time.perf_counter()
  res = jax.device_get(solve(jnp.asarray(etas)))
  log(f"  solved in {time.perf_counter() - t:.2f} s (including compilation)")
  steps = None
  if mdp.next_state is not None and bool(np.asarray(mdp.absorbing).any()):
    # what acting greedily on each fixed point does from the start (the `greedy` reading)
    greedy = jax.jit(jax.vmap(lambda q: greedy_steps_to_goal(mdp, q, mdp.num_states)))
    steps = np.asarray(greedy(jnp.asarray(res.q)))
  rows, figures = report.qvi_report(spec, mdp, out_dir, etas, res, steps)
  if not all(r["converged"] for r in rows):
    log("  warning: some etas hit max_iters before tol; see summary.csv")
  written = ["summary.csv", "arrays.npz", *figures]
  if c.maxpain:
    eta_sql = etas[etas >= 0]  # SQL acts from exp(|eta| Q): a negative eta repeats its twin
    eta_plus, eta_minus = np.asarray(c.maxpain, np.float32).T
    outcomes = jax.device_get(jax.jit(lambda: behaviour_outcomes(
        mdp, eta_sql, eta_plus, eta_minus, c.gamma, c.gamma_minus, c.horizon, c.epsilon,
        c.tol, c.max_iters))())
    rows = report.qvi_behaviour_report(mdp, out_dir, eta_sql, c.maxpain, outcomes)
    log(f"  behaviour policies over {c.horizon} steps from the start (epsilon {c.epsilon}): "
        f"{len(rows)} rows in behaviour.csv")
    if not all(r["converged"] for r in rows):
      log("  warning: some fixed points hit max_iters before tol; see behaviour.csv")
    written[2:2] = ["behaviour.csv", *(["behaviour.png"] if mdp.cells else [])]
  log(f"  wrote {out_dir}/ ({', '.join(written)})")
  return {"figures": figures}


# ---------------------------------------------------------- tabular learning (Fig 3)

def _hparams(method, runs, seeds, defaults):
  """Stack the group's (run x seed) hyperparameters into one batch. Each value comes from the
  first of `keys` a run sets, else `default`."""
  def rep(*keys, default=None):
    first = lambda r: next((getattr(r, k) for k in keys if getattr(r, k) is not None), default)
    return np.repeat([first(r) for r in runs], seeds).astype(np.float32)

  d = defaults
  alpha = rep("alpha", default=d.alpha)
  gamma = rep("gamma", default=d.gamma)
  eps = rep("epsilon", default=d.epsilon)
  if method == "sql":
    return TabularHParams.sql(rep("eta"), alpha, gamma, eps)
  return TabularHParams.maxpain(
      rep("eta_plus"), rep("eta_minus"), alpha, rep("alpha_minus", "alpha", default=d.alpha),
      gamma, rep("gamma_minus", "gamma", default=d.gamma), eps)


def _run_tabular_learning(spec: Spec, mdp, out_dir, progress, log):
  seeds = spec.seeds.count
  groups = defaultdict(list)
  for i, run in enumerate(spec.runs):
    groups[learner_of(run.method)].append((i, run))
  n_dev = batch_mesh().size
  n_steps = next(iter(spec.learner.values())).n_steps
  log(f"tabular learning on {mdp.name}: {len(spec.runs)} configurations x {seeds} seeds, "
      f"{n_steps} steps each, {len(groups)} compiled program(s), {n_dev} device(s)")
  # Seed j uses the same key in every configuration (common random numbers).
  seed_keys = sweep_seed_keys(spec.seeds)
  per_run = {}
  steps_done, t_learn = 0, 0.0
  for method, members in groups.items():
    runs = [r for _, r in members]
    tcfg = spec.learner[method]
    trainer = make_train(mdp, tcfg)
    hp = _hparams(method, runs, seeds, spec.defaults)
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

  report.tabular_report(spec, mdp.name, out_dir, per_run)
  log(f"  wrote {out_dir}/ (summary.csv, arrays.npz, learning_curves.png, groups/)")
  return {"agent_steps": steps_done, "learning_wall_s": round(t_learn, 3),
          "figures": ["learning_curves.png"]}


def _save_group(path, state, n, runs, seeds):
  """Write one compiled group's results; returns its episode records on the host."""
  rec = jax.device_get(state.records)
  cut = lambda x: np.asarray(x)[:n]
  results.save_npz(path, labels=np.asarray([r.label for r in runs]), seeds=seeds,
                   steps=cut(state.steps), q=cut(state.q), length=cut(rec.length),
                   ret=cut(rec.ret), success=cut(rec.success), count=cut(rec.count))
  return rec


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
  if not isinstance(cfg, dict) or cfg.get("experiment", {}).get("kind") not in DEEP_KINDS:
    raise ValueError(f"{cfg_path}: not a deep learning sweep's config ({', '.join(DEEP_KINDS)})")
  with np.load(agents_path) as f:
    agents = {k: f[k] for k in f.files}
  try:
    spec = build_spec(completed(cfg), str(cfg_path))
    if smooth is not None:
      spec = dataclasses.replace(spec, smooth=smooth)
    _, figures = report.draw_report(spec, report.task_name(spec), out_dir, agents, steps_done,
                                    interrupted, log)
  except KeyError as err:  # files of another version, or edited by hand
    raise ValueError(f"{out_dir}: config.json or {agents_path.name} lacks {err}") from None
  log(f"  redrew {out_dir}/ (summary.csv{', ' + ', '.join(figures) if figures else ''}) "
      f"from {agents_path.name}")
  return ["summary.csv", *figures]
