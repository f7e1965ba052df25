"""Markdown tables of finished maze sweeps, read from the files a sweep writes: one table of
configurations per results folder (summary.csv) and one of the paper's claims across folders
(claims.csv's VERDICT rows), and one of what the MaxPain agents acted on per folder (seeds.csv),
for a report that quotes its numbers from the files rather than by hand. `softdmp table
FOLDER...` prints them."""
from __future__ import annotations

import csv
import json
import pathlib

import numpy as np

from softdmp_jax import results
from softdmp_jax.analysis import stats
from softdmp_jax.analysis.claims import CLAIM_NAMES
from softdmp_jax.spec import completed

# summary.csv's columns that the configuration table reads (summaries.summarize writes them)
SUMMARY_COLUMNS = ("label", "seeds", "episodes_mean", "success_own_last_quarter",
                   "success_own_ci95", "step_length_last_quarter", "collisions_last_quarter",
                   "success_still_rising", "untrained_seeds", "seeds_past_record",
                   "seeds_at_zero_success")
CLAIM_COLUMNS = ("claim", "comparison", "outcome", "evidence", "detail")


class TableError(ValueError):
  """A folder whose files the tables cannot read, with the reason."""


def _rows(folder: pathlib.Path, name: str, columns: tuple[str, ...]) -> list[dict]:
  path = folder / name
  if not path.is_file():
    raise TableError(f"{folder}: no {name} (a finished maze sweep writes one; "
                     "`softdmp redraw` rebuilds it from agents.npz)")
  with open(path, newline="") as f:
    rows = list(csv.DictReader(f))
  missing = [c for c in columns if rows and c not in rows[0]]
  if not rows or missing:
    raise TableError(f"{path}: " + (f"no column {missing[0]!r}: not a maze sweep's, or "
                                    "an older version's (`softdmp redraw` rewrites a maze "
                                    "sweep's)" if rows else "no rows"))
  return rows


def _agents_path(folder: pathlib.Path) -> pathlib.Path:
  """The folder's agents.npz, or an interrupted run's agents.partial.npz."""
  path = next((folder / n for n in ("agents.npz", "agents.partial.npz")
               if (folder / n).is_file()), None)
  if path is None:
    raise TableError(f"{folder}: no agents.npz beside summary.csv (nor agents.partial.npz)")
  return path


def _check_current(folder: pathlib.Path, rows: list[dict]) -> None:
  """summary.csv is derived from agents.npz: its configurations, seeds and episode counts
  must be those of the agents beside it, else it is stale (a merge or rerun not redrawn)."""
  path = _agents_path(folder)
  with np.load(path) as f:
    labels, count = f["labels"].astype(str), f["count"]
  ours = {r["label"]: (int(r["seeds"]), float(r["episodes_mean"])) for r in rows}
  theirs = {x: (int((labels == x).sum()), float(count[labels == x].mean()))
            for x in dict.fromkeys(labels)}
  for label in dict.fromkeys([*ours, *theirs]):
    a, b = ours.get(label), theirs.get(label)
    if a is None or b is None or a[0] != b[0] or abs(a[1] - b[1]) > 1e-6 * max(1.0, b[1]):
      raise TableError(f"{folder}: summary.csv is not that of {path.name} ({label!r}: "
                       f"{'absent' if a is None else f'{a[0]} seeds, {a[1]:.1f} episodes'} "
                       f"against {'absent' if b is None else f'{b[0]} seeds, {b[1]:.1f}'}); "
                       "`softdmp redraw` rebuilds it")


def _flags(row: dict) -> str:
  """Why a configuration's numbers need a second look: still rising by the rise test, a
  module that never trained, seeds past the episode record, seeds that did not reach the
  goal once in their own last quarter."""
  flags = []
  if row["success_still_rising"] == "True":
    flags.append("still rising")
  for column, what in (("untrained_seeds", "untrained"), ("seeds_past_record", "past record"),
                       ("seeds_at_zero_success", "at 0 success")):
    n = int(float(row[column] or 0))
    if n:
      flags.append(f"{n} seed{'s' * (n > 1)} {what}")
  return ", ".join(flags)


