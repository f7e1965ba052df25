"""A tabular MDP as an env for the deep learner: the grid world of Figs 1-3 with one-hot
observations, so that the deep agents (`deep.agent.make_train`) can be checked against exact
QVI and the tabular learner on a task whose answer is known (tests/test_deep_wiring.py).

It keeps the learner's env contract (`envs.base`: `State` with the MDP state index as its
`data`; `reset(key, variant)`, `step(state, action)`, auto-reset by `where`, `info["final_obs"]`,
`info["collision"]` and the episode metrics), with a bump (a negative reward) in the role of
a wall contact.
"""
from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from softdmp_jax.envs.base import Env, State, zero_metrics
from softdmp_jax.tabular.mdp import TabularMDP


@dataclasses.dataclass(frozen=True)
class GridOptions:
  """What the deep learner reads off an env's options."""

  max_episode_steps: int = 200
  final_obs: bool = True


class GridEnv(Env):
  """A deterministic TabularMDP (`next_state` set) as an env: observation {"state": one-hot
  [S]}; an episode ends in an absorbing state (done) or after max_episode_steps (truncated,
  which bootstraps); every episode starts at `mdp.start`."""

  def __init__(self, mdp: TabularMDP, max_episode_steps: int = 200):
    if mdp.next_state is None:
      raise ValueError("GridEnv needs a deterministic MDP (next_state set)")
    self.mdp, self.num_actions = mdp, mdp.num_actions
    self.options = GridOptions(max_episode_steps=max_episode_steps)
    self._r_sa = mdp.expected_reward()

  def _obs(self, s) -> dict:
    return {"state": jax.nn.one_hot(s, self.mdp.num_states, dtype=jnp.float32)}

  def reset(self, key, maze=0) -> State:
    s = jnp.asarray(self.mdp.start, jnp.int32)
    obs = self._obs(s)
    info = {"collision": jnp.asarray(False), "key": key, "maze": jnp.asarray(maze, jnp.int32),
            "episode_metrics": zero_metrics(), "final_obs": obs}
    return State(data=s, obs=obs, reward=jnp.float32(0), done=jnp.asarray(False),
                 truncated=jnp.asarray(False), metrics=zero_metrics(), info=info)

  def step(self, state: State, action) -> State:
    s2 = self.mdp.next_state[state.data, action]
    reward = self._r_sa[state.data, action]
    reached = self.mdp.absorbing[s2]
    bump = reward < 0
    steps = state.metrics["episode_length"] + 1
    truncated = (steps >= self.options.max_episode_steps) & ~reached
    ended = reached | truncated
    metrics = {"episode_length": steps,
               "collisions": state.metrics["collisions"] + bump.astype(jnp.int32),
               "success": reached}
    s_next = jnp.where(ended, jnp.asarray(self.mdp.start, jnp.int32), s2)
    info = {"collision": bump, "key": state.info["key"], "maze": state.info["maze"],
            "episode_metrics": metrics, "final_obs": self._obs(s2)}
    return State(data=s_next, obs=self._obs(s_next), reward=reward.astype(jnp.float32),
                 done=reached, truncated=truncated,
                 metrics=jax.tree.map(lambda m, z: jnp.where(ended, z, m), metrics,
                                      zero_metrics()),
                 info=info)


class OneHotLinearQ(nn.Module):
  """Q(s, .) = W[s] from a one-hot observation: the tabular learner's table as a "network"
  (no bias, W = 0 at the start like the tabular Q)."""

  num_actions: int

  @nn.compact
  def __call__(self, obs: dict) -> jax.Array:
    return nn.Dense(self.num_actions, use_bias=False, kernel_init=nn.initializers.zeros)(
        obs["state"])
