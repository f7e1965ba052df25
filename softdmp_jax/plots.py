"""Figures of the paper's tabular experiments (Figs 1, 2, 3, 5), drawn with matplotlib."""
from __future__ import annotations

import math

# The backend is left to matplotlib (headless where there is no display, inline in a notebook):
# forcing one here would stop a notebook that imports this module from showing figures.
import matplotlib.pyplot as plt
import numpy as np

from softdmp_jax.policies import method_info
from softdmp_jax.tabular.mdp import TabularMDP

_ARROWS = {"up": (0, -1), "down": (0, 1), "left": (-1, 0), "right": (1, 0)}


def eta_label(eta: float) -> str:
  if math.isinf(eta):
    return "+inf" if eta > 0 else "-inf"
  return f"{eta:g}"


def _grid_of(mdp: TabularMDP, per_state: np.ndarray) -> np.ndarray:
  rows, cols = len(mdp.layout), len(mdp.layout[0])
  img = np.full((rows, cols), np.nan)
  for s, (r, c) in enumerate(mdp.cells):
    img[r, c] = per_state[s]
  return img


def _draw_maze(ax, mdp: TabularMDP):
  rows, cols = len(mdp.layout), len(mdp.layout[0])
  for r, row in enumerate(mdp.layout):
    for c, ch in enumerate(row):
      if ch == "#":
        ax.add_patch(plt.Rectangle((c - 0.5, r - 0.5), 1, 1, color="0.25"))
      elif ch in "SG":
        ax.text(c, r + 0.36, ch, ha="center", va="center", fontsize=7, color="tab:blue",
                weight="bold")
  ax.set_xlim(-0.5, cols - 0.5)
  ax.set_ylim(rows - 0.5, -0.5)
  ax.set_xticks(range(cols))
  ax.set_yticks(range(rows))
  ax.tick_params(labelsize=6)


def grid_values(mdp: TabularMDP, values: dict[str, np.ndarray], title: str):
  """Fig 1: V* heat maps with the values written in each cell. values: {panel: [S]}."""
  fig, axes = plt.subplots(1, len(values), figsize=(5.0 * len(values), 4.6))
  axes = np.atleast_1d(axes)
  vmin = min(np.min(v) for v in values.values())
  vmax = max(max(np.max(v) for v in values.values()), vmin + 1e-9)
  for ax, (name, v) in zip(axes, values.items()):
    img = _grid_of(mdp, v)
    im = ax.imshow(img, cmap="viridis", vmin=vmin, vmax=vmax)
    for s, (r, c) in enumerate(mdp.cells):
      ax.text(c, r - 0.08, f"{v[s]:.2f}", ha="center", va="center", fontsize=5.5,
              color="white" if v[s] < (vmin + vmax) / 2 else "black")
    _draw_maze(ax, mdp)
    ax.set_title(name, fontsize=9)
  fig.colorbar(im, ax=list(axes), shrink=0.8, label="V*")
  fig.suptitle(title, fontsize=10)
  return fig


def grid_weights(mdp: TabularMDP, panels: dict[str, tuple[np.ndarray, np.ndarray]], title: str):
  """Where a MaxPain behaviour policy acts from pi+ and where it goes: per panel, the cells
  where w = 1 (light) or 0 (dark), and dots sized by the expected visits of a walk from the
  start (larger: more visits; a cycle shows as two large dots). panels: {title: (w [S],
  visits [S])}."""
  n = len(panels)
  cols = min(n, 3)
  rows = -(-n // cols)
  fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.4 * rows), squeeze=False)
  for ax in axes.ravel()[n:]:
    ax.set_visible(False)
  for ax, (name, (w, visits)) in zip(axes.ravel(), panels.items()):
    ax.imshow(_grid_of(mdp, w), cmap="cividis", vmin=-0.3, vmax=1.3)
    _draw_maze(ax, mdp)
    seen = visits > 1e-3
    r, c = np.asarray(mdp.cells).T
    ax.scatter(c[seen], r[seen], s=4 + 12 * np.log1p(visits[seen]), color="tab:red", lw=0)
    ax.set_title(name, fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
  fig.suptitle(title, fontsize=9)
  return fig


def tied_actions(q: np.ndarray, use_max: bool, rtol: float = 1e-6) -> np.ndarray:
  """[S, A] bool: the actions within rtol of the row's max (or min)."""
  ext = q.max(-1, keepdims=True) if use_max else q.min(-1, keepdims=True)
  return np.abs(q - ext) <= rtol * np.maximum(1.0, np.abs(ext))


def grid_policies(mdp: TabularMDP, panels: dict[str, np.ndarray], title: str):
  """Fig 2: greedy action sets as arrows (all ties drawn), "stop" as a black bar.

  panels: {title: [S, A] bool action sets}.
  """
  n = len(panels)
  cols = 2 if n > 1 else 1
  rows = -(-n // cols)
  fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 3.4 * rows))
  axes = np.atleast_1d(axes).ravel()
  absorbing = np.asarray(mdp.absorbing)
  for ax, (name, sets) in zip(axes, panels.items()):
    _draw_maze(ax, mdp)
    ax.set_aspect("equal")
    ax.grid(False)
    for s, (r, c) in enumerate(mdp.cells):
      if absorbing[s]:
        ax.add_patch(plt.Rectangle((c - 0.5, r - 0.5), 1, 1, color="tab:red", alpha=0.35))
        continue
      for a, name_a in enumerate(mdp.action_names):
        if not sets[s, a]:
          continue
        if name_a == "stop":
          ax.plot([c - 0.12, c + 0.12], [r, r], color="black", lw=2.5, solid_capstyle="butt")
        else:
          dx, dy = _ARROWS[name_a]
          ax.annotate("", xy=(c + 0.45 * dx, r + 0.45 * dy), xytext=(c + 0.1 * dx, r + 0.1 * dy),
                      arrowprops=dict(arrowstyle="-|>", lw=0.8, color="tab:green",
                                      mutation_scale=6, shrinkA=0, shrinkB=0))
    ax.set_title(name, fontsize=9)
  for ax in axes[n:]:
    ax.axis("off")
  fig.suptitle(title, fontsize=10)
  fig.tight_layout()
  return fig


