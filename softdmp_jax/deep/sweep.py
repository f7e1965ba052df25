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
them, so an interrupted run still shows what it learned.
"""
from __future__ import annotations

import json
import shutil
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from softdmp_jax import distributed, results
from softdmp_jax.config import deep_config, maze_options
from softdmp_jax.report import DIAG_FIELDS, EPISODE_FIELDS, draw_report
from softdmp_jax.checkpoint import SweepCheckpoints
from softdmp_jax.deep import replay as rb
from softdmp_jax.deep.agent import DeepConfig, DeepHParams, hparams_for, make_train, stack_hparams
from softdmp_jax.envs.maze_env import make_env
from softdmp_jax.options import settable
from softdmp_jax.parallel import batch_mesh, compile_sharded, pad_batch, sharded
from softdmp_jax.policies import is_maxpain

def build_env(env_cfg: dict, mazes=None):
  """The env of a config's [env] section, with the transition's final observation on;
  `mazes` (a list of names) makes one env of several mazes instead of [env].maze."""
  return make_env(env_cfg["maze"] if mazes is None else mazes, **maze_options(env_cfg))


# The [learning] keys that shape the compiled program (DeepConfig's fields), as opposed to the
# per-agent hyperparameters (alpha, gamma, epsilon), which are traced leaves.
PROGRAM_KEYS = tuple(f.name for f in settable(DeepConfig))


def grid_hparams(runs: list[dict], seeds: int, learning: dict, maze: int = 0) -> DeepHParams:
  """The (run x seed) hyperparameters of a sweep; a run's own value wins over [learning].
  maze: the sweep's index in an env of several mazes."""
  def pick(run, key, default):
    return np.full(seeds, default if run.get(key) is None else run[key], np.float32)

  etas = lambda run, *keys: {k: pick(run, k, None) for k in keys}
  hps = []
  for run in runs:  # the config has filled in dqn's and dmp's fixed etas
    hps.append(hparams_for(
        run["method"], **(etas(run, "eta_plus", "eta_minus") if is_maxpain(run["method"])
                          else etas(run, "eta")),
        alpha=pick(run, "alpha", learning["alpha"]),
        alpha_minus=pick(run, "alpha_minus", learning["alpha_minus"]),
        gamma=pick(run, "gamma", learning["gamma"]),
        gamma_plus=pick(run, "gamma", learning["gamma_plus"]),
        gamma_minus=pick(run, "gamma_minus", learning["gamma_minus"]),
        epsilon=np.full(seeds, learning["epsilon"], np.float32), maze=maze,
        behaviour=run.get("behaviour") or learning["behaviour"], tau0=learning["tau0"],
        tau_k=learning["tau_k"]))
  return stack_hparams(hps)


AGENT_FIELDS = ("labels", "steps", "loss", "replay_added") + EPISODE_FIELDS + DIAG_FIELDS


def _agent_arrays(state, n, labels) -> dict:
  """Every agent's record as numpy arrays (the first n agents; the rest is padding)."""
  get = lambda x: np.asarray(jax.device_get(x))[:n]
  ep = state.episodes
  return {"labels": np.asarray(labels), "steps": get(state.t), "loss": get(state.loss),
          "replay_added": get(state.replay.added),
          **{k: get(getattr(ep, k)) for k in EPISODE_FIELDS},
          **{k: get(getattr(state.diag, k)) for k in DIAG_FIELDS}}


