"""gymnax environments (github.com/RobertTLange/gymnax) as `envs.base.Env`s.

`pip install -e '.[gymnax]'`. Any discrete-action gymnax env adapts; the ones with a reward
and a punishment, which softDMP's two modules split (r+ = max(R, 0), r- = min(R, 0)), are
the natural tests: bsuite's Catch (+1 for a caught ball, -1 for a dropped one), MinAtar.

The adapter steps with gymnax's `step_env` (no auto-reset of its own) and resets itself, so
that `info["final_obs"]` is the observation the action reached. A step with a negative
reward is a "collision" (the punished event the maze counts as a wall contact); an episode
succeeds when its last reward is positive. Observations are flattened to float32
{"obs": [D]}.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from softdmp_jax.envs.base import Env, State, episode_metrics, restart_where, zero_metrics
from softdmp_jax.options import check_fields, nonneg_int, option


def make_gymnax_env(name: str = "Catch-bsuite", **options) -> GymnaxEnv:
  """A gymnax env by name; options: the other fields of GymnaxOptions."""
  return GymnaxEnv(GymnaxOptions(name=name, **options))


def _gymnax():
  try:
    import gymnax
  except ImportError as e:
    raise ImportError("the gymnax adapter needs gymnax: pip install -e '.[gymnax]'") from e
  return gymnax


@dataclasses.dataclass(frozen=True)
class GymnaxOptions:
  """The adapter's settings: a sweep config's [env] section (suite = "gymnax") takes each."""

  name: str = option("Catch-bsuite", "the gymnax env (gymnax.registered_envs)")
  max_episode_steps: int = option(0, "the adapter's step limit (truncation, which "
                                  "bootstraps); 0: only the env's own episode end",
                                  nonneg_int)

  def __post_init__(self):
    check_fields(self)


class GymnaxEnv(Env):
  """A gymnax env with discrete actions; see the module docstring."""

  def __init__(self, options: GymnaxOptions = GymnaxOptions()):
    gymnax = _gymnax()
    if options.name not in gymnax.registered_envs:
      raise ValueError(f"unknown gymnax env {options.name!r}; gymnax has: "
                       f"{', '.join(gymnax.registered_envs)}")
    self.env, self.params = gymnax.make(options.name)
    space = self.env.action_space(self.params)
    if not hasattr(space, "n"):
      raise ValueError(f"{options.name} has a continuous action space "
                       f"({type(space).__name__}); the learner needs discrete actions")
    self.num_actions = int(space.n)
    self.options, self.name = options, options.name
    self.final_obs = True

  def _obs(self, o) -> dict:
    return {"obs": jnp.ravel(o).astype(jnp.float32)}

  def _reset(self, key):
    """gymnax's reset with every state leaf an array (some envs start with Python scalars,
    which batching cannot index)."""
    o, s = self.env.reset_env(key, self.params)
    return o, jax.tree.map(jnp.asarray, s)

  def reset(self, key, variant=0) -> State:
    key, k_reset = jax.random.split(key)
    o, s = self._reset(k_reset)
    obs = self._obs(o)
    info = {"collision": jnp.asarray(False), "key": key, "episode_metrics": zero_metrics(),
            "final_obs": obs}
    return State(data=s, obs=obs, reward=jnp.float32(0), done=jnp.asarray(False),
                 truncated=jnp.asarray(False), metrics=zero_metrics(), info=info)

  def step(self, state: State, action) -> State:
    key, k_step, k_reset = jax.random.split(state.info["key"], 3)
    o, s, reward, done, _ = self.env.step_env(k_step, state.data, action, self.params)
    s = jax.tree.map(jnp.asarray, s)
    reward = jnp.asarray(reward, jnp.float32)
    done = jnp.asarray(done, bool)
    limit = self.options.max_episode_steps
    steps = state.metrics["episode_length"] + 1
    truncated = ~done & (steps >= limit) if limit else jnp.asarray(False)
    ended = done | truncated
    metrics = episode_metrics(state.metrics, reward, reward < 0, done & (reward > 0))
    o_new, s_new = self._reset(k_reset)
    obs = self._obs(o)
    fresh = restart_where(ended, (self._obs(o_new), s_new, zero_metrics()), (obs, s, metrics))
    info = {"collision": reward < 0, "key": key, "episode_metrics": metrics, "final_obs": obs}
    return State(data=fresh[1], obs=fresh[0], reward=reward, done=done, truncated=truncated,
                 metrics=fresh[2], info=info)
