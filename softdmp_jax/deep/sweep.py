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
import math
import pathlib
import shutil
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from softdmp_jax import distributed, plots, results
from softdmp_jax.config import deep_config, maze_options
from softdmp_jax.checkpoint import SweepCheckpoints
from softdmp_jax.deep import replay as rb
from softdmp_jax.deep.agent import DeepConfig, DeepHParams, hparams_for, make_train, stack_hparams
from softdmp_jax.envs.layout import load_layout
from softdmp_jax.envs.maze_env import make_env
from softdmp_jax.options import settable
from softdmp_jax.parallel import batch_mesh, compile_sharded, pad_batch, sharded

# Methods in the order of the paper's legends; the first three carry an eta grid.
METHOD_ORDER = ("sql", "softdmp_one", "softdmp_sep", "dqn", "dmp")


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

  hps = []
  for run in runs:
    sql = run["program"] == "sql"
    hps.append(hparams_for(
        run["method"], eta=None if run.get("eta") is None else pick(run, "eta", None),
        eta_plus=None if sql or run["method"] == "dmp" else pick(run, "eta_plus", None),
        eta_minus=None if sql or run["method"] == "dmp" else pick(run, "eta_minus", None),
        alpha=pick(run, "alpha", learning["alpha"]),
        alpha_minus=pick(run, "alpha_minus", learning["alpha_minus"]),
        gamma=pick(run, "gamma", learning["gamma"]),
        gamma_plus=pick(run, "gamma", learning["gamma_plus"]),
        gamma_minus=pick(run, "gamma_minus", learning["gamma_minus"]),
        epsilon=np.full(seeds, learning["epsilon"], np.float32), maze=maze,
        behaviour=run.get("behaviour") or learning["behaviour"], tau0=learning["tau0"],
        tau_k=learning["tau_k"]))
  return stack_hparams(hps)


EPISODE_FIELDS = ("length", "collisions", "ret", "success", "bumps", "count")
DIAG_FIELDS = ("updates", "acted_plus", "value_sum", "value_n")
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


def draw_report(cfg, layout, out_dir, agents, steps_done, interrupted) -> tuple[list, list]:
  """summary.csv and the figures of one maze sweep; returns (best rows, figure names)."""
  learning, seeds = cfg["learning"], cfg["learning"]["seeds"]
  # files written before the diagnostics lack them: their summary keeps its old columns
  fields = [k for k in EPISODE_FIELDS + DIAG_FIELDS + ("replay_added", "steps")
            if k in agents or k in ("length", "collisions", "ret", "success", "count")]
  per_run = {i: {k: agents[k][i * seeds:(i + 1) * seeds] for k in fields}
             for i in range(len(cfg["run"]))}
  rows, curves = summarize(cfg, per_run)
  results.save_csv(out_dir / "summary.csv", rows)
  best = best_per_method(rows)
  name = cfg["experiment"]["name"]
  status = (f"INTERRUPTED at step {steps_done} of {learning['n_steps']}; " if interrupted
            else "")
  # a shipped sweep is named after its maze; a user's may train another name on it
  where = name if name == layout.name else f"{name} ({layout.name})"
  title = (f"{status}{seeds} seeds (mean, band ±1 std; moving average "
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
    fig = plots.method_scatter(rows, with_seeds, f"{where}: {status}average over "
                               f"learning, {seeds} seeds (diamonds: each seed of the best); lower left is better")
    results.save_figure(out_dir / "scatter.png", fig)
    plots.plt.close(fig)
    figures = ["learning_curves.png", "scatter.png"]
  return best, figures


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
    _, figures = draw_report(cfg, layout, out_dir, agents, steps_done, interrupted)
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
    common = int(np.minimum(d["count"], cap).min())
    length = d["length"][:, :common].astype(np.float64)
    coll = d["collisions"][:, :common].astype(np.float64)
    curves[run["label"]] = {"step length": length, "collisions": coll}
    etas = (plots.eta_label(run["eta"]) if run["program"] == "sql" else
            f"({plots.eta_label(run['eta_plus'])}, {plots.eta_label(run['eta_minus'])})")
    nan = math.nan
    per_seed = lambda x: x.mean(1) if common else np.full(len(x), nan)
    tail = slice(common - max(1, common // 4), common)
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
  live = np.array([True, method not in ("sql", "dqn")])
  return np.any((np.asarray(updates) == 0) & live, axis=1)


def diagnostics(run: dict, d: dict, length, coll, common: int, tail) -> dict:
  """A configuration's diagnostic columns: seed intervals, last-quarter success and bumps,
  what each module trained on (updates, routed transitions) and how the agents acted."""
  nan = math.nan
  seed_len = length.mean(1) if common else np.full(len(length), nan)
  seed_coll = coll.mean(1) if common else np.full(len(coll), nan)
  bumps = d["bumps"][:, :common].astype(np.float64)
  added = d["replay_added"].astype(np.float64)
  maxpain = run["method"] not in ("sql", "dqn")
  values = d["value_sum"] / np.maximum(d["value_n"][:, None, :], 1)  # [N, module, state]
  steps = np.maximum(d["steps"].astype(np.float64), 1)
  lo_l, hi_l = bootstrap_ci(seed_len)
  lo_c, hi_c = bootstrap_ci(seed_coll)
  untrained = untrained_modules(run["method"], d["updates"])
  return {
      "step_length_ci95": f"[{lo_l:.1f}, {hi_l:.1f}]",
      "collisions_ci95": f"[{lo_c:.1f}, {hi_c:.1f}]",
      "success_last_quarter": float(d["success"][:, tail].mean()) if common else nan,
      "bumps_mean": float(bumps.mean()) if common else nan,
      "bumps_last_quarter": float(bumps[:, tail].mean()) if common else nan,
      "untrained_seeds": int(untrained.sum()),
      "updates_plus_min": int(d["updates"][:, 0].min()),
      "updates_minus_min": int(d["updates"][:, 1].min()) if maxpain else "",
      "routed_negative_frac": (float((added[:, 1] / np.maximum(added.sum(1), 1)).mean())
                               if run["method"] == "softdmp_sep" else ""),
      "acting_plus_frac": float((d["acted_plus"] / steps).mean()) if maxpain else "",
      "contact_state_frac": float((d["value_n"][:, 1] / np.maximum(
          d["value_n"].sum(1), 1)).mean()),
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
