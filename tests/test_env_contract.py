"""The learner's env contract (envs.base) and the gymnax adapter: softDMP learns bsuite's
Catch through the shipped sweep config."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from softdmp_jax import sweeps
from softdmp_jax.config import ConfigError, load_config
from softdmp_jax.envs.adapters.gymnax import make_gymnax_env
from softdmp_jax.envs.base import EnvContractError, State, check_env
from softdmp_jax.envs.grid_env import GridEnv
from softdmp_jax.tabular.mdp import grid_maze


def test_the_shipped_envs_keep_the_contract():
  for env in (make_gymnax_env("Catch-bsuite"), GridEnv(grid_maze())):
    state = check_env(env)
    assert isinstance(state, State) and state.reward.shape == ()


class _NoFinalObs(GridEnv):
  def step(self, state, action):
    nxt = super().step(state, action)
    info = {k: v for k, v in nxt.info.items() if k != "final_obs"}
    return nxt.replace(info=info)


def test_an_env_that_breaks_the_contract_is_named():
  with pytest.raises(EnvContractError, match=r"_NoFinalObs.step: State.info lacks \['final_obs'\]"):
    check_env(_NoFinalObs(grid_maze()))


def test_gymnax_adapter_auto_resets_and_keeps_the_final_observation():
  env = make_gymnax_env("Catch-bsuite")
  state = env.reset(jax.random.key(0))
  step = jax.jit(env.step)
  ends = 0
  for _ in range(20):  # Catch's episodes last 9 steps
    nxt = step(state, jnp.int32(1))
    if bool(nxt.done):
      ends += 1
      assert bool(nxt.info["episode_metrics"]["success"]) == bool(nxt.reward > 0)
      assert int(nxt.info["episode_metrics"]["episode_length"]) == 9
      assert int(nxt.metrics["episode_length"]) == 0  # the new episode's
      # s' is the state the action reached (the ball on the paddle's row), not the reset
      assert not np.array_equal(nxt.info["final_obs"]["obs"], nxt.obs["obs"])
    else:
      np.testing.assert_array_equal(nxt.info["final_obs"]["obs"], nxt.obs["obs"])
    state = nxt
  assert ends == 2


def test_an_unknown_gymnax_env_is_a_config_error():
  cfg = load_config("catch", ["env.name='Catch-bsuit'"])
  with pytest.raises(ConfigError, match="unknown gymnax env 'Catch-bsuit'"):
    sweeps.prepare([cfg])


def test_softdmp_learns_catch_from_the_sweep_config(tmp_path):
  """Random play catches about 1 ball in 5; softDMP-sep catches most of them by the end,
  and both its modules trained, Q- on the negative buffer's transitions."""
  cfg = load_config("catch", ["learning.seeds=2"], methods=["softdmp_sep"])
  [folder] = sweeps.execute(sweeps.prepare([cfg], tmp_path), progress=False, log=lambda *_: None)
  agents = np.load(folder / "agents.npz")
  for j in range(2):
    n = int(agents["count"][j])
    success = agents["success"][j, :n]
    assert success[: n // 4].mean() < 0.45 < 0.6 < success[-n // 4:].mean()
    assert (agents["updates"][j] > 0).all()  # Q+ and Q- both learned
    assert agents["replay_added"][j, 1] > 0  # the negative buffer got transitions
