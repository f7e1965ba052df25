"""Shared fixtures, and the speed marker.

`slow` marks the subprocess (kill / resume / multi-process), forced multi-device and
notebook tests, and those whose programs take more than about 30 s to compile on 2 CPU cores
(the smoke maze sweep, several-maze and fixed-loop physics, the learner's longer wiring
checks): `pytest -m "not slow"` is the edit loop, the whole suite is what CI runs.
Results folders are generated here in a temporary directory, never read from docs/results/.
"""
from __future__ import annotations

import dataclasses
import os
import pathlib
import shutil
import tempfile

# One persistent XLA cache per test run, inherited by the processes the slow tests start: a
# program that several tests (and their subprocesses) build, such as the smoke maze sweep's
# chunk, compiles once. Set before jax is imported; a cache the user set is kept.
_OWN_CACHE = None
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
  _OWN_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="softdmp-xla-")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
# XLA's CPU backend at LLVM optimisation level 1, below XLA's default, and with its loop
# fusions emitted by the classic emitters rather than the newer MLIR fusion emitters: the suite's
# time is mostly compiling, and on 2 cores the smoke sweep compiles in 16.9 s with both flags,
# 21.9 s with the level alone and 35 s with neither, while its step (11.2 ms) is the level's
# alone; the fixed-trip solver test takes 36 s instead of 65. Every test compares programs
# built under the same flags, or numbers to a tolerance; a flag the user set is kept.
SUITE_XLA_FLAGS = {"xla_backend_optimization_level": "1", "xla_cpu_use_fusion_emitters": "false"}
_user_flags = os.environ.get("XLA_FLAGS", "")
os.environ["XLA_FLAGS"] = " ".join(
    [_user_flags] + [f"--{k}={v}" for k, v in SUITE_XLA_FLAGS.items() if k not in _user_flags]
).strip()

import numpy as np
import pytest

from softdmp_jax import results
from softdmp_jax.analysis import report
from softdmp_jax.config import build_spec, load_config, load_spec
from softdmp_jax.policies import is_maxpain
from softdmp_jax.spec import Run, Seeds, Spec


def pytest_collection_modifyitems(items):
  """Slow tests that share no module- or class-scoped fixture run first, so that the two
  workers (pytest-xdist hands out the collection in order) end on short tests rather than
  one of them on a two-minute one; the others keep their module's order, in which such a
  fixture is built once."""
  def alone(item) -> bool:
    defs = getattr(item, "_fixtureinfo", None)
    shared = defs is not None and any(d[-1].scope in ("package", "module", "class")
                                      for d in defs.name2fixturedefs.values())
    return item.get_closest_marker("slow") is not None and not shared
  items.sort(key=lambda item: not alone(item))  # stable: each group keeps its order


def pytest_sessionfinish():
  if _OWN_CACHE:  # the cache this run made, not one the user set
    shutil.rmtree(_OWN_CACHE, ignore_errors=True)


def subprocess_env(host_devices: int | None = None, **extra: str) -> dict:
  """The environment of a process a test starts: this run's XLA cache and compiler level,
  `host_devices` forced CPU devices (None: the process picks its own count), and `extra`."""
  flags = [f for f in os.environ.get("XLA_FLAGS", "").split()
           if not f.startswith("--xla_force_host_platform_device_count")]
  if host_devices is not None:
    flags.append(f"--xla_force_host_platform_device_count={host_devices}")
  return dict(os.environ, XLA_FLAGS=" ".join(flags), **extra)


def analysis_spec(runs: list[dict], max_episodes: int, seeds: int, first_seed: int = 0) -> Spec:
  """The shipped tmaze sweep's Spec with other [[run]]s (as a config's dicts), record length
  and seeds: the fields the analysis reads of a sweep, for tests that build its arrays."""
  base = load_spec("tmaze")
  return dataclasses.replace(base, runs=tuple(Run(**r) for r in runs),
                             learner=dataclasses.replace(base.learner, max_episodes=max_episodes),
                             seeds=Seeds(seeds, base.seeds.root, first_seed))


