"""Run a `maze_learning` sweep (paper Fig 7): every configuration x seed on one maze.

The whole grid (all methods, etas and seeds) is one batch of agents in one compiled program
(`deep.agent`), run in chunks with a progress bar. Several sweeps that differ only in their
maze and per-agent hyperparameters (the three Fig 7 mazes) can run as one batch too, each
robot in its own maze (`run_maze_learning` with several configs, `softdmp sweep umaze tmaze
three_room`): a GPU stepping a few hundred robots is bound by kernel launches, so the joint
batch costs little more than one maze's, and each sweep still gets its own results folder.
When it finishes, or is interrupted (Ctrl-C, or SIGTERM from a batch scheduler or `timeout`;
the running chunk finishes first), every agent's episodes so far go to
agents.npz (agents.partial.npz if interrupted) and the summary and figures are drawn from
them (softdmp_jax.analysis.report, called by sweeps.execute), so an interrupted run still shows
what it learned.

The stages (softdmp_jax.sweeps): the plan has checked the configs and loaded the layouts;
`build_grid` lays the agents out in one batch, `_train` trains them (or this process's
share), `_report` writes each config's folder.
"""
from __future__ import annotations

import dataclasses
import json
import time
from concurrent.futures import ThreadPoolExecutor

import flax
import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from softdmp_jax import distributed, results
from softdmp_jax.checkpoint import CheckpointError, SweepCheckpoints
from softdmp_jax.deep import replay as rb
from softdmp_jax.deep.agent import (NO_TAIL, DeepHParams, hparams_for, make_train,
                                   needs_separate_buffers, stack_hparams)
from softdmp_jax.envs.base import Env
from softdmp_jax.envs.maze_env import make_env
from softdmp_jax.interrupts import StopAfterChunk
from softdmp_jax.parallel import (batch_mesh, check_fits, compile_sharded,
                                  cuda_libraries_out_of_memory, lower_as_a_fresh_process,
                                  pad_batch, sharded, state_bytes)
from softdmp_jax.policies import is_maxpain
from softdmp_jax.random import sweep_seed_keys
from softdmp_jax.results import DIAG_FIELDS, EPISODE_FIELDS, PARAMS_PREFIX
from softdmp_jax.results import ResultsFolder
from softdmp_jax.spec import AgentDefaults, Run, Spec

def build_env(spec: Spec, mazes=None):
  """The env of a maze sweep (its MazeOptions carry the transition's final observation);
  `mazes` (names, or the MazeLayouts a plan has loaded) makes one env of them instead of
  the spec's maze. An adapter's env that the plan has built (an env_learning sweep) is used
  as it is."""
  if mazes is not None and len(mazes) == 1 and isinstance(mazes[0], Env):
    return mazes[0]
  return make_env(spec.maze if mazes is None else mazes, options=spec.env)


def grid_hparams(runs: tuple[Run, ...], seeds: int, defaults: AgentDefaults,
                 maze: int = 0, tail_start: int = NO_TAIL) -> DeepHParams:
  """The (run x seed) hyperparameters of a sweep; a run's own value wins over [learning]'s
  (`defaults`). maze: the sweep's index in an env of several mazes; tail_start: where the
  last-quarter counters begin (DeepConfig.tail_start; NO_TAIL: never)."""
  def pick(run, key, default):
    return np.full(seeds, run.get(key, default), np.float32)

  etas = lambda run, *keys: {k: pick(run, k, None) for k in keys}
  d = defaults
  hps = []
  for run in runs:  # the config has filled in dqn's and dmp's fixed etas
    hps.append(hparams_for(
        run.method, **(etas(run, "eta_plus", "eta_minus") if is_maxpain(run.method)
                       else etas(run, "eta")),
        alpha=pick(run, "alpha", d.alpha), alpha_minus=pick(run, "alpha_minus", d.alpha_minus),
        gamma=pick(run, "gamma", d.gamma), gamma_plus=pick(run, "gamma", d.gamma_plus),
        gamma_minus=pick(run, "gamma_minus", d.gamma_minus),
        epsilon=pick(run, "epsilon", d.epsilon), maze=maze,
        behaviour=run.get("behaviour", d.behaviour), tau0=d.tau0, tau_k=d.tau_k,
        tail_start=tail_start))
  return stack_hparams(hps)


def _per_buffer(added):
  """Transitions written per buffer, [N, 2] (shared or positive, negative) whether or not the
  batch had the negative buffers (a batch without softDMP-sep agents writes none there)."""
  return np.pad(added, ((0, 0), (0, 2 - added.shape[1])))


