"""`softdmp bench tabular`: the numbers of docs/performance.md, each against its baseline in
the same process.

(a) soft QVI on the 1x21 chain for many etas in one call, against a float64 NumPy loop over
    the same etas (softdmp_jax.tabular.reference).
(b) tabular learning agent-steps/s over a seed x eta grid on the 9x9 grid world, against the
    plain Python/NumPy loop of the same algorithm (reference.tabular_learning_np).
JAX timings exclude compilation (reported separately) and take the best of `repeats` runs.
"""
from __future__ import annotations

import datetime as dt
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from softdmp_jax import results
from softdmp_jax.parallel import batch_mesh, pad_batch, sharded
from softdmp_jax.tabular.learning import TabularConfig, TabularHParams, chunk_uniforms, make_train
from softdmp_jax.tabular.mdp import chain, grid_maze
from softdmp_jax.tabular.qvi import q_value_iteration
from softdmp_jax.tabular.reference import q_value_iteration_np, tabular_learning_np


def _timed(fn, *args, repeats=3):
  t = time.perf_counter()
  jax.block_until_ready(fn(*args))
  first = time.perf_counter() - t
  best = float("inf")
  for _ in range(repeats):
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    best = min(best, time.perf_counter() - t)
  return first, best


def _device_sets():
  """One device, then all devices (skipped where there is only one)."""
  sets = [("one_device", jax.devices()[:1])]
  if len(jax.devices()) > 1:
    sets.append(("all_devices", jax.devices()))
  return sets


def bench_qvi(n_etas: int, n_numpy: int, log=print) -> dict:
  mdp = chain()
  etas = np.concatenate([[-np.inf, np.inf, 0.0], np.linspace(-1000, 1000, n_etas - 3)])
  etas = etas.astype(np.float32)
  out = {"n_etas": n_etas, "gamma": 0.9, "tol": 1e-6, "mdp": "chain21"}
  for name, devices in _device_sets():
    solve = sharded(lambda e: q_value_iteration(mdp, e, 0.9), batch_mesh(devices))
    first, best = _timed(solve, jnp.asarray(etas))
    out[name] = {"devices": len(devices), "compile_and_first_run_s": first, "run_s": best}
    log(f"  QVI {n_etas} etas on {len(devices)} device(s): {best * 1e3:.1f} ms "
        f"(first call {first:.2f} s)")
  # the same etas through jax.vmap of a scalar-eta call, on one device: the custom batching
  # rule (qvi._qvi_batched) against JAX's own batching of the while loops (the old path)
  from softdmp_jax.tabular import qvi as qvi_mod
  vmapped = jax.jit(jax.vmap(lambda e: q_value_iteration(mdp, e, 0.9).v))
  plain = jax.jit(jax.vmap(lambda e: qvi_mod._qvi_impl(mdp, e, jnp.float32(0.9), 1e-6, 10_000,
                                                       None, 8).v))
  batched = jax.jit(lambda e: q_value_iteration(mdp, e, 0.9).v)
  for name, fn in (("one_device_batched", batched), ("vmap", vmapped),
                   ("vmap_default_batching", plain)):
    first, best = _timed(fn, jnp.asarray(etas))
    out[name] = {"compile_and_first_run_s": first, "run_s": best}
  out["vmap"]["vs_batched"] = out["vmap"]["run_s"] / out["one_device_batched"]["run_s"]
  out["vmap"]["speedup_vs_default_batching"] = (out["vmap_default_batching"]["run_s"] /
                                                out["vmap"]["run_s"])
  log(f"  QVI {n_etas} etas by jax.vmap: {out['vmap']['run_s'] * 1e3:.1f} ms "
      f"({out['vmap']['vs_batched']:.2f}x the batched call; JAX's own batching of the loops: "
      f"{out['vmap_default_batching']['run_s'] * 1e3:.1f} ms)")
  idx = np.linspace(0, n_etas - 1, n_numpy).astype(int)
  t = time.perf_counter()
  for e in etas[idx]:
    q_value_iteration_np(mdp.transitions, mdp.rewards, mdp.absorbing, float(e), 0.9)
  per_eta = (time.perf_counter() - t) / n_numpy
  out["numpy"] = {"etas_timed": n_numpy, "s_per_eta": per_eta, "loop_s": per_eta * n_etas}
  out.setdefault("all_devices", out["one_device"])
  for name in ("one_device", "all_devices"):
    out[name]["speedup_vs_numpy"] = out["numpy"]["loop_s"] / out[name]["run_s"]
  log(f"  NumPy float64 loop: {per_eta * 1e3:.2f} ms/eta -> {per_eta * n_etas:.1f} s for "
      f"{n_etas} etas ({'all' if n_numpy == n_etas else f'{n_numpy} timed'})")
  return out


