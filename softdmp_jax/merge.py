"""Merge finished maze sweeps into one results folder (`softdmp merge`).

Two kinds of merge, told apart by the runs:
- seeds: a grid of 5 seeds, and a later run of the same config with `learning.first_seed=5`,
  are the seeds 0..9 of one 10-seed grid: seed j's key is fold_in(key(seed), j) whatever the
  run's size (random.sweep_seed_keys). The runs must differ in nothing but their seed range
  (and checkpoint cadence, which changes no result), and the ranges must tile without a gap
  or an overlap.
- configurations: sweeps of other [[run]] entries over the same seeds and the same program
  (env and learning alike) are one sweep of all their configurations: seed j of each has
  the same key (its initial networks and exploration draws), whatever else its batch held,
  so the report's comparisons, paired by seed, hold across them (DQN run today, SQL
  yesterday). Bit for bit an agent may differ with its batch's size (XLA's reductions), as
  two runs of one sweep on other hardware do.
Every run must have finished. The agents are laid out as one sweep would (configuration
after configuration, seeds in order within one) and the report is drawn.
"""
from __future__ import annotations

import datetime as dt
import json
import pathlib
import time

import numpy as np

from softdmp_jax import results
from softdmp_jax.config import first_difference
from softdmp_jax.report import EPISODE_FIELDS, redraw

# agents.npz's per-episode records, [agents, max_episodes]
RECORD_FIELDS = tuple(k for k in EPISODE_FIELDS if k != "count")

# [learning] keys that name a run's seed range, its checkpoints or how many of its episodes
# it records, not what it computes (the record keeps the first max_episodes episodes: a
# merge keeps the fewest any part kept, as a run with that cap would have)
SEED_RANGE_KEYS = ("seeds", "first_seed", "checkpoint_every", "max_episodes")


class MergeError(ValueError):
  """Runs that cannot be merged, with the reason."""


def _load(folder: pathlib.Path) -> tuple[dict, dict, dict]:
  if (folder / "agents.partial.npz").is_file() and not (folder / "agents.npz").is_file():
    raise MergeError(f"{folder}: an interrupted run (agents.partial.npz); finish it with "
                     "--resume before merging")
  paths = [folder / n for n in ("config.json", "manifest.json", "agents.npz")]
  missing = [p.name for p in paths if not p.is_file()]
  if missing:
    raise MergeError(f"{folder}: no {missing[0]}: not a finished maze sweep's folder")
  cfg, manifest = (json.loads(p.read_text()) for p in paths[:2])
  if cfg.get("experiment", {}).get("kind") != "maze_learning":
    raise MergeError(f"{folder}: not a maze_learning sweep")
  with np.load(paths[2]) as f:
    agents = {k: f[k] for k in f.files}
  return cfg, manifest, agents


# [learning] keys added after results were committed, with the value every run before them
# had: a config written before the key counts as having it (not as a different program)
ADDED_LATER = {"updates_per_step": 1}


def _program(cfg: dict) -> dict:
  """The config without its seed range: what two mergeable runs must share."""
  learning = {k: v for k, v in {**ADDED_LATER, **cfg["learning"]}.items()
              if k not in SEED_RANGE_KEYS}
  return {**cfg, "learning": learning}


def parse_seed_range(text: str) -> tuple[int, int]:
  """"0..4" -> (0, 5): the seeds lo..hi, both included."""
  try:
    lo, hi = (int(x) for x in text.split(".."))
  except ValueError:
    raise MergeError(f"--seeds {text!r}: give a range of seeds as LO..HI (0..4)") from None
  if not 0 <= lo <= hi:
    raise MergeError(f"--seeds {text!r}: need 0 <= LO <= HI")
  return lo, hi + 1