def _agent_arrays(state, n, labels) -> dict:
  """Every agent's record as numpy arrays (the first n agents; the rest is padding), and its
  final parameters (results.PARAMS_PREFIX)."""
  get = lambda x: np.asarray(jax.device_get(x))[:n]
  ep = state.episodes
  params = flax.traverse_util.flatten_dict(flax.core.unfreeze(state.params), sep="/")
  return {"labels": np.asarray(labels), "steps": get(state.t), "loss": get(state.loss),
          "replay_added": _per_buffer(get(state.replay.added)),
          **{k: get(getattr(ep, k)) for k in EPISODE_FIELDS},
          **{k: get(getattr(state.diag, k)) for k in DIAG_FIELDS},
          **{PARAMS_PREFIX + k: get(v) for k, v in params.items()}}


@dataclasses.dataclass(frozen=True)
class Grid:
  """Every agent of one or several maze sweeps, laid out as one batch for one program.

  specs: the sweeps (a joint run has several; they share [env] but the maze, and the
  program's [learning] keys: config.joint_problem); env: one env of their mazes; hp, keys,
  labels: per agent, config after config, (run x seed) within one; parts: each config's
  slice of the batch; identity: what the checkpoints are checked against."""

  specs: list
  env: object
  hp: DeepHParams
  keys: jax.Array
  labels: np.ndarray
  parts: list

  @property
  def spec(self) -> Spec:
    """The first sweep's spec: its learner and checkpoints are every sweep's."""
    return self.specs[0]

  @property
  def identity(self) -> dict:
    return identity_of(self.specs)

  @property
  def name(self) -> str:
    return "+".join(s.name for s in self.specs)


def identity_of(specs: list[Spec]) -> dict:
  """What a grid's checkpoints are checked against: its resolved config, or a joint run's."""
  cfgs = [s.resolved for s in specs]
  return {"joint": cfgs} if len(cfgs) > 1 else cfgs[0]


def grid_trainer(grid: Grid):
  """The learner of the whole grid (softDMP-sep's negative buffers where any agent has one)."""
  return make_train(grid.env, grid.spec.learner,
                    separate_buffers=needs_separate_buffers(grid.hp.learner))


def build_grid(specs: list[Spec], layouts: list, log=print) -> Grid:
  """The batch of agents of `specs` (checked: config.joint_problem), each sweep's robots in
  its own maze (the layouts the plan loaded). Seed j uses the same key in every
  configuration (common random numbers)."""
  env = build_env(specs[0], layouts)
  hps, keys, labels, parts, offset = [], [], [], [], 0
  for i, s in enumerate(specs):
    seeds, runs = s.seeds.count, s.runs
    seed_keys = sweep_seed_keys(s.seeds)
    hps.append(grid_hparams(runs, seeds, s.defaults, maze=i, tail_start=s.learner.tail_start))
    keys.append(jnp.tile(seed_keys, len(runs)))
    labels.append(np.repeat(s.labels, seeds))
    parts.append(slice(offset, offset + len(labels[-1])))
    offset += len(labels[-1])
    log(f"learning on {layouts[i].name}: {len(runs)} configurations x {seeds} seeds = "
        f"{len(labels[-1])} agents")
  if len(specs) > 1:
    log(f"  the {len(specs)} mazes run as one batch of {offset} agents")
  env.check_batch(offset * specs[0].learner.robots)
  return Grid(specs, env, stack_hparams(hps), jnp.concatenate(keys), np.concatenate(labels),
              parts)


def grid_state_bytes(specs: list[Spec], layouts: list) -> int:
  """Bytes of the training state of the grid of `specs` on one device (replay, episode
  records, parameters, optimiser and env states), from shapes alone: nothing compiles."""
  grid = build_grid(specs, layouts, log=lambda *_: None)
  return state_bytes(jax.eval_shape(grid_trainer(grid).init, grid.keys, grid.hp))


