"""What a trained maze agent's modules say at the walls, read from a kept checkpoint.

`softdmp inspect FOLDER` restores the checkpoint of a sweep (kept with
`learning.keep_checkpoint=true`, or left by an interrupted run) and, per agent, looks at the
states in its replay buffers, that is its robots' latest transitions: the share taken in wall
contact (the transition's reward is the collision reward), the actions taken there, and the
networks' values at a sample of contact and free states: how often the hard-max weight hands
the step to pi+, and how far apart Q-'s two best actions are (for DQN and SQL, Q's). A
robot pressed against a wall escapes only by turning the same way for several control
steps; driving straight or alternating left and right keeps it there
(tests/test_maze_env.py). So a Q- whose actions are nearly equal there cannot tell the greedy flipped
policy the way out. The `stuck` column counts the steps
of a robot's runs of `STUCK_RUN` or more contact steps in a row (buffer order is robot
order, so only learners whose transitions all go to one buffer have it).
"""
from __future__ import annotations

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from softdmp_jax import operators as ops
from softdmp_jax import results
from softdmp_jax.checkpoint import CheckpointError, SweepCheckpoints
from softdmp_jax.deep.sweep import build_grid, grid_trainer, identity_of
from softdmp_jax.envs.layout import load_layout
from softdmp_jax.parallel import pad_batch
from softdmp_jax.spec import Spec

STUCK_RUN = 20  # contact steps in a row that count as stuck (a hard turn escapes in 3-5)
SAMPLE = 2048  # states per agent and kind (contact, free) the networks are evaluated at


def saved_configs(folder) -> list[dict]:
  """The resolved configs of the sweeps whose checkpoint is in folder/checkpoint (a joint
  run's several); CheckpointError if there is none. `config.build_spec` types them."""
  folder = pathlib.Path(folder)
  path = folder / "checkpoint" / "config.json"
  if not path.is_file():
    raise CheckpointError(f"{folder}: no checkpoint (run the sweep with "
                          "--set learning.keep_checkpoint=true to keep its last one)")
  saved = json.loads(path.read_text())
  return saved["joint"] if "joint" in saved else [saved]


def restore(folder, specs: list[Spec]) -> tuple:
  """(grid, network, chunks done, state) of the newest checkpoint in folder/checkpoint, of
  the sweeps `specs` (those of `saved_configs`); CheckpointError, before anything compiles,
  if there is none."""
  path = pathlib.Path(folder) / "checkpoint"
  ckpt = SweepCheckpoints(path, identity_of(specs))
  step = ckpt.latest()
  if step is None:
    raise CheckpointError(f"{path}: no complete checkpoint")
  grid = build_grid(specs, [load_layout(s.maze) for s in specs], log=lambda *_: None)
  trainer = grid_trainer(grid)
  # the batch as it was saved: padded to the device count of the run that saved it
  stored = next(iter(ckpt.manager.item_metadata(step).values())).shape[0]
  n = len(grid.labels)
  if stored < n:
    raise CheckpointError(f"{path}: holds {stored} agents, its config {n}")
  hp, keys = pad_batch((grid.hp, grid.keys), stored)[0] if stored > n else (grid.hp, grid.keys)
  try:
    chunks, state = ckpt.restore(jax.jit(trainer.init)(keys, hp), donate=True)
  finally:
    ckpt.close()
  return grid, trainer.network, chunks, state


def _spread(q: np.ndarray) -> np.ndarray:
  """Per state, the best action's value minus the second best's (q [n, A])."""
  top = np.sort(q, axis=1)
  return top[:, -1] - top[:, -2]


def _stuck_fraction(contact: np.ndarray) -> float:
  """Share of steps [steps, robots] inside a robot's run of STUCK_RUN+ contact steps."""
  stuck = 0
  for c in contact.T:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], c.astype(np.int8), [0]])))
    lengths = edges[1::2] - edges[::2]
    stuck += int(lengths[lengths >= STUCK_RUN].sum())
  return stuck / contact.size


