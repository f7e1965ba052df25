"""MuJoCo's C engine as the reference for the MJX mazes (the tests and `bench env --accuracy`)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from softdmp_jax.envs.maze_env import make_env
from softdmp_jax.envs.solvers import SOLVERS


def c_rollout(env, qpos0, actions, model=None):
  """`env`'s control law stepped by MuJoCo's C engine in float64 from `qpos0`, on `model`
  (default: env's own). Returns qpos after each control step [T, 3] and whether the chassis
  touched anything during it [T]."""
  m = env.mj_model if model is None else model
  d = mujoco.MjData(m)
  d.qpos[:] = qpos0
  mujoco.mj_forward(m, d)
  table = np.asarray(env._actions, np.float64)
  out, contact = [], []
  for a in actions:
    v, w = table[a]
    touched = False
    for _ in range(env.options.substeps):
      th = d.qpos[2]
      d.ctrl[:] = [v * np.cos(th), v * np.sin(th), w]
      mujoco.mj_step(m, d)
      touched |= d.ncon > 0
    out.append(d.qpos.copy())
    contact.append(touched)
  return np.asarray(out), np.asarray(contact)


def mjx_roller(env, seed: int = 0):
  """A function of an action sequence [T] giving `env`'s MJX states after each action (one
  jitted `lax.scan`, leading time axis) from `env.reset(key(seed))`; compiled once per env."""
  scan = jax.jit(lambda s, a: jax.lax.scan(lambda st, x: (env.step(st, x),) * 2, s, a)[1])
  start = jax.jit(env.reset)(jax.random.key(seed))
  return lambda actions: scan(start, jnp.asarray(actions))


def mujoco_solver_model(maze: str = "umaze"):
  """The maze's scene with MuJoCo's own solver settings (SOLVERS['mujoco']), for the C engine."""
  return make_env(maze, image_size=None, obs_keys=("lidar",), **SOLVERS["mujoco"]).mj_model


def wall_pressing_paths(n: int, steps: int = 320, seed: int = 10) -> list[np.ndarray]:
  """n action sequences: steps / 2 of one action (path i: action i % 5, which meets a wall
  from the U-maze's start), then random actions."""
  half = steps // 2
  return [np.concatenate([np.full(half, i % 5),
                          np.random.default_rng(seed + i).integers(0, 5, half)])
          for i in range(n)]