def _train(grid: Grid, share: slice, folder: ResultsFolder, *, progress: bool, log,
           resume: bool):
  """Train the agents `share` of the grid (all of it, or this process's share) in chunks,
  with checkpoints in folder/checkpoint (checked against the grid's configs). Returns (agent
  arrays, timing, interrupted)."""
  dcfg, env = grid.spec.learner, grid.env
  hp, keys = jax.tree.map(lambda x: x[share], (grid.hp, grid.keys))
  labels = grid.labels[share]
  n_dev = batch_mesh().size
  # softDMP-sep's negative buffer only where an agent of the batch has one to fill
  trainer = make_train(env, dcfg, separate_buffers=needs_separate_buffers(hp.learner))
  (hp, keys), n = pad_batch((hp, keys), n_dev)
  robots = f" ({dcfg.robots} robots each)" if dcfg.robots > 1 else ""
  log(f"  {n} agents{robots} in one program, {dcfg.n_steps} control steps each, "
      f"{n_dev} device(s)")
  every, keep = grid.spec.checkpoints.every, grid.spec.checkpoints.keep
  ckpt = SweepCheckpoints(folder.checkpoints, grid.identity)
  # before anything compiles (a process's own share's checkpoint)
  saved = ckpt.check_within(dcfg) if resume else None
  # the chunk updates the grid's state in place: a maze grid's replay is about 11 GB
  init, chunk = sharded(trainer.init), sharded(trainer.chunk, donate=(0,))
  t = time.perf_counter()
  lower_as_a_fresh_process()  # the persistent cache's key, whatever this process did before
  abstract = jax.eval_shape(init.mapped, keys, hp)
  check_fits(abstract, n_dev, f"a grid of {n} agents x {dcfg.robots} robots",
             "learning.buffer_size, learning.seeds or learning.robots")
  with ThreadPoolExecutor(2) as pool:  # XLA compiles on host threads: overlap the two
    init_c = pool.submit(compile_sharded, init, keys, hp)
    chunk_c = pool.submit(compile_sharded, chunk, abstract, hp)
    init_c, chunk_c = init_c.result(), chunk_c.result()
  compile_s = time.perf_counter() - t
  t = time.perf_counter()
  state = init_c(keys, hp)
  jax.block_until_ready(state.t)
  init_s = time.perf_counter() - t
  mem = rb.nbytes(state.replay) / len(hp.epsilon)
  log(f"  compiled in {compile_s:.1f} s; replay {mem / 1e6:.1f} MB per agent")
  start = 0
  if saved is not None:
    start, state = ckpt.restore(state, donate=True)
    log(f"  resumed from the checkpoint after chunk {start}/{dcfg.num_chunks}")
  elif resume:
    log("  no checkpoint found: starting from the beginning")
  bar = tqdm(range(start, dcfg.num_chunks), desc=f"{n} agents", unit="chunk",
             disable=not progress, leave=True, initial=start, total=dcfg.num_chunks)
  chunk_s, save_s, interrupted = [], 0.0, False

  def save(chunks_done, state):
    nonlocal save_s
    t = time.perf_counter()
    ckpt.save(chunks_done, state)
    save_s += time.perf_counter() - t

  try:
    try:
      with StopAfterChunk(log) as stop:
        for c in bar:
          t = time.perf_counter()
          state = chunk_c(state, hp)
          jax.block_until_ready(state.t)
          chunk_s.append(time.perf_counter() - t)
          done = np.asarray(jax.device_get(state.episodes.count))[:n]
          bar.set_postfix(episodes=int(done.sum()),
                          loss=f"{float(np.mean(state.loss[:n])):.3g}")
          if not progress:
            log(f"  chunk {c + 1}/{dcfg.num_chunks}: {chunk_s[-1]:.1f} s, "
                f"{int(done.sum())} episodes finished")
          if every and (c + 1) % every == 0 and c + 1 < dcfg.num_chunks:
            save(c + 1, state)
          if stop.requested and c + 1 < dcfg.num_chunks:
            interrupted = True
            break
    except jax.errors.JaxRuntimeError as e:
      raise cuda_libraries_out_of_memory(e, n) or e
    except KeyboardInterrupt:  # a second signal, or Ctrl-C outside the main thread's handler
      interrupted = True
      if state.t.is_deleted():  # a second signal stopped a chunk whose input it had donated
        log(f"  stopped inside a chunk: its episodes are lost; resume from the newest "
            f"checkpoint (chunk {ckpt.latest() or 0}) with --resume")
        raise
    steps_done = int(np.asarray(jax.device_get(state.t))[0])
    # stopped between chunks: keep exactly this point, so that --resume loses nothing (the
    # state's own step count: a signal can land after a chunk finished, before it was timed)
    chunks_done = steps_done // dcfg.chunk_steps
    if interrupted and every and chunks_done > (ckpt.latest() or 0):
      # a large grid's state (replay buffers) takes a while to write: say so before, so that
      # a second Ctrl-C is not sent in the belief that nothing happens
      log(f"  saving the state after chunk {chunks_done} ({state_bytes(state) / 2**30:.2f} "
          "GiB) ...")
      save(chunks_done, state)
      log(f"  saved a checkpoint after chunk {chunks_done} to resume from")
    if keep and not interrupted and chunks_done > (ckpt.latest() or 0):
      save(chunks_done, state)
      log(f"  kept a checkpoint after chunk {chunks_done}: --resume with a larger "
          "learning.n_steps extends the run")
  finally:
    ckpt.close()
  steps_run = len(chunk_s) * dcfg.chunk_steps  # by this process, after any resume
  run_s = sum(chunk_s)
  timing = {"agents": n, "compile_s": round(compile_s, 2), "init_s": round(init_s, 2),
            "run_s": round(run_s, 2), "steps_done": steps_done, "steps_run": steps_run,
            "agent_steps_per_s": round(n * steps_run / run_s, 1) if run_s else None,
            "robots_per_agent": dcfg.robots,
            "batched_step_ms": round(1e3 * run_s / steps_run, 3) if steps_run else None,
            "replay_bytes_per_agent": int(mem), "resumed_from_chunk": start,
            "checkpoint_s": round(save_s, 2), "newest_checkpoint": ckpt.latest() or 0}
  if steps_run:
    log(f"  {steps_run} steps x {n} agents in {run_s:.1f} s "
        f"({timing['agent_steps_per_s']:.0f} agent-steps/s, {timing['batched_step_ms']:.2f} "
        f"ms per batched step)")
  return _agent_arrays(state, n, labels), timing, interrupted