def synthetic_agents(cfg: dict, rng: np.random.Generator) -> dict:
  """Every agent of a maze sweep's grid (run x seed, as a sweep lays them out) with episodes
  drawn from a learning-curve model: lengths and wall contacts fall and the goal is found
  more often as episodes go on, each configuration at its own level, and SQL at eta = 0 (a
  random walk) longer and in contact more, as the paper reports. The arrays have the names,
  shapes and types a sweep writes (results.EPISODE_FIELDS, DIAG_FIELDS)."""
  seeds, cap = cfg["learning"]["seeds"], cfg["learning"]["max_episodes"]
  n_steps = cfg["learning"]["n_steps"]
  out = {k: [] for k in ("labels", "steps", "loss", "replay_added", *results.EPISODE_FIELDS,
                         *results.DIAG_FIELDS)}
  e = np.arange(cap)
  for run in cfg["run"]:
    random_walk = run["method"] == "sql" and run["eta"] == 0.0
    level = 2.0 if random_walk else rng.uniform(0.8, 1.2)
    sep = run["method"] == "softdmp_sep"
    for _ in range(seeds):
      count = int(rng.integers(cap // 2, cap))
      shape = (0.3 + 0.7 * np.exp(-e / (cap / 6))) * level
      length = np.maximum(1, 150 * shape + rng.normal(0, 10, cap)).astype(np.int32)
      collisions = rng.poisson(10 * shape).astype(np.int32)
      success = rng.random(cap) < np.clip(1.2 - shape, 0.0, 1.0)
      live = e < count
      out["labels"].append(run["label"])
      out["steps"].append(n_steps)
      out["loss"].append(rng.uniform(0, 1, 2).astype(np.float32))
      out["replay_added"].append(np.array([n_steps // 2, n_steps // 2] if sep else
                                          [n_steps, 0], np.int32))
      out["length"].append(np.where(live, length, 0))
      out["collisions"].append(np.where(live, collisions, 0))
      out["ret"].append(np.where(live, 5.0 * success - 0.5 * collisions, 0).astype(np.float32))
      out["success"].append(live & success)
      out["bumps"].append(np.where(live, collisions // 2, 0))
      out["count"].append(count)
      maxpain = is_maxpain(run["method"])
      out["updates"].append(np.array([n_steps, n_steps if maxpain else 0], np.int32))
      out["acted_plus"].append(int(rng.integers(0, n_steps)) if maxpain else 0)
      out["value_sum"].append(rng.uniform(0, 1000, (2, 2)).astype(np.float32))
      out["value_n"].append(np.array([n_steps - 100, 100], np.int32))
      quarter = n_steps // 4
      out["tail_updates"].append(out["updates"][-1] // 4)
      out["tail_acted_plus"].append(out["acted_plus"][-1] // 4)
      out["tail_value_sum"].append(out["value_sum"][-1] / 4)
      out["tail_value_n"].append(np.array([quarter - 10, 10], np.int32))
      out["tail_added"].append(out["replay_added"][-1] // 4)
      out["tail_from"].append(n_steps - quarter)
  return {k: np.asarray(v) for k, v in out.items()}


@pytest.fixture(scope="package")
def tmaze_sweep(tmp_path_factory) -> pathlib.Path:
  """A finished T-maze sweep's results folder (the shipped tmaze config: 17 configurations
  x 5 seeds) with synthetic episodes, written as a sweep writes it: config.json,
  manifest.json, agents.npz, then summary.csv, seeds.csv, claims.csv and the figures from
  report.draw_report. Tests copy it before changing anything."""
  cfg = load_config("tmaze", ["learning.max_episodes=120"])
  folder = tmp_path_factory.mktemp("results") / "tmaze"
  folder.mkdir()
  agents = synthetic_agents(cfg, np.random.default_rng(0))
  results.save_json(folder / "config.json", cfg)
  steps = cfg["learning"]["n_steps"]
  results.save_json(folder / "manifest.json", {"timing": {"steps_done": steps}})
  results.save_npz(folder / "agents.npz", **agents)
  report.draw_report(build_spec(cfg), "tmaze", folder, agents, steps, False,
                     log=lambda *_: None)
  return folder