def _train(cfg, learning, env, hp, keys, labels, work_dir, progress, log, resume):
  """Train one batch of agents (the grid, or this process's share of it) in chunks, with
  checkpoints in work_dir/checkpoint (checked against `cfg`; `learning` is its section the
  program follows). Returns (agent arrays, timing, interrupted)."""
  n_dev = batch_mesh().size
  dcfg = deep_config(learning)
  trainer = make_train(env, dcfg)
  (hp, keys), n = pad_batch((hp, keys), n_dev)
  log(f"  {n} agents in one program, {learning['n_steps']} control steps each, {n_dev} "
      f"device(s)")
  # the chunk updates the grid's state in place: a maze grid's replay is about 11 GB
  init, chunk = sharded(trainer.init), sharded(trainer.chunk, donate=(0,))
  t = time.perf_counter()
  with ThreadPoolExecutor(2) as pool:  # XLA compiles on host threads: overlap the two
    init_c = pool.submit(compile_sharded, init, keys, hp)
    chunk_c = pool.submit(compile_sharded, chunk, jax.eval_shape(init.mapped, keys, hp), hp)
    init_c, chunk_c = init_c.result(), chunk_c.result()
  compile_s = time.perf_counter() - t
  t = time.perf_counter()
  state = init_c(keys, hp)
  jax.block_until_ready(state.t)
  init_s = time.perf_counter() - t
  mem = rb.nbytes(state.replay) / len(hp.epsilon)
  log(f"  compiled in {compile_s:.1f} s; replay {mem / 1e6:.1f} MB per agent")
  every = learning["checkpoint_every"]
  ckpt = SweepCheckpoints(work_dir / "checkpoint", cfg)
  start = 0
  if resume and ckpt.latest() is not None:
    start, state = ckpt.restore(state)
    log(f"  resumed from the checkpoint after chunk {start}/{dcfg.num_chunks}")
  elif resume:
    log("  no checkpoint found: starting from the beginning")
  bar = tqdm(range(start, dcfg.num_chunks), desc=f"{n} agents", unit="chunk",
             disable=not progress, leave=True, initial=start, total=dcfg.num_chunks)
  chunk_s, save_s, interrupted = [], 0.0, False
  try:
    with StopAfterChunk(log) as stop:
      for c in bar:
        t = time.perf_counter()
        state = chunk_c(state, hp)
        jax.block_until_ready(state.t)
        chunk_s.append(time.perf_counter() - t)
        done = np.asarray(jax.device_get(state.episodes.count))[:n]
        bar.set_postfix(episodes=int(done.sum()), loss=f"{float(np.mean(state.loss[:n])):.3g}")
        if not progress:
          log(f"  chunk {c + 1}/{dcfg.num_chunks}: {chunk_s[-1]:.1f} s, "
              f"{int(done.sum())} episodes finished")
        if every and (c + 1) % every == 0 and c + 1 < dcfg.num_chunks:
          t = time.perf_counter()
          ckpt.save(c + 1, state)
          save_s += time.perf_counter() - t
        if stop.requested and c + 1 < dcfg.num_chunks:
          raise KeyboardInterrupt
  except KeyboardInterrupt:
    interrupted = True
    if state.t.is_deleted():  # a second signal stopped a chunk whose input it had donated
      log(f"  stopped inside a chunk: its episodes are lost; resume from the newest "
          f"checkpoint (chunk {ckpt.latest() or 0}) with --resume")
      raise
  finally:
    ckpt.close()
  steps_done = int(np.asarray(jax.device_get(state.t))[0])
  steps_run = len(chunk_s) * dcfg.chunk_steps  # by this process, after any resume
  run_s = sum(chunk_s)
  timing = {"agents": n, "compile_s": round(compile_s, 2), "init_s": round(init_s, 2),
            "run_s": round(run_s, 2), "steps_done": steps_done, "steps_run": steps_run,
            "agent_steps_per_s": round(n * steps_run / run_s, 1) if run_s else None,
            "batched_step_ms": round(1e3 * run_s / steps_run, 3) if steps_run else None,
            "replay_bytes_per_agent": int(mem), "resumed_from_chunk": start,
            "checkpoint_s": round(save_s, 2), "newest_checkpoint": ckpt.latest() or 0}
  if steps_run:
    log(f"  {steps_run} steps x {n} agents in {run_s:.1f} s "
        f"({timing['agent_steps_per_s']:.0f} agent-steps/s, {timing['batched_step_ms']:.2f} "
        f"ms per batched step)")
  return _agent_arrays(state, n, labels), timing, interrupted


class StopAfterChunk:
  """While active, the first SIGINT or SIGTERM only sets `requested`: the chunk running on
  the device finishes (it has donated its input state, so stopping inside it would lose the
  grid) and the caller stops after it. A second signal interrupts at once. Outside the main
  thread, where Python cannot take signals, it does nothing."""

  SIGNALS = (signal.SIGINT, signal.SIGTERM)

  def __init__(self, log=print):
    self.log, self.requested, self._old = log, False, {}

  def _handle(self, signum, frame):
    if self.requested:
      raise KeyboardInterrupt
    self.requested = True
    self.log(f"  {signal.Signals(signum).name}: stopping after this chunk (again to stop now)")

  def __enter__(self):
    if threading.current_thread() is threading.main_thread():
      self._old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
    return self

  def __exit__(self, *exc):
    for s, handler in self._old.items():
      signal.signal(s, handler)
    return False