def configuration_table(folder) -> str:
  """Per configuration of the sweep in `folder`: success over each agent's own last quarter
  (mean over seeds [95% t interval]), steps and collision steps per episode over the last
  quarter of the episodes every seed has, and its flags; the best success in bold."""
  folder = pathlib.Path(folder)
  rows = _rows(folder, "summary.csv", SUMMARY_COLUMNS)
  _check_current(folder, rows)
  best = max(float(r["success_own_last_quarter"]) for r in rows)
  lines = ["| configuration | success [95% CI] | steps | collisions | flags |",
           "|---|---|---|---|---|"]
  for r in rows:
    s = float(r["success_own_last_quarter"])
    success = f"{s:.2f} {r['success_own_ci95']}"
    if s == best:
      success = f"**{success}**"
    lines.append(f"| {r['label']} | {success} | {float(r['step_length_last_quarter']):.1f} | "
                 f"{float(r['collisions_last_quarter']):.1f} | {_flags(r)} |")
  return "\n".join(lines)


# seeds.csv's columns that the mechanism table reads (summaries.mechanism_of_seed)
MECHANISM_COLUMNS = ("label", "method", "window", "acting_plus_frac", "v_plus_free",
                     "v_plus_contact", "v_minus_abs_free", "v_minus_abs_contact")


def _mean_ratio(rows: list[dict], top: str, bottom: str) -> float:
  """The mean over rows of top / bottom, leaving out rows where either is undefined (an agent
  never in contact has no contact values); NaN if every row is."""
  ratios = [float(r[top]) / float(r[bottom]) for r in rows
            if r[top] not in ("", "nan") and r[bottom] not in ("", "nan")
            and float(r[bottom]) > 0]
  return float(np.mean(ratios)) if ratios else float("nan")


def mechanism_table(folder) -> str:
  """Per MaxPain configuration of the sweep in `folder`, what its agents acted on (seeds.csv,
  over each agent's last quarter where the run recorded one): the share of robot-steps acting
  from pi+ (mean over seeds, and the seeds' range), V+ over |V-| in free and in wall-contact
  states (the hard-max weight picks pi+ where it is >= 1), |V-| in contact over free (did Q-
  learn the walls), and softDMP-sep's share of transitions routed to the negative buffer
  (summary.csv). Empty when the sweep has no MaxPain configuration."""
  folder = pathlib.Path(folder)
  seeds = _rows(folder, "seeds.csv", MECHANISM_COLUMNS)
  summary = {r["label"]: r for r in _rows(folder, "summary.csv", SUMMARY_COLUMNS)}
  by_label = {}
  for r in seeds:
    if r["acting_plus_frac"] != "":
      by_label.setdefault(r["label"], []).append(r)
  if not by_label:
    return ""
  lines = [("| configuration | window | acting from pi+ (seeds' range) | V+ / \\|V-\\| free | "
            "V+ / \\|V-\\| contact | \\|V-\\| contact / free | to the negative buffer |"),
           "|---|---|---|---|---|---|---|"]
  for label, rs in by_label.items():
    plus = np.array([float(r["acting_plus_frac"]) for r in rs])
    free = _mean_ratio(rs, "v_plus_free", "v_minus_abs_free")
    contact = _mean_ratio(rs, "v_plus_contact", "v_minus_abs_contact")
    walls = _mean_ratio(rs, "v_minus_abs_contact", "v_minus_abs_free")
    windows = sorted({r["window"] for r in rs})
    # over the seeds' window: summary.csv has the share over the last quarter and the run
    column = "routed_negative_frac" + ("_last_quarter" if windows == ["last quarter"] else "")
    routed = summary.get(label, {}).get(column, "")
    lines.append(f"| {label} | {', '.join(windows)} | {plus.mean():.3f} ({plus.min():.3f}-"
                 f"{plus.max():.3f}) | {free:.2f} | {contact:.2f} | {walls:.2f} | "
                 f"{f'{float(routed):.3f}' if routed != '' else ''} |")
  return "\n".join(lines)