def _only_seeds(part: tuple, lo: int, hi: int) -> tuple:
  """The part restricted to seeds lo..hi-1, as a run of those seeds would have written it."""
  first, n, folder, cfg, manifest, agents = part
  if lo < first or hi > first + n:
    raise MergeError(f"{folder} holds seeds {first}..{first + n - 1}, not all of "
                     f"{lo}..{hi - 1}")
  runs = len(cfg["run"])
  agents = {k: v.reshape(runs, n, *v.shape[1:])[:, lo - first:hi - first]
            .reshape(-1, *v.shape[1:]) for k, v in agents.items()}
  cfg = {**cfg, "learning": {**cfg["learning"], "seeds": hi - lo, "first_seed": lo}}
  return lo, hi - lo, folder, cfg, manifest, agents


def _first_episodes(part: tuple, cap: int) -> tuple:
  """The part with only the first `cap` episodes of each agent recorded (count unchanged)."""
  first, n, folder, cfg, manifest, agents = part
  if cfg["learning"]["max_episodes"] == cap:
    return part
  agents = {k: v[:, :cap] if k in RECORD_FIELDS else v for k, v in agents.items()}
  cfg = {**cfg, "learning": {**cfg["learning"], "max_episodes": cap}}
  return first, n, folder, cfg, manifest, agents


def _parts(folders, seeds: tuple[int, int] | None = None) -> list[tuple]:
  """(first seed, seeds, folder, config, manifest, agents) of each finished folder, only the
  seeds lo..hi-1 of each if `seeds` is (lo, hi)."""
  if len(folders) < 2:
    raise MergeError("merge needs at least two results folders")
  parts = []
  for folder in map(pathlib.Path, folders):
    cfg, manifest, agents = _load(folder)
    try:
      first = cfg["learning"].get("first_seed", 0)  # older configs predate the key: seed 0..
      parts.append((first, cfg["learning"]["seeds"], folder, cfg, manifest, agents))
    except (KeyError, TypeError, AttributeError) as err:
      raise MergeError(f"{folder}/config.json lacks learning.seeds ({err})") from None
  for p in parts:
    done, n_steps = p[4].get("timing", {}).get("steps_done"), p[3]["learning"].get("n_steps")
    if done != n_steps:
      raise MergeError(f"{p[2]}: ran {done} of {n_steps} steps; only finished runs merge")
    wrong = [k for k, v in p[5].items() if v.ndim == 0 or v.shape[0] != len(p[3]["run"]) * p[1]]
    if "labels" not in p[5] or wrong:
      raise MergeError(f"{p[2]}/agents.npz does not hold {len(p[3]['run'])} configurations x "
                       f"{p[1]} seeds ({', '.join(wrong) or 'no labels'})")
  if seeds is not None:
    parts = [_only_seeds(p, *seeds) for p in parts]
  cap = min(p[3]["learning"]["max_episodes"] for p in parts)
  parts = [_first_episodes(p, cap) for p in parts]
  base = parts[0]
  for p in parts[1:]:
    if set(p[5]) != set(base[5]):
      raise MergeError(f"{base[2]} and {p[2]} hold different arrays in agents.npz "
                       f"({sorted(set(base[5]) ^ set(p[5]))})")
    for k in base[5]:
      if p[5][k].shape[1:] != base[5][k].shape[1:]:
        raise MergeError(f"agents.npz's {k} has other shapes in {base[2]} and {p[2]} "
                         f"({base[5][k].shape[1:]} against {p[5][k].shape[1:]})")
  return parts


