"""Run a `maze_learning` sweep (paper Fig 7): every configuration x seed on one maze.

Configurations are grouped by compiled program (sql: DQN and SQL; softdmp_one: DMP and
softDMP-one; softdmp_sep), so a maze's whole grid is three compilations. Each group runs in
chunks with a progress bar and is written to groups/PROGRAM.npz as soon as it finishes (an
interrupt writes PROGRAM.partial.npz with the episodes so far).
"""
from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from collections import defaultdict

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from softdmp_jax import plots, results
from softdmp_jax.deep import replay as rb
from softdmp_jax.deep.agent import DeepConfig, make_train
from softdmp_jax.envs.maze_env import make_env
from softdmp_jax.parallel import batch_mesh, compile_sharded, pad_batch, sharded
from softdmp_jax.policies import HParams

# Methods in the order of the paper's legends; the first three carry an eta grid.
METHOD_ORDER = ("sql", "softdmp_one", "softdmp_sep", "dqn", "dmp")
METHOD_NAMES = {"dqn": "DQN", "sql": "SQL", "dmp": "DMP", "softdmp_one": "softDMP-one",
                "softdmp_sep": "softDMP-sep"}


def build_env(env_cfg: dict):
  """The env of a config's [env] section, with the transition's final observation on."""
  h, w = env_cfg["image_height"], env_cfg["image_width"]
  camera = h > 0
  return make_env(env_cfg["maze"], n_beams=env_cfg["n_beams"],
                  image_size=(h, w) if camera else None,
                  obs_keys=("lidar", "image") if camera else ("lidar",),
                  lidar_noise=env_cfg["lidar_noise"],
                  max_episode_steps=env_cfg["max_episode_steps"],
                  start_noise_xy=env_cfg["start_noise_xy"],
                  start_noise_heading=env_cfg["start_noise_heading"], final_obs=True)


def deep_config(program: str, learning: dict) -> DeepConfig:
  keys = ("n_steps", "chunk_steps", "buffer_size", "batch_size", "min_replay", "train_every",
          "target_every", "explore_steps", "optimizer", "max_grad_norm", "huber_delta",
          "max_episodes", "hidden")
  return DeepConfig(program=program, **{k: learning[k] for k in keys})


def group_hparams(program: str, runs: list[dict], seeds: int, learning: dict) -> HParams:
  """The (run x seed) hyperparameters of one group; a run's own value wins over [learning]."""
  def rep(key, default):
    return np.repeat([default if r.get(key) is None else r[key] for r in runs],
                     seeds).astype(np.float32)

  eps = np.full(len(runs) * seeds, learning["epsilon"], np.float32)
  if program == "sql":
    return HParams.sql(rep("eta", None), rep("alpha", learning["alpha"]),
                       rep("gamma", learning["gamma"]), eps)
  return HParams.maxpain(rep("eta_plus", None), rep("eta_minus", None),
                         rep("alpha", learning["alpha"]),
                         rep("alpha_minus", learning["alpha_minus"]),
                         rep("gamma", learning["gamma_plus"]),
                         rep("gamma_minus", learning["gamma_minus"]), eps)


def _episodes_host(state, n: int) -> dict:
  ep = jax.device_get(state.episodes)
  return {k: np.asarray(getattr(ep, k))[:n] for k in ("length", "collisions", "ret", "success",
                                                       "count")}


def _save_group(path, state, n, runs, seeds) -> dict:
  ep = _episodes_host(state, n)
  results.save_npz(path, labels=np.asarray([r["label"] for r in runs]), seeds=seeds,
                   steps=np.asarray(jax.device_get(state.t))[:n],
                   loss=np.asarray(jax.device_get(state.loss))[:n],
                   replay_added=np.asarray(jax.device_get(state.replay.added))[:n], **ep)
  return ep


