"""`softdmp render MAZE`: a top-down map (start, goal, an optional rollout), the first-person
camera frame and the lidar scan, in one PNG."""
from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from softdmp_jax import plots, results
from softdmp_jax.envs.layout import COLORS, GOAL_RADIUS, ROBOT
from softdmp_jax.envs.maze_env import make_env

plt = plots.plt


def rollout(env, key, n_steps: int):
  """qpos [n_steps + 1, 3] of a uniformly random policy (auto-resets stay in the path)."""
  k_reset, k_act = jax.random.split(key)
  actions = jax.random.randint(k_act, (n_steps,), 0, env.num_actions)

  def body(state, a):
    state = env.step(state, a)
    return state, (state.data.qpos, state.done | state.truncated)

  state = jax.jit(env.reset)(k_reset)  # eager MJX is op-by-op and slow: jit everything
  _, (qpos, ended) = jax.jit(lambda s, a: jax.lax.scan(body, s, a))(state, actions)
  return np.concatenate([np.asarray(state.data.qpos)[None], np.asarray(qpos)]), np.asarray(ended)


def draw_top_down(ax, env, path=None, pose=None):
  lay = env.layout
  x0, x1, y0, y1 = lay.extent
  ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, color=COLORS["floor"], zorder=0))
  for cx, cy, hx, hy in lay.boxes:
    ax.add_patch(plt.Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, color=COLORS["wall"],
                               ec="k", lw=0.5, zorder=2))
  ax.add_patch(plt.Circle(lay.goal, GOAL_RADIUS, color=COLORS["goal"], zorder=3))
  ax.add_patch(plt.Circle(lay.goal, env.options.goal_reach, fill=False, ls="--",
                          color=COLORS["goal"], zorder=3))
  sx, sy = lay.start
  n = env.options.start_noise_xy
  ax.add_patch(plt.Rectangle((sx - n, sy - n), 2 * n, 2 * n, fill=False, ec="tab:blue",
                             ls=":", zorder=3))
  ax.annotate("", xy=(sx + 0.35 * np.cos(lay.start_heading), sy + 0.35 * np.sin(lay.start_heading)),
              xytext=(sx, sy), arrowprops=dict(arrowstyle="-|>", color="tab:blue"), zorder=4)
  if path is not None:
    ax.plot(path[:, 0], path[:, 1], color="tab:orange", lw=0.8, zorder=4, label="rollout")
  if pose is not None:
    ax.add_patch(plt.Circle(pose[:2], ROBOT["collision_radius"], fill=False, color="k", zorder=5))
    ax.plot([pose[0], pose[0] + 0.25 * np.cos(pose[2])], [pose[1], pose[1] + 0.25 * np.sin(pose[2])],
            color="k", zorder=5)
  ax.set_aspect("equal")
  ax.set_xlim(x0 - 0.2, x1 + 0.2)
  ax.set_ylim(y0 - 0.2, y1 + 0.2)
  ax.set_xlabel("x (m)")
  ax.set_ylabel("y (m)")


def render(maze: str, out: str | pathlib.Path, rollout_steps: int = 0, seed: int = 0,
           image_size=(96, 128), n_beams: int = 360) -> pathlib.Path:
  # The rollout needs no camera (cheap to compile); the frames come from the sensors alone.
  env = make_env(maze, image_size=None, obs_keys=("lidar",))
  view = make_env(maze, image_size=tuple(image_size), n_beams=n_beams, obs_keys=("lidar",))
  pose = np.asarray(jax.jit(env.reset)(jax.random.key(seed)).data.qpos)
  path = None
  if rollout_steps:
    path, ended = rollout(env, jax.random.key(seed + 1), rollout_steps)
    path = np.insert(path, np.flatnonzero(ended) + 1, np.nan, axis=0)  # no lines across resets
  img = np.asarray(jax.jit(lambda q: view.camera(q)[0])(jnp.asarray(pose)))
  ranges = np.asarray(jax.jit(view.lidar)(jnp.asarray(pose)))
  env = view
  fig = plt.figure(figsize=(14, 4.6))
  ax = fig.add_subplot(1, 3, 1)
  draw_top_down(ax, env, path, pose)
  ax.set_title(f"{maze}: start (blue box, heading arrow), goal (red)"
               + (f", {rollout_steps}-step random rollout" if rollout_steps else ""), fontsize=9)
  ax = fig.add_subplot(1, 3, 2)
  ax.imshow(img, interpolation="nearest")
  ax.set_title(f"camera {img.shape[1]}x{img.shape[0]}, hfov {env.options.hfov} rad", fontsize=9)
  ax.axis("off")
  ax = fig.add_subplot(1, 3, 3, projection="polar")
  ax.plot(np.append(env.lidar_angles, env.lidar_angles[0]), np.append(ranges, ranges[0]),
          lw=1.0)
  ax.set_rmax(env.options.lidar_max)
  ax.set_title(f"lidar, {len(ranges)} beams (0 = ahead)", fontsize=9)
  fig.tight_layout()
  out = pathlib.Path(out)
  results.save_figure(out, fig)
  plt.close(fig)
  return out