def bench_learning(method: str, seeds: int, n_eta: int, n_steps: int, numpy_agents: int,
                   numpy_steps: int, log=print) -> dict:
  mdp = grid_maze()
  chunk = min(1000, n_steps)
  cfg = TabularConfig(method=method, n_steps=n_steps, chunk_steps=chunk, max_episode_steps=200,
                      max_episodes=64)
  trainer = make_train(mdp, cfg)
  eta = np.repeat(np.linspace(0.0, 100.0, n_eta, dtype=np.float32), seeds)
  if method == "sql":
    eta = np.where(np.arange(eta.size) % 2 == 0, eta, -eta)  # both operator sides
    hp = TabularHParams.sql(eta)
    etas_of = lambda i: [float(eta[i])]
  else:
    hp = TabularHParams.maxpain(eta, -eta)
    etas_of = lambda i: [float(eta[i]), float(-eta[i])]
  n = eta.size
  keys = jax.random.split(jax.random.key(0), n)
  out = {"method": method, "agents": n, "seeds": seeds, "etas": n_eta, "steps": n_steps,
         "mdp": mdp.name}
  for name, devices in _device_sets():
    (hp_p, keys_p), _ = pad_batch((hp, keys), len(devices))
    train = sharded(trainer.train, batch_mesh(devices))
    first, best = _timed(train, keys_p, hp_p, repeats=2)
    rate = n * n_steps / best
    out[name] = {"devices": len(devices), "compile_and_first_run_s": first, "run_s": best,
                 "agent_steps_per_s": rate}
    log(f"  {method} {n} agents x {n_steps} steps on {len(devices)} device(s): {best:.2f} s, "
        f"{rate / 1e6:.2f} M agent-steps/s (first call {first:.2f} s)")
  ns, rsa, ab = (np.asarray(mdp.next_state), np.asarray(mdp.expected_reward()),
                 np.asarray(mdp.absorbing))
  picks = np.linspace(0, n - 1, numpy_agents).astype(int)
  uniforms = {i: np.asarray(chunk_uniforms(keys[i], numpy_steps)[1]) for i in picks}
  total, t = 0, time.perf_counter()
  for i in picks:
    u = uniforms[i]
    m = len(etas_of(i))
    tabular_learning_np(ns, rsa, ab, int(mdp.start), method, etas_of(i), [0.1] * m, [0.9] * m,
                        0.1, u, 200)
    total += numpy_steps
  rate_np = total / (time.perf_counter() - t)
  out["numpy"] = {"agents_timed": numpy_agents, "steps_each": numpy_steps,
                  "agent_steps_per_s": rate_np}
  out.setdefault("all_devices", out["one_device"])
  for name in ("one_device", "all_devices"):
    out[name]["speedup_vs_numpy"] = out[name]["agent_steps_per_s"] / rate_np
  log(f"  Python/NumPy loop: {rate_np / 1e3:.1f} k agent-steps/s")
  return out


def main(args) -> int:
  quick = args.quick
  started = dt.datetime.now(dt.timezone.utc)
  t0 = time.perf_counter()
  info = results.device_info()
  print(f"bench tabular on {info['platform']} ({info['kind']}, {info['count']} device(s)), "
        f"{started:%Y-%m-%d}")
  report = {"date": f"{started:%Y-%m-%d}", "device": info}
  n_etas = args.qvi_etas or (500 if quick else 10_000)
  report["qvi"] = bench_qvi(n_etas=n_etas, n_numpy=min(n_etas, 50 if quick else 10_000))
  grid = dict(seeds=args.seeds or (8 if quick else 64), n_eta=args.etas or (8 if quick else 64),
              n_steps=args.steps or (1000 if quick else 10_000),
              numpy_agents=2 if quick else 8, numpy_steps=500 if quick else 5_000)
  report["learning"] = [bench_learning(m, **grid) for m in ("sql", "softdmp_sep")]
  report["wall_s"] = time.perf_counter() - t0
  q = report["qvi"]
  print("\n| benchmark | JAX, 1 device | JAX, all devices | baseline | ratio (all devices) |")
  print("|---|---|---|---|---|")
  print(f"| QVI chain, {q['n_etas']} etas | {q['one_device']['run_s'] * 1e3:.1f} ms | "
        f"{q['all_devices']['run_s'] * 1e3:.1f} ms | {q['numpy']['loop_s']:.1f} s | "
        f"{q['all_devices']['speedup_vs_numpy']:.0f}x |")
  for b in report["learning"]:
    print(f"| {b['method']} {b['agents']} agents | "
          f"{b['one_device']['agent_steps_per_s'] / 1e6:.2f} M steps/s | "
          f"{b['all_devices']['agent_steps_per_s'] / 1e6:.2f} M steps/s | "
          f"{b['numpy']['agent_steps_per_s'] / 1e3:.1f} k steps/s | "
          f"{b['all_devices']['speedup_vs_numpy']:.0f}x |")
  if args.out:
    path = pathlib.Path(args.out)
    results.save_json(path, report)
    print(f"wrote {path}")
  return 0