def chain_values(etas, values: np.ndarray, title: str):
  """Fig 5: V* against state for each eta; solid for eta <= 0 (min side), dashed for > 0."""
  fig, ax = plt.subplots(figsize=(7.5, 4.2))
  cmap = plt.get_cmap("coolwarm")
  n = len(etas)
  for i, (eta, v) in enumerate(zip(etas, values)):
    ax.plot(np.arange(len(v)), v, ls="-" if eta <= 0 else "--", marker=".", ms=3,
            color=cmap(i / max(n - 1, 1)), label=f"η={eta_label(eta)}")
  ax.set_xlabel("state")
  ax.set_ylabel("V*(s)")
  ax.set_xticks(range(values.shape[-1]))
  ax.legend(fontsize=6, ncol=3, loc="lower center")
  ax.set_title(title, fontsize=10)
  ax.grid(alpha=0.3)
  fig.tight_layout()
  return fig


def smooth(x: np.ndarray, window: int) -> np.ndarray:
  """Trailing moving average along the last axis (the first points average what exists)."""
  x = np.asarray(x, np.float64)
  c = np.cumsum(x, axis=-1)
  out = c.copy()
  out[..., window:] = c[..., window:] - c[..., :-window]
  counts = np.minimum(np.arange(1, x.shape[-1] + 1), window)
  return out / counts


def learning_curves(curves: dict[str, dict[str, np.ndarray]], window: int, title: str):
  """Fig 3: per-episode metrics, smoothed, mean and spread (+-1 std) over seeds.

  curves: {label: {metric: [seeds, episodes]}}, episodes cut to the shortest seed.
  """
  metrics = list(next(iter(curves.values())))
  fig, axes = plt.subplots(1, len(metrics), figsize=(5.2 * len(metrics), 3.6))
  axes = np.atleast_1d(axes)
  for ax, metric in zip(axes, metrics):
    for label, data in curves.items():
      y = smooth(data[metric], window)
      mean, std = y.mean(0), y.std(0)
      x = np.arange(1, y.shape[-1] + 1)
      (line,) = ax.plot(x, mean, label=label, lw=1.2)
      ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    ax.set_xlabel("episode")
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
  axes[0].legend(fontsize=7)
  fig.suptitle(title, fontsize=10)
  fig.tight_layout()
  return fig


