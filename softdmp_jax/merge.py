"""Merge finished maze sweeps into one results folder (`softdmp merge`).

Two merges, in turn; each configuration is a [[run]] entry, known by its label:
- seeds: each configuration's agents, from whichever folders hold it, become one seed range.
  A grid of 5 seeds and a later run of it with `learning.first_seed=5` are the seeds 0..9
  of one 10-seed grid: seed j's key is fold_in(key(seed), j) whatever the run's size
  (random.sweep_seed_keys). Its parts must differ in nothing but their seed range, their
  checkpoint cadence and the experiment's name (which change no result), and the ranges must
  tile without a gap or an overlap. The folders' [[run]] lists may differ: SQL 30 run beside
  SQL 3 for seeds 0-2 and alone for seeds 3-9 is one ten-seed SQL 30.
- configurations: then the configurations, over one seed range and the same program (env
  and learning alike), are one sweep of them all: seed j of each has the same key (its
  initial networks and exploration draws), whatever else its batch held, so the report's
  comparisons, paired by seed, hold across them (DQN run today, SQL yesterday). Bit for bit
  an agent may differ with its batch's size (XLA's reductions), as two runs of one sweep on
  other hardware do. `runs` keeps only some configurations (those at ten seeds where others
  have three), `seeds` only some seeds.
Every run must have finished. The agents are laid out as one sweep would (configuration
after configuration, in the order the folders first name them, seeds in order within one)
and the report is drawn.
"""
from __future__ import annotations

import datetime as dt
import json
import pathlib
import time

import numpy as np

from softdmp_jax import results
from softdmp_jax.results import EPISODE_FIELDS
from softdmp_jax.spec import completed
from softdmp_jax.sweeps import redraw

# agents.npz's per-episode records, [agents, max_episodes]
RECORD_FIELDS = tuple(k for k in EPISODE_FIELDS if k != "count")

# [learning] keys that name a run's seed range, its checkpoints or how many of its episodes
# it records, not what it computes (the record keeps the first max_episodes episodes: a
# merge keeps the fewest any part kept, as a run with that cap would have)
SEED_RANGE_KEYS = ("seeds", "first_seed", "checkpoint_every", "keep_checkpoint",
                   "max_episodes")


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
  if (folder / "params.npz").is_file():  # merged as the agents' fields are, agent by agent
    with np.load(folder / "params.npz") as f:
      if results.params_rows(f) is None:  # a file that kept only some agents does not merge
        agents.update({k: f[k] for k in f.files})
  return cfg, manifest, agents


def _program(cfg: dict) -> dict:
  """The config without its seed range: what two mergeable runs must share (a key the file
  lacks counts as the value every run without it had: spec.completed)."""
  cfg = completed(cfg)
  learning = {k: v for k, v in cfg["learning"].items() if k not in SEED_RANGE_KEYS}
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