def _shard_dir(out_dir, process: int):
  """Where process `process` of a multi-process sweep keeps its share."""
  return out_dir / "shards" / f"process{process:03d}"


def _load_shards(out_dir, count) -> tuple[dict, dict]:
  """The processes' agent arrays concatenated in process order, and their timings merged."""
  parts = [np.load(_shard_dir(out_dir, i) / "agents.npz") for i in range(count)]
  agents = {k: np.concatenate([p[k] for p in parts]) for k in AGENT_FIELDS}
  each = [json.loads((_shard_dir(out_dir, i) / "timing.json").read_text())
          for i in range(count)]
  wall = max(t["run_s"] for t in each)
  timing = {"processes": count, "agents": sum(t["agents"] for t in each),
            "compile_s": max(t["compile_s"] for t in each), "run_s": wall,
            "steps_done": min(t["steps_done"] for t in each),
            "agent_steps_per_s": round(sum(t["agents"] * t.get("steps_run", t["steps_done"])
                                           for t in each) / wall, 1) if wall else None,
            "batched_step_ms": max(t["batched_step_ms"] or 0 for t in each),
            "replay_bytes_per_agent": each[0]["replay_bytes_per_agent"],
            "checkpoint_s": max(t["checkpoint_s"] for t in each), "per_process": each}
  return agents, timing


# Sweeps run jointly share one program and one checkpoint cadence: they must agree on every
# [env] key but the maze, and on these [learning] keys.
JOINT_ENV_EXEMPT = ("maze",)
JOINT_LEARNING_KEYS = PROGRAM_KEYS + ("checkpoint_every",)


def joint_problem(cfgs: list[dict]) -> str | None:
  """Why these maze-learning configs cannot run as one program, or None if they can: they
  must differ only in [env].maze, [experiment], [[run]] and per-agent hyperparameters
  (alpha, gamma, epsilon, seeds, seed, smooth), and name different results folders."""
  first = cfgs[0]
  names = [c["experiment"]["name"] for c in cfgs]
  if len(set(names)) < len(names):
    return f"two sweeps share the name {max(names, key=names.count)!r} (one results folder)"
  for c in cfgs:
    if c["experiment"]["kind"] != "maze_learning":
      return f"{c['experiment']['name']} is a {c['experiment']['kind']} sweep; only " \
             "maze_learning sweeps run jointly"
  for c in cfgs[1:]:
    for key in sorted(set(first["env"]) | set(c["env"])):
      if key not in JOINT_ENV_EXEMPT and first["env"].get(key) != c["env"].get(key):
        return (f"env.{key} differs ({names[0]}: {first['env'].get(key)!r}, "
                f"{c['experiment']['name']}: {c['env'].get(key)!r}); one program needs one")
    for key in JOINT_LEARNING_KEYS:
      if first["learning"].get(key) != c["learning"].get(key):
        return (f"learning.{key} differs ({names[0]}: {first['learning'].get(key)!r}, "
                f"{c['experiment']['name']}: {c['learning'].get(key)!r}); one program needs one")
  return None


