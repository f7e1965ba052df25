"""The paper's Fig 7 claims, each a verdict per maze from paired per-seed comparisons."""
from __future__ import annotations

import math

import numpy as np

from softdmp_jax.analysis.stats import compare, holm, outcome
from softdmp_jax.analysis.summaries import (MIN_SEEDS, MIN_SUCCESS, best_per_method,
                                            own_last_quarter, plotted_episodes, seed_mean)
from softdmp_jax.policies import FIXED_ETAS, METHODS
from softdmp_jax.spec import Spec

# Root seeds the exploratory runs (probes, tuning) used: a verdict on their seeds is not on
# held-out ones, so it is provisional (the pre-registered grids use another root seed).
PROBE_ROOT_SEEDS = (0,)
# The paper's best eta per method and maze ([softDMP] Section V.C); a MaxPain grid point is
# (eta, -eta).
PAPER_BEST_ETA = {
    "sql": {"umaze": "0", "tmaze": "0", "three_room": "0"},
    "softdmp_sep": {"umaze": "(1000, -1000)", "tmaze": "(100, -100)",
                    "three_room": "(1000, -1000)"},
    "softdmp_one": {"umaze": "(1000, -1000)", "tmaze": "(10, -10)", "three_room": "(10, -10)"},
}
METRICS = ("length", "collisions")  # episode length (steps) and collisions, lower is better
# Each claim in a few words, for tables (`claims` below states and tests them in full).
CLAIM_NAMES = {1: "soft and MaxPain methods beat DQN and DMP",
               2: "softDMP-sep beats softDMP-one",
               3: "the paper's eta is each method's best",
               4: "SQL 0 avoids collisions"}


def _verdict(outcomes: list[str], need: int | None = None) -> str:
  """supported: every comparison (or `need` of them) better; contradicted: as many worse;
  mixed: some of each; else inconclusive."""
  need = len(outcomes) if need is None else need
  better, worse = outcomes.count("better"), outcomes.count("worse")
  if better >= need and not worse:
    return "supported"
  if worse >= need:
    return "contradicted"
  return "mixed" if better and worse else "inconclusive"