def _parts(folders) -> tuple[list[tuple], dict]:
  """(first seed, seeds, folder, config, manifest, agents) of each finished folder, each
  keeping as many episodes per agent as the one that records fewest, and {folder: [lines]}
  for each part whose record that cuts (the merged summary would otherwise read as if it
  were the part's own) or whose missing parameters leave the merge without any."""
  if len(folders) < 2:
    raise MergeError("merge needs at least two results folders")
  parts = []
  for folder in map(pathlib.Path, folders):
    cfg, manifest, agents = _load(folder)
    try:
      first = cfg["learning"].get("first_seed", 0)  # a config without the key starts at seed 0
      parts.append((first, cfg["learning"]["seeds"], folder, cfg, manifest, agents))
    except (KeyError, TypeError, AttributeError) as err:
      raise MergeError(f"{folder}/config.json lacks learning.seeds ({err})") from None
  # the agents' parameters merge only where every part has them (older folders have none)
  has_params = [any(k.startswith(results.PARAMS_PREFIX) for k in p[5]) for p in parts]
  notes: dict = {}
  if not all(has_params):
    parts = [p[:5] + ({k: v for k, v in p[5].items()
                       if not k.startswith(results.PARAMS_PREFIX)},) for p in parts]
    for p, has in zip(parts, has_params, strict=True):  # `softdmp rollout` needs them
      if not has:
        notes[p[2]] = [f"{p[2]} has no params.npz of every agent, so the merged folder keeps "
                       "no agent's parameters"]
  for p in parts:
    done, n_steps = p[4].get("timing", {}).get("steps_done"), p[3]["learning"].get("n_steps")
    if done != n_steps:
      raise MergeError(f"{p[2]}: ran {done} of {n_steps} steps; only finished runs merge")
    wrong = [k for k, v in p[5].items() if v.ndim == 0 or v.shape[0] != len(p[3]["run"]) * p[1]]
    if "labels" not in p[5] or wrong:
      raise MergeError(f"{p[2]}/agents.npz does not hold {len(p[3]['run'])} configurations x "
                       f"{p[1]} seeds ({', '.join(wrong) or 'no labels'})")
  cap = min(p[3]["learning"]["max_episodes"] for p in parts)
  for p in parts:
    if p[3]["learning"]["max_episodes"] > cap and "count" in p[5]:
      notes.setdefault(p[2], []).append(
          f"{p[2]} records up to {p[3]['learning']['max_episodes']} episodes per agent: the "
          f"merge keeps the first {cap}, the fewest a part records"
          f" ({int((p[5]['count'] > cap).sum())} of its agents finished more)")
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
  return parts, notes


def _configurations(part: tuple) -> list[tuple]:
  """The part as one part per configuration ([[run]] entry), each holding its agents."""
  first, n, folder, cfg, manifest, agents = part
  runs = cfg["run"]
  return [(first, n, folder, {**cfg, "run": [run]}, manifest,
           {k: v.reshape(len(runs), n, *v.shape[1:])[i] for k, v in agents.items()})
          for i, run in enumerate(runs)]


def _one_configuration(cfg: dict) -> dict:
  """What the seed ranges of one configuration must share: its [[run]] entry and the program,
  not the seed range, the checkpoints or the experiment's name and description."""
  return {k: v for k, v in _program(cfg).items() if k != "experiment"}


def _seed_merge(label: str, parts) -> tuple:
  """One configuration's parts (one [[run]] entry each) as one part of all their seeds."""
  parts = sorted(parts, key=lambda p: p[0])
  base = parts[0]
  for p in parts[1:]:
    why = results.first_difference(_one_configuration(base[3]), _one_configuration(p[3]))
    if why:
      raise MergeError(f"{label!r} in {base[2]} and {p[2]} is not one configuration: {why}")
  for a, b in zip(parts, parts[1:]):
    if b[0] != a[0] + a[1]:
      kind = "overlap" if b[0] < a[0] + a[1] else "leave a gap"
      raise MergeError(f"the seed ranges {a[0]}..{a[0] + a[1] - 1} ({a[2]}) and "
                       f"{b[0]}..{b[0] + b[1] - 1} ({b[2]}) of {label!r} {kind}; merge needs "
                       "consecutive ranges (learning.first_seed)")
  seeds = sum(p[1] for p in parts)
  cfg = {**base[3], "learning": {**base[3]["learning"], "seeds": seeds,
                                 "first_seed": base[0]}}
  agents = {k: np.concatenate([p[5][k] for p in parts]) for k in base[5]}
  folder = " + ".join(str(p[2]) for p in parts)
  return base[0], seeds, folder, cfg, base[4], agents


def _without_runs(cfg: dict) -> dict:
  """The program configurations share: the config without its [[run]] entries, its
  checkpoint cadence and its experiment's name and description (labels, not the program)."""
  program = _program(cfg)
  program["learning"] = {**program["learning"], "seeds": cfg["learning"]["seeds"],
                         "first_seed": cfg["learning"].get("first_seed", 0)}
  return {k: v for k, v in program.items() if k not in ("run", "experiment")}


