"""The tabular learner against a plain float64 Python loop fed the same random numbers."""
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from softdmp_jax.random import counter_uniforms
from softdmp_jax.tabular.learning import TabularConfig, TabularHParams, chunk_uniforms, make_train
from softdmp_jax.tabular.mdp import grid_maze
from softdmp_jax.tabular.reference import tabular_learning_np

INF = float("inf")
CHUNK, N_CHUNKS, MAX_LEN = 400, 2, 40


@pytest.fixture(scope="module")
def grid():
  return grid_maze()


def run_jax(grid, method, hp, keys):
  cfg = TabularConfig(method=method, n_steps=CHUNK * N_CHUNKS, chunk_steps=CHUNK,
                      max_episode_steps=MAX_LEN, max_episodes=100)
  return jax.jit(make_train(grid, cfg).train)(keys, hp)


def run_reference(grid, method, etas, key):
  us = []
  for _ in range(N_CHUNKS):
    key, u = chunk_uniforms(key, CHUNK)
    us.append(np.asarray(u))
  m = len(etas)
  return tabular_learning_np(np.asarray(grid.next_state), np.asarray(grid.expected_reward()),
                             np.asarray(grid.absorbing), int(grid.start), method, etas,
                             [0.1] * m, [0.9] * m, 0.1, np.concatenate(us), MAX_LEN)


@pytest.mark.parametrize("method, etas", [
    ("sql", [INF]), ("sql", [-2.0]), ("softdmp_one", [INF, -INF]), ("softdmp_sep", [3.0, -5.0]),
])
def test_matches_python_reference(grid, method, etas):
  keys = jax.random.split(jax.random.key(7), 2)
  hp = (TabularHParams.sql(jnp.full(2, etas[0])) if method == "sql" else
        TabularHParams.maxpain(jnp.full(2, etas[0]), jnp.full(2, etas[1])))
  state = run_jax(grid, method, hp, keys)
  for agent in range(2):
    q_ref, episodes = run_reference(grid, method, etas, keys[agent])
    n = int(state.records.count[agent])
    assert n == len(episodes) and n > 3
    ref = np.asarray(episodes, dtype=np.float64)
    np.testing.assert_array_equal(state.records.length[agent, :n], ref[:, 0])
    np.testing.assert_allclose(state.records.ret[agent, :n], ref[:, 1], atol=1e-5)
    np.testing.assert_array_equal(state.records.success[agent, :n], ref[:, 2].astype(bool))
    np.testing.assert_allclose(np.moveaxis(np.asarray(state.q[agent]), 1, 0), q_ref, atol=1e-5)


def test_dmp_on_punishment_only_task_is_min_operator_with_flipped_policy(grid):
  # With R <= 0, Q+ stays 0, and DMP's behaviour reduces to the flipped min-operator policy.
  keys = jax.random.split(jax.random.key(3), 3)
  dmp = run_jax(grid, "softdmp_one", TabularHParams.maxpain(jnp.full(3, INF), jnp.full(3, -INF)),
                keys)
  sql_min = run_jax(grid, "sql", TabularHParams.sql(jnp.full(3, -INF)), keys)
  np.testing.assert_array_equal(dmp.q[:, :, 0], 0.0)
  np.testing.assert_array_equal(dmp.q[:, :, 1], sql_min.q[:, :, 0])
  np.testing.assert_array_equal(dmp.records.length, sql_min.records.length)


def test_agent_does_not_depend_on_its_batch(grid):
  keys = jax.random.split(jax.random.key(11), 4)
  etas = jnp.asarray([INF, -INF, INF, -INF])
  batch = run_jax(grid, "sql", TabularHParams.sql(etas), keys)
  alone = run_jax(grid, "sql", TabularHParams.sql(etas[1:2]), keys[1:2])
  np.testing.assert_allclose(batch.q[1], alone.q[0], rtol=1e-6, atol=1e-9)  # FMA grouping
  np.testing.assert_array_equal(batch.records.length[1], alone.records.length[0])


def test_hparams_need_matching_modules(grid):
  with pytest.raises(ValueError, match="2 module"):
    run_jax(grid, "softdmp_one", TabularHParams.sql(jnp.zeros(1)), jax.random.split(jax.random.key(0), 1))
  with pytest.raises(ValueError, match="unknown tabular method"):
    TabularConfig(method="dqn")


def test_counter_uniforms_statistics():
  u = np.asarray(counter_uniforms(jax.random.key(0), (200_000,)), np.float64)
  assert u.min() >= 0.0 and u.max() < 1.0
  assert abs(u.mean() - 0.5) < 3e-3 and abs(u.var() - 1 / 12) < 2e-3
  counts = np.bincount((u * 64).astype(int), minlength=64)
  chi2 = ((counts - len(u) / 64) ** 2 / (len(u) / 64)).sum()
  assert chi2 < 120, chi2  # 63 dof: p ~ 1e-5 at 120
  assert abs(np.corrcoef(u[:-1], u[1:])[0, 1]) < 0.01
  v = np.asarray(counter_uniforms(jax.random.key(1), (200_000,)), np.float64)
  assert abs(np.corrcoef(u, v)[0, 1]) < 0.01


SHARD_SCRIPT = textwrap.dedent("""
  import jax, jax.numpy as jnp, numpy as np
  from softdmp_jax.parallel import sharded
  from softdmp_jax.tabular.learning import TabularConfig, TabularHParams, make_train
  from softdmp_jax.tabular.mdp import chain, grid_maze
  from softdmp_jax.tabular.qvi import q_value_iteration
  assert len(jax.devices()) == 4, jax.devices()
  c = chain()
  etas = jnp.linspace(-30.0, 30.0, 37)
  one = jax.jit(lambda e: q_value_iteration(c, e, 0.9, chunk=8))(etas)
  many = sharded(lambda e: q_value_iteration(c, e, 0.9, chunk=8))(etas)
  np.testing.assert_array_equal(one.q, many.q)
  train = make_train(grid_maze(), TabularConfig("softdmp_sep", n_steps=300, chunk_steps=150,
                                                max_episode_steps=40, max_episodes=20)).train
  hp = TabularHParams.maxpain(jnp.linspace(0, 9, 7), -jnp.linspace(0, 9, 7))
  keys = jax.random.split(jax.random.key(0), 7)
  a, b = jax.jit(train)(keys, hp), sharded(train)(keys, hp)
  strip = lambda s: s.replace(key=jax.random.key_data(s.key))
  jax.tree.map(np.testing.assert_array_equal, strip(a), strip(b))
  print("OK")
""")


@pytest.mark.slow
def test_sharded_over_forced_cpu_devices_equals_single_device():
  from conftest import subprocess_env
  env = subprocess_env(host_devices=4, JAX_PLATFORMS="cpu")
  out = subprocess.run([sys.executable, "-c", SHARD_SCRIPT], env=env, capture_output=True,
                       text=True, timeout=600)
  assert out.returncode == 0 and "OK" in out.stdout, out.stderr[-3000:]