def run_maze_learning(cfg, layout, out_dir, progress, log):
  learning, seeds = cfg["learning"], cfg["learning"]["seeds"]
  env = build_env(cfg["env"])
  groups = defaultdict(list)
  for i, run in enumerate(cfg["run"]):
    groups[run["program"]].append((i, run))
  n_dev = batch_mesh().size
  log(f"maze learning on {layout.name}: {len(cfg['run'])} configurations x {seeds} seeds, "
      f"{learning['n_steps']} control steps each, {len(groups)} compiled program(s), "
      f"{n_dev} device(s)")
  seed_keys = jax.vmap(lambda j: jax.random.fold_in(jax.random.key(learning["seed"]), j))(
      jnp.arange(seeds))  # seed j: the same key in every configuration
  prepared = []
  for program, members in groups.items():
    runs = [r for _, r in members]
    dcfg = deep_config(program, learning)
    trainer = make_train(env, dcfg)
    hp = group_hparams(program, runs, seeds, learning)
    keys = jnp.tile(seed_keys, len(runs))
    (hp, keys), n = pad_batch((hp, keys), n_dev)
    prepared.append((program, members, dcfg, hp, keys, n, sharded(trainer.init),
                     sharded(trainer.chunk)))

  def compile_group(group):
    _, _, _, hp, keys, _, init, chunk = group
    state = jax.eval_shape(init.mapped, keys, hp)
    return compile_sharded(init, keys, hp), compile_sharded(chunk, state, hp)

  # XLA compiles on host threads: the programs' compilations overlap.
  t = time.perf_counter()
  with ThreadPoolExecutor(len(prepared)) as pool:
    compiled = list(pool.map(compile_group, prepared))
  compile_s = time.perf_counter() - t
  log(f"  compiled {len(prepared)} program(s) in {compile_s:.1f} s (in parallel)")

  per_run, timing = {}, {"compile_s": round(compile_s, 2)}
  for (program, members, dcfg, hp, keys, n, _, _), (init, chunk) in zip(prepared, compiled):
    runs = [r for _, r in members]
    t = time.perf_counter()
    state = init(keys, hp)
    jax.block_until_ready(state.t)
    t_init = time.perf_counter() - t
    mem = rb.nbytes(state.replay) / len(hp.epsilon)
    bar = tqdm(range(dcfg.num_chunks), desc=f"{program} ({n} agents)", unit="chunk",
               disable=not progress, leave=True)
    chunk_s = []
    try:
      for _ in bar:
        t = time.perf_counter()
        state = chunk(state, hp)
        jax.block_until_ready(state.t)
        chunk_s.append(time.perf_counter() - t)
        done = np.asarray(jax.device_get(state.episodes.count))[:n]
        bar.set_postfix(episodes=int(done.sum()), loss=f"{float(np.mean(state.loss[:n])):.3g}")
    except KeyboardInterrupt:
      _save_group(out_dir / "groups" / f"{program}.partial.npz", state, n, runs, seeds)
      log(f"\ninterrupted: finished groups and this group's episodes so far are in "
          f"{out_dir}/groups/")
      raise
    ep = _save_group(out_dir / "groups" / f"{program}.npz", state, n, runs, seeds)
    run_s = sum(chunk_s)
    rate = n * dcfg.n_steps / run_s
    timing[program] = {"agents": n, "init_s": round(t_init, 2), "run_s": round(run_s, 2),
                       "agent_steps_per_s": round(rate, 1),
                       "batched_step_ms": round(1e3 * run_s / dcfg.n_steps, 3),
                       "replay_bytes_per_agent": int(mem)}
    for k, (i, run) in enumerate(members):
      sl = slice(k * seeds, (k + 1) * seeds)
      per_run[i] = {key: v[sl] for key, v in ep.items()}
    log(f"  {program}: {n} agents, {run_s:.1f} s ({rate:.0f} agent-steps/s, "
        f"{timing[program]['batched_step_ms']:.2f} ms per batched step; replay "
        f"{mem / 1e6:.1f} MB/agent)")

  rows, curves = summarize(cfg, per_run)
  results.save_csv(out_dir / "summary.csv", rows)
  results.save_npz(out_dir / "arrays.npz", **{
      f"run{i}_{k}": v for i, d in per_run.items() for k, v in d.items()})
  best = best_per_method(rows)
  name = cfg["experiment"]["name"]
  title = f"{layout.name}: {seeds} seeds (mean, band ±1 std; moving average {learning['smooth']})"
  fig = plots.learning_curves({_legend(r): curves[r["label"]] for r in best},
                              learning["smooth"], f"{name}: best eta per method, {title}")
  results.save_figure(out_dir / "learning_curves.png", fig)
  plots.plt.close(fig)
  fig = plots.method_scatter(rows, best, f"{name} ({layout.name}): average over learning, "
                             f"{seeds} seeds; lower left is better")
  results.save_figure(out_dir / "scatter.png", fig)
  plots.plt.close(fig)
  log(f"  wrote {out_dir}/ (summary.csv, arrays.npz, learning_curves.png, scatter.png, groups/)")
  agent_steps = sum(timing[p]["agents"] for p in groups) * learning["n_steps"]
  return {"agent_steps": agent_steps, "timing": timing,
          "best": {r["method"]: r["label"] for r in best},
          "figures": ["learning_curves.png", "scatter.png"]}


def _legend(row) -> str:
  name = METHOD_NAMES[row["method"]]
  return name if row["method"] in ("dqn", "dmp") else f"{name} η={row['eta']}"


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
  return rows, curves


def best_per_method(rows: list[dict]) -> list[dict]:
  """For each method, the configuration with the shortest average step length over learning
  (the paper shows the best eta per method; ties broken by fewer collisions)."""
  out = []
  for method in METHOD_ORDER:
    cand = [r for r in rows if r["method"] == method and not math.isnan(r["step_length_mean"])]
    if cand:
      out.append(min(cand, key=lambda r: (r["step_length_mean"], r["collisions_mean"])))
  return out