def _load_shards(work: ResultsFolder, count) -> tuple[dict, dict]:
  """The processes' agent arrays concatenated in process order, and their timings merged."""
  parts = [np.load(work.shard(i) / "agents.npz") for i in range(count)]
  agents = {k: np.concatenate([p[k] for p in parts]) for k in parts[0].files}
  each = [json.loads((work.shard(i) / "timing.json").read_text()) for i in range(count)]
  wall = max(t["run_s"] for t in each)
  timing = {"processes": count, "agents": sum(t["agents"] for t in each),
            "compile_s": max(t["compile_s"] for t in each), "run_s": wall,
            "steps_done": min(t["steps_done"] for t in each),
            "agent_steps_per_s": round(sum(t["agents"] * t.get("steps_run", t["steps_done"])
                                           for t in each) / wall, 1) if wall else None,
            "batched_step_ms": max(t["batched_step_ms"] or 0 for t in each),
            "replay_bytes_per_agent": each[0]["replay_bytes_per_agent"],
            "robots_per_agent": each[0].get("robots_per_agent", 1),
            "checkpoint_s": max(t["checkpoint_s"] for t in each), "per_process": each}
  return agents, timing


def run_maze_learning(specs: list[Spec], layouts, folders: list[ResultsFolder],
                      work: ResultsFolder, *, progress: bool = True, log=print,
                      resume: bool = False):
  """Train the grids of `specs` (one, or several that config.joint_problem accepts) as one
  batch of agents and write each sweep's report to its folder; `work` holds the shared
  checkpoints and shards (the folder itself for one config). Returns (each config's agent
  arrays, results.AGENT_FIELDS, or None on processes other than 0; the timing; whether the
  run was interrupted); sweeps.execute writes and reports them."""
  procs, me = jax.process_count(), jax.process_index()
  if procs > 1 and specs[0].checkpoints.keep:
    raise CheckpointError("learning.keep_checkpoint keeps the checkpoint of a one-process run; "
                          f"this run has {procs} processes, whose shards are merged and "
                          "removed: run it in one process, or without keep_checkpoint")
  grid = build_grid(specs, layouts, log)
  if procs == 1:
    agents, timing, interrupted = _train(grid, slice(None), work, progress=progress, log=log,
                                         resume=resume)
  else:  # this process's share of the grid, written under shards/; process 0 merges
    share, mine = distributed.share(len(grid.labels)), work.shard(me)
    log(f"  process {me} of {procs}: agents {share.start}-{share.stop - 1}")
    finished = mine / "timing.json"  # written last: the share is complete
    if resume and finished.is_file() and results.same_config(mine / "config.json",
                                                             grid.identity):
      log(f"  {mine.path}: this share already finished; not rerun")
    else:
      agents, timing, interrupted = _train(grid, share, mine, progress=progress, log=log,
                                           resume=resume)
      if interrupted:
        results.save_npz(mine / "agents.partial.npz", **agents)
        log(f"  process {me} interrupted at step {timing['steps_done']}; resume every "
            f"process with --resume (newest checkpoint: chunk {timing['newest_checkpoint']})")
        return None, timing, True
      results.save_npz(mine / "agents.npz", **agents)
      results.save_json(mine / "config.json", grid.identity)
      results.save_json(finished, timing)
      mine.clear_work()
    distributed.barrier(f"softdmp-{grid.name}-shards")
    if me != 0:
      return None, None, False
    agents, timing = _load_shards(work, procs)
    interrupted = False
    log(f"  merged the {procs} processes' shards: {timing['agents']} agents")
  if len(specs) > 1:
    timing = {**timing, "joint": [s.name for s in specs]}
  return [{k: v[grid.parts[i]] for k, v in agents.items()} for i in range(len(specs))], \
      timing, interrupted