def _config_merge(groups) -> tuple[dict, dict]:
  """The configurations (one part each, all seeds) as one sweep of them all."""
  base = groups[0]
  for g in groups[1:]:
    why = results.first_difference(_without_runs(base[3]), _without_runs(g[3]))
    if why:
      raise MergeError(f"{base[2]} and {g[2]} run other configurations of different programs "
                       f"or seeds: {why}")
  merged = {k: np.concatenate([g[5][k] for g in groups]) for k in base[5]}
  return {**base[3], "run": [g[3]["run"][0] for g in groups]}, merged


def merge(folders: list, out_dir, seeds: tuple[int, int] | None = None,
          runs: list[str] | None = None, log=print) -> pathlib.Path:
  """Merge finished maze sweeps into out_dir (the module's docstring): each configuration's
  seed ranges, from whichever folders hold it, then the configurations side by side, which
  must then share one seed range. With `runs` (labels), only those configurations, in that
  order; with `seeds` (lo, hi), only the seeds lo..hi-1 of each (configurations run at 10
  seeds beside others at 5). Writes config.json, agents.npz (and params.npz where every part
  has one) and manifest.json naming the parts, then summary, claims and figures by
  sweeps.redraw. Raises MergeError naming the
  first reason it cannot."""
  t, started = time.perf_counter(), dt.datetime.now(dt.timezone.utc)
  out_dir = pathlib.Path(out_dir)
  if out_dir.exists() and any(out_dir.iterdir()):
    raise MergeError(f"{out_dir}: exists and is not empty; merge into a new folder")
  parts, notes = _parts(folders)
  by_label: dict[str, list] = {}
  for part in parts:
    for one in _configurations(part):
      by_label.setdefault(one[3]["run"][0]["label"], []).append(one)
  if runs is not None:
    unknown = [x for x in runs if x not in by_label]
    if unknown:
      raise MergeError(f"--run {unknown[0]!r}: no such configuration in these folders "
                       f"(there are {', '.join(map(repr, by_label))})")
    by_label = {x: by_label[x] for x in dict.fromkeys(runs)}
  groups = [_seed_merge(label, ones) for label, ones in by_label.items()]
  if seeds is not None:
    groups = [_only_seeds(g, *seeds) for g in groups]
  cfg, merged = _config_merge(groups)
  # named as a sweep's folder is (results/NAME/), the figures' titles with it
  cfg = {**cfg, "experiment": {**cfg["experiment"], "name": out_dir.name}}
  n, lo = cfg["learning"]["seeds"], cfg["learning"]["first_seed"]
  used = [(p, [r["label"] for r in p[3]["run"] if r["label"] in by_label]) for p in parts]
  used = [(p, labels) for p, labels in used if labels]  # --run may leave a folder out
  what = (f"merged {len(groups)} configurations x {n} seeds from {len(used)} runs "
          f"(seeds {lo}..{lo + n - 1})")
  out_dir.mkdir(parents=True, exist_ok=True)
  results.save_json(out_dir / "config.json", cfg)
  merged, params = results.split_params(merged)
  results.save_npz(out_dir / "agents.npz", **merged)
  if params:
    results.save_npz(out_dir / "params.npz", **params)
  # wall_time_s is the merge's own; each part's manifest keeps its run's
  extra = {"merged_from": [{"folder": str(p[2]), "first_seed": p[0], "seeds": p[1],
                            "runs": labels, "manifest": p[4]} for p, labels in used],
           "timing": {"steps_done": cfg["learning"]["n_steps"],
                      "agents": len(merged["labels"])}}
  results.save_json(out_dir / "manifest.json",
                    results.manifest(started, time.perf_counter() - t, extra))
  log(f"{what} into {out_dir}/")
  for p, _ in used:
    for line in notes.get(p[2], ()):
      log(f"  note: {line}")
  redraw(out_dir, log=log)
  return out_dir
