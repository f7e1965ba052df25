"""The contract between an environment and the deep learner (`deep.agent.make_train`).

Any env that keeps it trains with every method, whatever simulates it: the MJX mazes
(`envs.maze_env`), the one-hot grid world (`envs.grid_env`) and external suites through an
adapter (`envs.adapters.gymnax`). In the style of Brax's and MuJoCo Playground's `Env`:

- `num_actions`: the size of the discrete action set.
- `final_obs`: True when `step` returns, in `info["final_obs"]`, the observation the action
  reached even when the step ends an episode (the learner's s'); the env itself auto-resets,
  so `State.obs` is then the next episode's first observation.
- `reset(key, variant=0) -> State` and `step(state, action) -> State`, pure and vmappable.
  `variant` is a traced int32 that picks one of several tasks of one env (a maze of
  several), 0 for an env of one.
- `State.obs`: a dict of arrays, one observation (the learner adds the batch axes).
- `State.info` holds INFO_KEYS: `final_obs`; `collision`, a bool: this step was punished
  (a wall contact in a maze), the event whose onsets count as bumps; `episode_metrics`, the
  episode this step belonged to, up to and including it (EPISODE_METRICS). `State.metrics`
  holds the current episode so far (EPISODE_METRICS, zeros after an auto-reset).

`check_env` verifies all of this on abstract values (`jax.eval_shape`, nothing compiles)
and names what is missing.
"""
from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

INFO_KEYS = ("final_obs", "collision", "episode_metrics")
EPISODE_METRICS = ("episode_length", "collisions", "success")


@flax.struct.dataclass
class State:
  """data: the simulator's own state (an mjx.Data, an MDP state index, a gymnax state);
  obs: dict of observations; reward, done (the episode ended in an absorbing state),
  truncated (it hit the step limit: the learner bootstraps) of the last step; metrics: the
  current episode so far; info: INFO_KEYS and whatever else the env carries (its key)."""

  data: object
  obs: dict
  reward: jax.Array
  done: jax.Array
  truncated: jax.Array
  metrics: dict
  info: dict


def zero_metrics() -> dict:
  """An episode's metrics before its first step."""
  return {"episode_length": jnp.asarray(0, jnp.int32), "collisions": jnp.asarray(0, jnp.int32),
          "success": jnp.asarray(False)}


def episode_metrics(metrics: dict, reward, collision, success) -> dict:
  """The episode's metrics after one more step: its length, its punished steps, whether it
  succeeded."""
  return {"episode_length": metrics["episode_length"] + 1,
          "collisions": metrics["collisions"] + jnp.asarray(collision, jnp.int32),
          "success": jnp.asarray(success)}


def restart_where(ended, fresh, current):
  """`fresh` where the episode ended, else `current` (a pytree each): auto-reset by
  selection, which keeps the step one branch-free program under vmap."""
  return jax.tree.map(lambda f, c: jnp.where(ended, f, c), fresh, current)


class Env:
  """The base of the envs the learner takes (see the module docstring)."""

  num_actions: int
  final_obs: bool = True

  def reset(self, key, variant=0) -> State:
    raise NotImplementedError

  def step(self, state: State, action) -> State:
    raise NotImplementedError

  def check_batch(self, robots: int) -> None:
    """Raise ValueError if this env cannot step `robots` robots in one vmapped call (an env
    whose state is shared by the robots of a call sizes it up front); any batch by default."""


class EnvContractError(TypeError):
  """An env the learner cannot train on; the message names the missing part."""


def check_env(env) -> State:
  """Check that `env` keeps the contract, on abstract values; returns the abstract state.

  Raises:
    EnvContractError naming the first missing attribute, field or key.
  """
  name = type(env).__name__
  n = getattr(env, "num_actions", None)
  if not isinstance(n, int) or n < 1:
    raise EnvContractError(f"{name}: num_actions must be a positive int, got {n!r}")
  if not getattr(env, "final_obs", False):
    raise EnvContractError(f"{name}: the learner needs final_obs=True (info['final_obs'] is "
                           "the observation the action reached, not the next episode's start)")
  for method in ("reset", "step"):
    if not callable(getattr(env, method, None)):
      raise EnvContractError(f"{name} has no {method} method")
  state = jax.eval_shape(env.reset, jax.random.key(0), jnp.int32(0))
  _check_state(name, "reset", state)
  nxt = jax.eval_shape(env.step, state, jnp.int32(0))
  _check_state(name, "step", nxt)
  if jax.tree.structure(nxt.obs) != jax.tree.structure(state.obs):
    raise EnvContractError(f"{name}: step's observation differs in structure from reset's")
  if jax.tree.structure(nxt.info["final_obs"]) != jax.tree.structure(state.obs):
    raise EnvContractError(f"{name}: info['final_obs'] must have the observation's structure")
  return state


def _check_state(name: str, where: str, state) -> None:
  if not isinstance(state, State):
    raise EnvContractError(f"{name}.{where} must return envs.base.State, got "
                           f"{type(state).__name__}")
  if not isinstance(state.obs, dict) or not state.obs:
    raise EnvContractError(f"{name}.{where}: State.obs must be a non-empty dict of arrays")
  for field in ("reward", "done", "truncated"):
    if getattr(state, field).shape != ():
      raise EnvContractError(f"{name}.{where}: State.{field} must be a scalar, got shape "
                             f"{getattr(state, field).shape}")
  missing = [k for k in INFO_KEYS if k not in state.info]
  if missing:
    raise EnvContractError(f"{name}.{where}: State.info lacks {missing} (needs {INFO_KEYS})")
  for what, d in (("info['episode_metrics']", state.info["episode_metrics"]),
                  ("metrics", state.metrics)):
    lacking = [k for k in EPISODE_METRICS if k not in d]
    if lacking:
      raise EnvContractError(f"{name}.{where}: State.{what} lacks {lacking} (needs "
                             f"{EPISODE_METRICS})")