def agent_rows(grid, network, state) -> list[dict]:
  """One row per agent (see the module docstring)."""
  robots = grid.spec.learner.robots
  collision_reward = grid.env.options.collision_reward
  apply = jax.jit(jax.vmap(lambda p, o: jax.vmap(network.apply, (0, None))(p, o), (None, 0)))
  rep = jax.device_get(state.replay)
  rows = []
  for part, s in zip(grid.parts, grid.specs):
    seeds = s.seeds.count
    for i in range(part.start, part.stop):
      j = i - part.start
      run = s.runs[j // seeds]
      learner = int(grid.hp.learner[i])
      used = [0, 1] if learner == 2 else [0]
      size, ptr = rep.size[i], rep.ptr[i]
      # each buffer oldest first; a full ring starts at its pointer
      order = [(ptr[b] + np.arange(size[b])) % max(size[b], 1) if size[b] == rep.capacity
               else np.arange(size[b]) for b in used]
      take = lambda x: np.concatenate([x[i, b][o] for b, o in zip(used, order)])
      reward, action = take(rep.data["reward"]), take(rep.data["action"])
      contact = np.isclose(reward, collision_reward)
      row = {"label": run.label, "method": run.method, "seed": s.seeds.first + j % seeds,
             "step": int(state.t[i]), "transitions": int(len(reward)),
             "contact_frac": float(contact.mean()) if len(reward) else float("nan")}
      one_buffer = len(used) == 1 and len(reward) % robots == 0
      row["stuck_frac"] = (_stuck_fraction(contact.reshape(-1, robots)) if one_buffer
                           else float("nan"))
      for kind, mask in (("contact", contact), ("free", ~contact)):
        idx = np.flatnonzero(mask)
        hist = np.bincount(action[idx], minlength=grid.env.num_actions) / max(len(idx), 1)
        row[f"actions_{kind}"] = " ".join(f"{h:.2f}" for h in hist)
        idx = idx[np.linspace(0, len(idx) - 1, min(SAMPLE, len(idx))).astype(int)]
        if not len(idx):
          continue
        # always SAMPLE states (repeated to fill), so that one compiled apply serves all
        obs = jax.tree.map(lambda x: np.concatenate([x[i, b][o] for b, o in zip(used, order)])
                           [np.resize(idx, SAMPLE)], rep.data["obs"])
        q = np.asarray(apply(jax.tree.map(lambda x: x[i], state.params), obs))[:len(idx)]
        # q: [states, modules, actions]
        eta = np.asarray(grid.hp.eta[i])
        module = 1 if learner else 0  # the spread of the module the agent avoids walls with
        row[f"spread_{kind}"] = float(np.median(_spread(q[:, module])))
        row[f"q_{kind}"] = " ".join(f"{v:.2f}" for v in q[:, module].mean(0))
        if learner:
          w = ops.hard_max_weight(ops.mellowmax(jnp.asarray(q[:, 0]), eta[0], axis=1),
                                  ops.mellowmax(jnp.asarray(q[:, 1]), eta[1], axis=1))
          row[f"acts_plus_{kind}"] = float(np.mean(np.asarray(w)))
      rows.append(row)
  return rows


COLUMNS = ("label", "method", "seed", "step", "transitions", "contact_frac", "stuck_frac",
           "acts_plus_contact", "acts_plus_free", "spread_contact", "spread_free",
           "q_contact", "q_free", "actions_contact", "actions_free")


def inspect(folder, specs: list[Spec], log=print) -> pathlib.Path:
  """Write folder/walls.csv (one row per agent, COLUMNS) from the folder's checkpoint of the
  sweeps `specs` and print one line per configuration; returns the CSV's path."""
  folder = pathlib.Path(folder)
  grid, network, chunks, state = restore(folder, specs)
  rows = agent_rows(grid, network, state)
  out = folder / "walls.csv"
  results.save_csv(out, [{k: r.get(k, "") for k in COLUMNS} for r in rows])
  log(f"{folder}: checkpoint after chunk {chunks}, {len(rows)} agents -> {out}")
  for label in dict.fromkeys(r["label"] for r in rows):
    rs = [r for r in rows if r["label"] == label]
    def mean(k):
      x = np.asarray([float(r.get(k, np.nan)) for r in rs])
      return float(np.mean(x[~np.isnan(x)])) if (~np.isnan(x)).any() else float("nan")
    log(f"  {label}: contact {mean('contact_frac'):.2f}, stuck {mean('stuck_frac'):.2f}, "
        f"spread of the wall module's values at contact {mean('spread_contact'):.3f} "
        f"(free {mean('spread_free'):.3f}), acts from pi+ at contact {mean('acts_plus_contact'):.2f}")
  return out