def _seed_merge(parts) -> tuple[dict, dict, str]:
  parts = sorted(parts, key=lambda p: p[0])
  base = parts[0]
  for p in parts[1:]:
    why = first_difference(_program(base[3]), _program(p[3]))
    if why:
      raise MergeError(f"{base[2]} and {p[2]} are not one config: {why}")
  for a, b in zip(parts, parts[1:]):
    if b[0] != a[0] + a[1]:
      kind = "overlap" if b[0] < a[0] + a[1] else "leave a gap"
      raise MergeError(f"the seed ranges {a[0]}..{a[0] + a[1] - 1} ({a[2]}) and "
                       f"{b[0]}..{b[0] + b[1] - 1} ({b[2]}) {kind}; merge needs consecutive "
                       "ranges (learning.first_seed)")
  n_runs = len(base[3]["run"])

  def by_run(x: np.ndarray, seeds: int) -> np.ndarray:
    return x.reshape(n_runs, seeds, *x.shape[1:])

  merged = {}
  for k in base[5]:
    m = np.concatenate([by_run(p[5][k], p[1]) for p in parts], axis=1)
    merged[k] = m.reshape(-1, *m.shape[2:])
  seeds = sum(p[1] for p in parts)
  cfg = {**base[3], "learning": {**base[3]["learning"], "seeds": seeds,
                                 "first_seed": base[0]}}
  return cfg, merged, (f"merged seeds {base[0]}..{base[0] + seeds - 1} of "
                       f"{cfg['experiment']['name']} from {len(parts)} runs")


def _without_runs(cfg: dict) -> dict:
  """The program configurations share: the config without its [[run]] entries, its
  checkpoint cadence and its experiment's name and description (labels, not the program)."""
  program = _program(cfg)
  program["learning"] = {**program["learning"], "seeds": cfg["learning"]["seeds"],
                         "first_seed": cfg["learning"].get("first_seed", 0)}
  return {k: v for k, v in program.items() if k not in ("run", "experiment")}


def _config_merge(parts) -> tuple[dict, dict, str]:
  base = parts[0]
  for p in parts[1:]:
    why = first_difference(_without_runs(base[3]), _without_runs(p[3]))
    if why:
      raise MergeError(f"{base[2]} and {p[2]} run other configurations of different programs "
                       f"or seeds: {why}")
  labels = [r["label"] for p in parts for r in p[3]["run"]]
  twice = sorted({x for x in labels if labels.count(x) > 1})
  if twice:
    raise MergeError(f"the configuration {twice[0]!r} is in more than one folder; merge "
                     "either one config's seed ranges or distinct configurations")
  merged = {k: np.concatenate([p[5][k] for p in parts]) for k in base[5]}
  cfg = {**base[3], "run": [r for p in parts for r in p[3]["run"]]}
  return cfg, merged, (f"merged {len(labels)} configurations x {base[1]} seeds from "
                       f"{len(parts)} runs")


def merge(folders: list, out_dir, seeds: tuple[int, int] | None = None,
          log=print) -> pathlib.Path:
  """Merge finished maze sweeps into out_dir: the seed ranges of one config, or distinct
  configurations over the same seeds (the module's docstring); with `seeds` (lo, hi), only
  the seeds lo..hi-1 of each (configurations run at 10 seeds beside others at 5). Writes
  config.json,
  agents.npz and manifest.json naming the parts, then summary, claims and figures by
  report.redraw. Raises MergeError naming the first reason it cannot."""
  t, started = time.perf_counter(), dt.datetime.now(dt.timezone.utc)
  out_dir = pathlib.Path(out_dir)
  if out_dir.exists() and any(out_dir.iterdir()):
    raise MergeError(f"{out_dir}: exists and is not empty; merge into a new folder")
  parts = _parts(folders, seeds)
  same_runs = all(p[3]["run"] == parts[0][3]["run"] for p in parts)
  cfg, merged, what = (_seed_merge if same_runs else _config_merge)(parts)
  out_dir.mkdir(parents=True, exist_ok=True)
  results.save_json(out_dir / "config.json", cfg)
  results.save_npz(out_dir / "agents.npz", **merged)
  # wall_time_s is the merge's own; each part's manifest keeps its run's
  extra = {"merged_from": [{"folder": str(p[2]), "first_seed": p[0], "seeds": p[1],
                            "runs": [r["label"] for r in p[3]["run"]], "manifest": p[4]}
                           for p in parts],
           "timing": {"steps_done": cfg["learning"]["n_steps"],
                      "agents": len(merged["labels"])}}
  results.save_json(out_dir / "manifest.json",
                    results.manifest(started, time.perf_counter() - t, extra))
  log(f"{what} into {out_dir}/")
  redraw(out_dir, log=log)
  return out_dir