def claims(spec: Spec, per_run: dict, rows: list[dict], maze: str,
           stopped: str | None = None) -> list[dict]:
  """A verdict for each of the paper's Fig 7 claims on one maze, from per-seed averages over
  learning, with every comparison it rests on: the mean difference paired by seed over the
  first `episodes` episodes (those every seed of both configurations has), its 95% paired t
  interval and p-value (`p_value`), and the p-value after Holm's correction over the
  comparisons of that claim (`p_holm`), which decides the comparison's outcome.

  The claims: (1) SQL and the softDMPs (each at its best eta) beat DQN and DMP on step length
  and collisions; (2) softDMP-sep beats softDMP-one at most etas; (3) the best eta per method
  is the paper's; (4) SQL at eta = 0 avoids collisions well (better than DQN, no worse than
  any other SQL eta). Claim 3 is a test too: where the paper's eta is the best here, it must
  beat the method's next best eta; where another eta is best, the paper's is contradicted
  only if that eta is significantly better. Each row says whether its evidence is `final` or
  `provisional`: fewer than MIN_SEEDS seeds, seeds of a root seed the probes used
  (PROBE_ROOT_SEEDS), a compared configuration still rising (summary.csv's
  success_still_rising), an agent with a module that never trained, a best method below
  MIN_SUCCESS success over each agent's own last quarter of episodes, or a run that stopped
  before its budget (`stopped` says where, "interrupted at step 32000 of 60000")."""
  cap = spec.learner.max_episodes
  episodes_of, common_of, success_of = {}, {}, {}
  for i, label in enumerate(spec.labels):
    d = per_run[i]
    common, _ = plotted_episodes(d["count"], cap)
    episodes_of[label] = {field: d[field].astype(np.float64) for field in METRICS}
    common_of[label] = common
    # whether the agents learnt the task is read where each ended, its own last quarter (the
    # 80% criterion's reading, summary.csv's success_own_last_quarter), not over the episodes
    # every seed has: a seed that finishes few episodes would put that window early in the run
    success_of[label] = seed_mean(own_last_quarter(d["success"], d["count"], cap))

  def per_seed(label, metric, n):
    x = episodes_of[label][metric]
    return x[:, :n].mean(1) if n else np.full(len(x), np.nan)
  by_label = {r["label"]: r for r in rows}
  best = {r["method"]: r for r in best_per_method(rows)}
  out = []

  def add(claim, comparison, a, b, metric):
    # paired: seed j of every configuration ran from the same key (the same initial networks
    # and exploration draws), and the seed decides much of the outcome (docs/reproduction.md).
    # Over the episodes both have: runs are budgets of steps, and a configuration that
    # finishes more episodes would otherwise be judged on later ones than the other
    n = min(common_of[a["label"]], common_of[b["label"]])
    res = compare(per_seed(a["label"], metric, n), per_seed(b["label"], metric, n),
                  paired=True)
    row = {"maze": maze, "claim": claim, "comparison": comparison, "metric": metric,
           "a": a["label"], "b": b["label"], "episodes": n, **res}
    out.append(row)
    return row

  def settle(family: list[dict]) -> list[str]:
    """Holm's correction over one claim's comparisons; each outcome at its adjusted p."""
    for row, p in zip(family, holm([r["p_value"] for r in family])):
      row["p_holm"] = float(p)
      row["outcome"] = outcome(row["difference"], p)
    return [r["outcome"] for r in family]

  def verdict_row(claim, text, outcomes, need=None, involved=(), absent=()):
    out.append({"maze": maze, "claim": claim, "comparison": "VERDICT", "metric": "",
                "a": "", "b": "", "episodes": "", "difference": "", "ci95": "", "p_value": "",
                "p_holm": "",
                "outcome": _verdict(outcomes, need) if outcomes else "no data",
                "evidence": evidence(involved, absent), "detail": text})

  def evidence(labels, absent=()) -> str:
    notes = [f"{', '.join(absent)} not in this sweep"] if absent else []
    if not labels:  # nothing to compare: say what is missing, not "0 seeds"
      return "no data: " + "; ".join(notes or ["no configuration to compare"])
    if stopped:  # its last quarter is not the trained agents' (exploration may not be over)
      notes.append(stopped)
    seeds = min((by_label[x]["seeds"] for x in labels), default=0)
    if seeds < MIN_SEEDS:
      notes.append(f"{seeds} seeds (< {MIN_SEEDS})")
    root = spec.seeds.root
    if root in PROBE_ROOT_SEEDS:
      notes.append(f"root seed {root}, the probes' (not held out)")
    rising = sorted(x for x in labels if by_label[x].get("success_still_rising"))
    if rising:
      notes.append(f"still rising: {', '.join(rising)}")
    if any("untrained_seeds" not in by_label[x] for x in labels):
      notes.append("module training not recorded (agents.npz without diagnostics)")
    untrained = sum(int(by_label[x].get("untrained_seeds") or 0) for x in labels)
    if untrained:
      notes.append(f"{untrained} agents with an untrained module")
    top = max((success_of[x] for x in labels if math.isfinite(success_of[x])), default=math.nan)
    if not top >= MIN_SUCCESS:
      notes.append(f"best own-last-quarter success {top:.2f} (< {MIN_SUCCESS})")
    return "final" if not notes else "provisional: " + "; ".join(notes)

  # (1) SQL and the softDMPs beat DQN and DMP
  family, involved = [], []
  hard = tuple(FIXED_ETAS)  # the methods at infinite etas; the paper's soft ones should beat them
  for m in (m for m in METHODS if m not in hard):
    for base in hard:
      if m in best and base in best:
        involved += [best[m]["label"], best[base]["label"]]
        for metric in METRICS:
          family.append(add(1, f"{m} best vs {base}", best[m], best[base], metric))
  outcomes = settle(family)
  verdict_row(1, "SQL, softDMP-one and softDMP-sep (best eta each) have shorter episodes and "
              "fewer collisions than DQN and DMP", outcomes, involved=set(involved),
              absent=[m for m in METHODS if m not in best])
  # (2) sep beats one at the same eta
  ones = {r["eta"]: r for r in rows if r["method"] == "softdmp_one"}
  pairs, involved = [], []
  for r in rows:
    if r["method"] == "softdmp_sep" and r["eta"] in ones:
      involved += [r["label"], ones[r["eta"]]["label"]]
      pairs.append([add(2, f"sep vs one at eta {r['eta']}", r, ones[r["eta"]], metric)
                    for metric in METRICS])
  settle([row for pair in pairs for row in pair])
  per_eta = []
  for pair in pairs:
    both = [row["outcome"] for row in pair]
    per_eta.append("better" if both == ["better"] * 2 else
                   "worse" if "worse" in both and "better" not in both else "tie")
  verdict_row(2, "softDMP-sep beats softDMP-one on both metrics at most etas "
              f"({per_eta.count('better')} of {len(per_eta)} etas better, "
              f"{per_eta.count('worse')} worse)", per_eta, need=len(per_eta) // 2 + 1,
              involved=set(involved),
              absent=[m for m in ("softdmp_one", "softdmp_sep") if m not in best])
  # (3) the best eta per method, tested: the paper's against the runner-up where it is the
  # best here, else the best here against the paper's
  tests = []
  for m, paper in PAPER_BEST_ETA.items():
    if m not in best or maze not in paper:
      continue
    ours = best[m]
    theirs = next((r for r in rows if r["method"] == m and r["eta"] == paper[maze]), None)
    if theirs is None:
      continue
    others = best_per_method([r for r in rows if r["method"] == m and r is not theirs])
    same = ours["label"] == theirs["label"]
    row = None
    if same and others:
      row = add(3, f"{m}: the paper's eta vs the next best", theirs, others[0], "length")
    elif not same:
      row = add(3, f"{m}: our best vs the paper's eta", ours, theirs, "length")
    tests.append((m, paper[maze], ours, theirs, same, row))
  settle([t[-1] for t in tests if t[-1] is not None])
  for m, paper_eta, ours, theirs, same, row in tests:
    verdict = ("no data" if row is None else
               ("supported" if row["outcome"] == "better" else "inconclusive") if same else
               "contradicted" if row["outcome"] == "better" else "inconclusive")
    out.append({"maze": maze, "claim": 3, "comparison": "VERDICT", "metric": "length",
                "a": ours["label"], "b": theirs["label"], "episodes": "", "difference": "",
                "ci95": "", "p_value": "", "p_holm": "",
                "outcome": verdict,
                "evidence": (evidence({row["a"], row["b"]}) if row is not None else
                             "no data: one eta of this method in the sweep"),
                "detail": f"{m}: best eta here {ours['eta']}, the paper's {paper_eta}"
                          + (" (the only eta of this method in the sweep)" if row is None
                             else "")})
  # (4) SQL at eta 0 avoids collisions
  zero = next((r for r in rows if r["method"] == "sql" and r["eta"] == "0"), None)
  if zero is not None and "dqn" in best:
    family = [add(4, "sql eta=0 vs dqn", zero, best["dqn"], "collisions")]
    family += [add(4, f"sql eta=0 vs sql eta={r['eta']}", zero, r, "collisions")
               for r in rows if r["method"] == "sql" and r is not zero]
    vs_dqn, *others = settle(family)
    verdict4 = ("contradicted" if vs_dqn == "worse" or "worse" in others else
                "supported" if vs_dqn == "better" else "inconclusive")
    out.append({"maze": maze, "claim": 4, "comparison": "VERDICT", "metric": "collisions",
                "a": zero["label"], "b": "", "episodes": "", "difference": "", "ci95": "",
                "p_value": "", "p_holm": "", "outcome": verdict4,
                "evidence": evidence({zero["label"], best["dqn"]["label"]}),
                "detail": "SQL at eta = 0 collides less than DQN and no more than any other "
                          f"SQL eta (vs DQN: {vs_dqn}; vs other etas: "
                          f"{others.count('better')} better, {others.count('worse')} worse)"})
  for row in out:
    row.setdefault("evidence", "")
    row.setdefault("detail", "")
  return out