def _cell(verdicts: list[dict]) -> str:
  """One claim's verdict in one folder; claim 3 has one per method, its detail naming it
  ("sql: best eta here 0, ..."), and each is shown with its method ("sql: supported")."""
  words = [f"{v['detail'].split(':')[0]}: {v['outcome']}" if v["claim"] == "3" else v["outcome"]
           for v in verdicts]
  why = sorted({v["evidence"] for v in verdicts if v["evidence"] != "final"})
  return "; ".join(words) + (f" ({'; '.join(why)})" if why else "")


def verdict_table(folders) -> str:
  """The paper's claims (rows) against the sweeps in `folders` (columns, by folder name):
  each claim's verdict there, and why its evidence is provisional where it is."""
  folders = [pathlib.Path(f) for f in folders]
  verdicts = {}
  for folder in folders:
    for r in _rows(folder, "claims.csv", CLAIM_COLUMNS):
      if r["comparison"] == "VERDICT":
        verdicts.setdefault((folder, r["claim"]), []).append(r)
  claims = sorted({c for _, c in verdicts}, key=int)
  lines = ["| claim | " + " | ".join(f.name for f in folders) + " |",
           "|---|" + "---|" * len(folders)]
  for c in claims:
    cells = [_cell(verdicts[(f, c)]) if (f, c) in verdicts else "not judged" for f in folders]
    name = CLAIM_NAMES.get(int(c))
    lines.append(f"| {c}. {name} | " if name else f"| {c} | ")
    lines[-1] += " | ".join(cells) + " |"
  return "\n".join(lines)


# seeds.csv's per-agent metrics that paired_table compares, with their table names and digits
PAIRED_METRICS = (("success", "success_own_last_quarter", 2),
                  ("steps", "step_length_own_last_quarter", 1),
                  ("collisions", "collisions_own_last_quarter", 1))


def _config(folder: pathlib.Path) -> dict:
  path = folder / "config.json"
  if not path.is_file():
    raise TableError(f"{folder}: no config.json (a finished maze sweep writes one)")
  # a key the file predates reads as the value every run without it had, not as a difference
  return completed(json.loads(path.read_text()))


def _settings_apart(config_a: dict, config_b: dict) -> list[str]:
  """The settings (dotted path, with both values; "-" where a config lacks it) in which two
  sweeps' configs differ, other than their names."""
  show = lambda v: "-" if v is results.MISSING else (
      s if len(s := json.dumps(v)) <= 40 else s[:37] + "...")
  return [f"{path} ({show(x)} / {show(y)})"
          for path, x, y in results.config_differences(config_a, config_b)
          if path not in ("experiment.name", "experiment.description")]