def success_curves(panels: dict[str, list[np.ndarray]], finals: dict[str, list[float]],
                   window: int, threshold: float, title: str, first_seed: int = 0):
  """Each seed's goal rate over its own episodes (a moving average of reached / not), one
  panel per configuration, with the success criterion as a line: where a mean hides seeds
  that never find the goal, or ones still rising at the end.

  panels: {label: [each seed's success per episode, its recorded episodes only]};
  finals: {label: each seed's success over its own last quarter} (the legend).
  """
  fig, axes = plt.subplots(1, len(panels), figsize=(4.4 * len(panels), 3.4), squeeze=False)
  for ax, (label, seeds) in zip(axes[0], panels.items()):
    for j, (s, final) in enumerate(zip(seeds, finals[label])):
      if len(s):
        ax.plot(np.arange(1, len(s) + 1), smooth(s, window), lw=0.9,
                label=f"seed {first_seed + j}: {final:.2f}")
    ax.axhline(threshold, color="k", ls="--", lw=0.8)
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(label, fontsize=8)
    ax.set_xlabel("episode (each seed's own)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=5.5, ncol=2, title="last quarter", title_fontsize=6)
  axes[0, 0].set_ylabel(f"goal reached (moving average {window})")
  fig.suptitle(title, fontsize=10)
  fig.tight_layout()
  return fig


def method_label(row: dict) -> str:
  """A summary row's legend: the method's name, with its eta where it has a grid."""
  method = method_info(row["method"])
  label = method.title if not method.eta_grid else f"{method.title} η={row['eta']}"
  if row.get("untrained_seeds"):  # never averaged in silently
    label += f" [{row['untrained_seeds']}/{row['seeds']} seeds: a module never trained]"
  return label


def method_scatter(rows: list[dict], best: list[dict], title: str):
  """Fig 7 (scatter): average step length against average collisions per episode. Every
  configuration as a small point labelled by its eta; the best eta of each method large,
  with ±1 seed std error bars."""
  fig, ax = plt.subplots(figsize=(6.4, 4.8))
  colors = {}
  for r in best:
    (h,) = ax.plot([], [])
    colors[r["method"]] = h.get_color()
  for r in rows:
    c = colors.get(r["method"], "0.5")
    ax.scatter(r["step_length_mean"], r["collisions_mean"], s=14, color=c, alpha=0.45)
    if method_info(r["method"]).eta_grid:
      ax.annotate(r["eta"], (r["step_length_mean"], r["collisions_mean"]), fontsize=5,
                  color=c, alpha=0.8, xytext=(2, 2), textcoords="offset points")
    if r.get("untrained_seeds"):
      ax.scatter(r["step_length_mean"], r["collisions_mean"], s=60, marker="x", color="red",
                 linewidths=1.0)
  for r in best:
    ax.errorbar(r["step_length_mean"], r["collisions_mean"], xerr=r["step_length_seed_std"],
                yerr=r["collisions_seed_std"], fmt="o", ms=8, capsize=3,
                color=colors[r["method"]], label=method_label(r))
    if "seed_points" in r:  # every seed of the best configurations
      xs, ys = r["seed_points"]
      ax.scatter(xs, ys, s=10, marker="D", color=colors[r["method"]], alpha=0.6,
                 edgecolors="none")
  if any(r.get("untrained_seeds") for r in rows):
    ax.scatter([], [], s=60, marker="x", color="red", label="a module never trained")
  ax.set_xlabel("average step length per episode")
  ax.set_ylabel("average collisions per episode")
  ax.grid(alpha=0.3)
  ax.legend(fontsize=7)
  ax.set_title(title, fontsize=9)
  fig.tight_layout()
  return fig


def mechanism(seed_rows: list[dict], title: str):
  """What the MaxPain agents acted on, per configuration and seed (seeds.csv's mechanism
  columns): the share of steps acting from pi+ (the hard-max weight's w = 1), |V-| in wall
  contact over |V-| in free space (above 1: Q- has learned the walls), and V+ over |V-| in
  free space (below 1: the flipped pain policy acts there). One column per configuration,
  every seed a point (where its ratio exists), the mean a bar."""
  rows = [r for r in seed_rows if r.get("acting_plus_frac") not in (None, "")]
  labels = list(dict.fromkeys(r["label"] for r in rows))
  ratio = lambda a, b: float(a) / float(b) if float(b) > 1e-9 else np.nan
  panels = (("share of steps acting from pi+", lambda r: float(r["acting_plus_frac"]), None),
            ("|V-| contact / free", lambda r: ratio(r["v_minus_abs_contact"],
                                                   r["v_minus_abs_free"]), 1.0),
            ("V+ / |V-|, free states", lambda r: ratio(r["v_plus_free"], r["v_minus_abs_free"]),
             1.0))
  fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), sharex=True)
  for ax, (name, value, line) in zip(axes, panels):
    for x, label in enumerate(labels):
      ys = np.asarray([value(r) for r in rows if r["label"] == label], float)
      ys = ys[np.isfinite(ys)]  # a seed that met no wall, or no |V-|, has no ratio
      if not len(ys):
        continue
      ax.bar(x, ys.mean(), color="0.85", width=0.6)
      ax.scatter(np.full(len(ys), x), ys, s=12, color="tab:blue", zorder=3)
    if line is not None:
      ax.axhline(line, color="k", lw=0.8, ls="--")
    ax.set_title(name, fontsize=9)
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=60, ha="right", fontsize=6)
    ax.grid(alpha=0.3, axis="y")
  windows = sorted({r["window"] for r in rows})
  fig.suptitle(f"{title} ({', '.join(windows)})", fontsize=9)
  fig.tight_layout()
  return fig