def run_maze_learning(cfgs, layouts, out_dirs, work_dir, progress, log, resume: bool = False):
  """Train the grids of `cfgs` (one or several maze-learning configs that `joint_problem`
  accepts) as one batch of agents, and write each config's results to its out_dir.
  work_dir holds checkpoints and shards (the out_dir itself for one config). Returns one
  manifest extra per config (None on processes other than 0)."""
  learning = cfgs[0]["learning"]
  env = build_env(cfgs[0]["env"], [c["env"]["maze"] for c in cfgs] if len(cfgs) > 1 else None)
  hps, keys, labels, parts, offset = [], [], [], [], 0
  for i, c in enumerate(cfgs):
    seeds, runs = c["learning"]["seeds"], c["run"]
    root = jax.random.key(c["learning"]["seed"])
    seed_keys = jax.vmap(lambda j: jax.random.fold_in(root, j))(
        jnp.arange(seeds))  # seed j: the same key in every configuration
    hps.append(grid_hparams(runs, seeds, c["learning"], maze=i))
    keys.append(jnp.tile(seed_keys, len(runs)))
    labels.append(np.repeat([r["label"] for r in runs], seeds))
    parts.append(slice(offset, offset + len(labels[-1])))
    offset += len(labels[-1])
    log(f"maze learning on {layouts[i].name}: {len(runs)} configurations x {seeds} seeds = "
        f"{len(labels[-1])} agents")
  hp, keys, labels = stack_hparams(hps), jnp.concatenate(keys), np.concatenate(labels)
  joint = len(cfgs) > 1
  cfg = {"joint": cfgs} if joint else cfgs[0]  # what the checkpoints are checked against
  if joint:
    log(f"  the {len(cfgs)} mazes run as one batch of {len(labels)} agents")
  total, procs, me = len(labels), jax.process_count(), jax.process_index()
  if procs == 1:
    agents, timing, interrupted = _train(cfg, learning, env, hp, keys, labels, work_dir,
                                         progress, log, resume)
  else:  # this process's share of the grid, written under shards/; process 0 merges
    part = distributed.share(total)
    work = _shard_dir(work_dir, me)
    log(f"  process {me} of {procs}: agents {part.start}-{part.stop - 1}")
    finished = work / "timing.json"  # written last: the share is complete
    if resume and finished.is_file() and results.same_config(work / "config.json", cfg):
      log(f"  {work}: this share already finished; not rerun")
      interrupted = False
    else:
      sub = jax.tree.map(lambda x: x[part], (hp, keys))
      agents, timing, interrupted = _train(cfg, learning, env, *sub, labels[part], work,
                                           progress, log, resume)
      if not interrupted:
        results.save_npz(work / "agents.npz", **agents)
        results.save_json(work / "config.json", cfg)
        results.save_json(finished, timing)
        shutil.rmtree(work / "checkpoint", ignore_errors=True)
    if interrupted:
      results.save_npz(work / "agents.partial.npz", **agents)
      log(f"  process {me} interrupted at step {timing['steps_done']}; resume every process "
          f"with --resume (newest checkpoint: chunk {timing['newest_checkpoint']})")
      raise KeyboardInterrupt
    distributed.barrier(f"softdmp-{'+'.join(c['experiment']['name'] for c in cfgs)}-shards")
    if me != 0:
      return None
    agents, timing = _load_shards(work_dir, procs)
    log(f"  merged the {procs} processes' shards: {timing['agents']} agents")
  if joint:
    timing = {**timing, "joint": [c["experiment"]["name"] for c in cfgs]}
  extras = [_report(c, layouts[i], out_dirs[i], {k: v[parts[i]] for k, v in agents.items()},
                    timing, interrupted, log) for i, c in enumerate(cfgs)]
  if interrupted:
    raise KeyboardInterrupt
  for d in {work_dir, *out_dirs}:
    shutil.rmtree(d / "checkpoint", ignore_errors=True)  # the results are complete
    shutil.rmtree(d / "shards", ignore_errors=True)
  for d in out_dirs:
    (d / "agents.partial.npz").unlink(missing_ok=True)
    (d / "manifest.partial.json").unlink(missing_ok=True)
  if joint:
    (work_dir / "config.json").unlink(missing_ok=True)
    if work_dir.is_dir() and not any(work_dir.iterdir()):
      work_dir.rmdir()
  return extras


def _report(cfg, layout, out_dir, agents, timing, interrupted, log) -> dict:
  """agents.npz, summary.csv and the figures from every agent's episodes."""
  agents_name = "agents.partial.npz" if interrupted else "agents.npz"
  results.save_npz(out_dir / agents_name, **agents)
  best, figures = draw_report(cfg, layout, out_dir, agents, timing["steps_done"], interrupted)
  log(f"  wrote {out_dir}/ (summary.csv, {', '.join([agents_name, *figures])})")
  extra = {"agent_steps": timing["agents"] * timing["steps_done"], "timing": timing,
           "interrupted": interrupted, "best": {r["method"]: r["label"] for r in best},
           "figures": figures}
  if interrupted:
    results.save_json(out_dir / "manifest.partial.json", extra)
    log(f"  resume with: softdmp sweep ... --resume (newest checkpoint: chunk "
        f"{timing['newest_checkpoint']})")
  return extra