def paired_table(a, b, methods=None) -> str:
  """Each configuration (by label; of `methods` only, if given) that the sweeps in folders `a`
  and `b` both ran, paired by seed: per metric the mean over their common seeds of a's agent
  minus b's, its 95% paired t interval and p-value (`stats.difference`), and Holm's correction
  over the configurations within the metric. Each agent's own last quarter of episodes.
  Pairing needs one root seed (`learning.seed`): seed j of both then starts from the same key
  (networks, exploration), so the difference is that of the settings the folders differ in,
  which the table names (from each folder's config.json).
  The flags count, per side, the paired agents that never reached the goal in their own last
  quarter or have a module that never trained: they are in the differences, not hidden."""
  a, b = pathlib.Path(a), pathlib.Path(b)
  config_a, config_b = _config(a), _config(b)
  root_a, root_b = config_a["learning"]["seed"], config_b["learning"]["seed"]
  if root_a != root_b:
    raise TableError(f"{a} and {b} ran from root seeds {root_a} and {root_b}: their seeds "
                     "are not paired")
  columns = ("label", "method", "seed", "untrained_module",
             *(c for _, c, _ in PAIRED_METRICS))
  per_seed = []
  for folder in (a, b):
    _check_current(folder, _rows(folder, "summary.csv", SUMMARY_COLUMNS))
    agents = {}
    for r in _rows(folder, "seeds.csv", columns):
      if not methods or r["method"] in methods:
        agents.setdefault(r["label"], {})[int(r["seed"])] = r
    per_seed.append(agents)
  labels = [x for x in per_seed[0] if x in per_seed[1]]
  if not labels:
    raise TableError(f"{a} and {b} share no configuration (label)"
                     + (f" of {', '.join(methods)}" if methods else ""))
  seeds = {x: sorted(set(per_seed[0][x]) & set(per_seed[1][x])) for x in labels}
  diffs = {name: [stats.difference(*([float(agents[x][j][column]) for j in seeds[x]]
                                     for agents in per_seed), paired=True)
                  for x in labels]
           for name, column, _ in PAIRED_METRICS}
  adjusted = {name: stats.holm([d["p"] for d in diffs[name]]) for name in diffs}
  apart = _settings_apart(config_a, config_b)
  lines = [f"A = {a}, B = {b}; A - B over the seeds both ran [95% paired t interval] (p, "
           "Holm's p over the configurations)", "",
           "Settings A and B differ in: " + "; ".join(apart) if apart else
           "A and B have the same settings: their differences come from float rounding alone "
           "(another batch size or device)", "",
           "| configuration | seeds | " + " | ".join(n for n, _, _ in PAIRED_METRICS)
           + " | flags |",
           "|---|---|" + "---|" * (len(PAIRED_METRICS) + 1)]
  for i, x in enumerate(labels):
    flags = []
    for side, agents in zip("AB", per_seed):
      paired = [agents[x][j] for j in seeds[x]]
      zero = sum(float(r["success_own_last_quarter"]) == 0 for r in paired)
      untrained = sum(r["untrained_module"] == "True" for r in paired)
      said = [f"{zero} at 0 success"] * bool(zero) + [f"{untrained} untrained"] * bool(untrained)
      if said:
        flags.append(f"{side}: {', '.join(said)}")
    cells = []
    for name, _, digits in PAIRED_METRICS:
      d, ph = diffs[name][i], adjusted[name][i]
      cells.append("-" if not np.isfinite(d["p"]) else
                   f"{d['difference']:+.{digits}f} [{d['low']:+.{digits}f}, "
                   f"{d['high']:+.{digits}f}] (p {d['p']:.3f}, Holm {ph:.3f})")
    lines.append(f"| {x} | {len(seeds[x])} | " + " | ".join(cells) + f" | {'; '.join(flags)} |")
  return "\n".join(lines) + "\n"


def tables(folders) -> str:
  """Each folder's configurations and mechanism, then the claims across the folders."""
  parts = []
  for f in map(pathlib.Path, folders):
    table = configuration_table(f)
    note = ("an interrupted run (agents.partial.npz): its numbers are those of the steps it "
            "ran\n\n" if _agents_path(f).name == "agents.partial.npz" else "")
    try:
      mechanism = mechanism_table(f)
      if mechanism:
        table += f"\n\nWhat the MaxPain agents acted on:\n\n{mechanism}"
    except TableError as err:  # a folder written before seeds.csv had the readings
      table += f"\n\nWhat the MaxPain agents acted on: not read ({err})"
    parts.append(f"### {f.name}\n\n{note}{table}")
  parts.append(f"### Claims\n\n{verdict_table(folders)}")
  return "\n\n".join(parts) + "\n"
