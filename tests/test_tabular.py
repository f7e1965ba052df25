"""Tabular MDPs and exact QVI against float64 NumPy references and the paper's closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from softdmp_jax.tabular import mdp as mdps
from softdmp_jax.tabular.qvi import (greedy_steps_to_goal, maxpain_behaviour, maxpain_qvi,
                                     policy_outcomes, q_value_iteration)
from softdmp_jax.tabular.reference import (absorption_np, maxpain_behaviour_np,
                                           q_value_iteration_np)

INF = float("inf")
FIG5_ETAS = (-INF, -1000, -100, -10, -1, -0.1, -0.01, 0, 0.01, 0.1, 1, 10, 100, 1000, INF)


@pytest.fixture(scope="module")
def grid():
  return mdps.grid_maze()


@pytest.fixture(scope="module")
def chain():
  return mdps.chain()


def test_grid_layout_matches_notes(grid):
  assert grid.num_states == 81 - 5 and grid.num_actions == 5
  assert grid.cells[int(grid.start)] == (4, 3)
  (goal,) = np.flatnonzero(np.asarray(grid.absorbing))
  assert grid.cells[goal] == (4, 5)
  walls = {(r, c) for r, row in enumerate(grid.layout) for c, ch in enumerate(row) if ch == "#"}
  assert walls == {(r, 4) for r in range(1, 6)}
  np.testing.assert_allclose(np.asarray(grid.transitions).sum(-1), 1.0)


def test_chain_layout(chain):
  r = np.asarray(chain.expected_reward())
  assert r.shape == (21, 3)
  np.testing.assert_allclose(r[[0, -1]], -0.1)
  np.testing.assert_allclose(r[1:-1], 0.0)
  ns = np.asarray(chain.next_state)
  assert ns[0, 0] == 0 and ns[-1, 1] == 20 and ns[5, 0] == 4 and ns[5, 1] == 6 and ns[5, 2] == 5
  assert not np.asarray(chain.absorbing).any()


@pytest.mark.parametrize("which", ["chain", "grid"])
def test_qvi_matches_float64_reference_all_fig5_etas(which, chain, grid):
  m = chain if which == "chain" else grid
  res = jax.jit(lambda e: q_value_iteration(m, e, 0.9, tol=5e-7))(
      jnp.asarray(FIG5_ETAS, jnp.float32))
  for i, eta in enumerate(FIG5_ETAS):
    q_ref, v_ref, _ = q_value_iteration_np(m.transitions, m.rewards, m.absorbing, eta, 0.9,
                                           tol=1e-12)
    np.testing.assert_allclose(res.q[i], q_ref, atol=1e-5, err_msg=f"eta={eta}")
    np.testing.assert_allclose(res.v[i], v_ref, atol=1e-5, err_msg=f"eta={eta}")
  assert np.all(np.asarray(res.residual) <= 5e-7)


def test_grid_min_levels_and_max_zero(grid):
  # tol = 0: iterate to the float32 fixed point itself
  res = q_value_iteration(grid, jnp.asarray([-INF, INF]), 0.9, tol=0.0, max_iters=2000)
  assert np.all(np.asarray(res.iterations) < 2000)
  v_min, v_max = np.asarray(res.v[0]), np.asarray(res.v[1])
  goal = np.asarray(grid.absorbing)
  assert v_min[goal] == 0.0
  levels = np.unique(np.round(v_min[~goal], 6))
  np.testing.assert_allclose(levels, [-1.0, -0.9, -0.81], atol=1e-6)
  np.testing.assert_allclose(v_min[~goal], np.round(v_min[~goal], 2), atol=1e-5)
  assert np.all(v_max == 0.0)


def test_batched_eta_gamma_vmap_and_mdp_batch(chain):
  etas = jnp.asarray([-10.0, 0.0, 10.0])
  gammas = jnp.asarray([0.5, 0.9])
  grid_res = q_value_iteration(chain, etas[:, None], gammas[None, :])
  assert grid_res.q.shape == (3, 2, 21, 3) and grid_res.iterations.shape == (3, 2)
  one = q_value_iteration(chain, 10.0, 0.5)
  np.testing.assert_allclose(grid_res.q[2, 0], one.q, rtol=1e-6, atol=1e-8)
  by_vmap = jax.vmap(q_value_iteration, in_axes=(None, 0, None))(chain, etas, 0.9)
  # the vmap is the batched call (its custom batching rule): the same lanes, bit for bit
  batched = q_value_iteration(chain, etas, 0.9)
  for field in ("q", "v", "iterations", "residual"):
    np.testing.assert_array_equal(getattr(by_vmap, field), getattr(batched, field))
  np.testing.assert_allclose(by_vmap.q, grid_res.q[:, 1], atol=1e-6)  # op order differs
  nested = jax.jit(jax.vmap(jax.vmap(lambda e, g: q_value_iteration(chain, e, g).v,
                                     in_axes=(None, 0)), in_axes=(0, None)))(etas, gammas)
  np.testing.assert_array_equal(nested, grid_res.v)
  # A batch of same-shape MDPs (different edge rewards) under vmap.
  batch = jax.tree.map(lambda *x: jnp.stack(x), mdps.chain(edge_reward=-0.1),
                       mdps.chain(edge_reward=-0.2))
  res = jax.vmap(lambda m: q_value_iteration(m, -INF, 0.9, tol=0.0, max_iters=3000))(batch)
  np.testing.assert_allclose(res.v[1], 2 * res.v[0], rtol=1e-5)


def test_chunking_does_not_change_results(chain):
  etas = jnp.linspace(-50.0, 50.0, 37)
  a = q_value_iteration(chain, etas, 0.9, chunk=5)
  b = q_value_iteration(chain, etas, 0.9, chunk=64)
  np.testing.assert_array_equal(a.q, b.q)
  np.testing.assert_array_equal(a.iterations, b.iterations)


def test_dense_path_equals_gather_path(grid):
  dense = grid.replace(next_state=None)
  a = q_value_iteration(grid, -3.0, 0.9)
  b = q_value_iteration(dense, -3.0, 0.9)
  np.testing.assert_allclose(a.q, b.q, atol=1e-6)


@pytest.mark.parametrize("text, fragment", [
    ("...\n..\nS.G\n", "line 2 has 2 cells"),
    ("S.x\n..G\n", "unknown cell characters ['x']"),
    ("...\n..G\n", "exactly one 'S'"),
    ("S.G\n..G\n", "exactly one 'G'"),
    ("; only a comment\n", "empty"),
])
def test_malformed_grid_gives_one_clear_error(text, fragment):
  with pytest.raises(mdps.MazeFormatError, match=None) as err:
    mdps.grid_maze(text)
  assert fragment in str(err.value)


def test_unknown_grid_name():
  with pytest.raises(FileNotFoundError, match="gridworld_umaze_9x9"):
    mdps.grid_maze("no_such_maze")


def test_next_state_is_derived_or_checked(grid):
  """A cached next_state that disagrees with the transitions is an error, never a stale
  gather (issue 16: random 30-state MDPs built by replace() gave QVI errors of 0.5 to 3.4)."""
  rng = np.random.default_rng(0)
  p = rng.dirichlet(np.ones(30), size=(30, 5)).astype(np.float32)
  r = rng.normal(size=(30, 5, 30)).astype(np.float32)
  chain30 = mdps.chain(30)
  with pytest.raises(ValueError, match="next_state disagrees with transitions"):
    chain30.replace(transitions=jnp.asarray(p[:, :3]))
  random_mdp = mdps.TabularMDP.from_arrays(p, r, np.zeros(30, bool), 0)
  assert random_mdp.next_state is None  # stochastic: the dense path
  q_ref, _, _ = q_value_iteration_np(p, r, np.zeros(30, bool), 2.0, 0.9)
  np.testing.assert_allclose(q_value_iteration(random_mdp, 2.0, 0.9).q, q_ref, atol=2e-4)
  moved = np.asarray(grid.transitions).copy()
  moved[3, 1] = 0.0
  moved[3, 1, 5] = 1.0
  rebuilt = mdps.TabularMDP.from_arrays(moved, grid.rewards, grid.absorbing, grid.start)
  assert int(rebuilt.next_state[3, 1]) == 5  # deterministic: next_state derived
  dense = grid.replace(transitions=jnp.asarray(moved), next_state=None)
  np.testing.assert_allclose(q_value_iteration(rebuilt, 1.0, 0.9).q,
                             q_value_iteration(dense, 1.0, 0.9).q, atol=1e-6)
  jax.tree.map(lambda x: 0, grid)  # placeholder leaves (tree maps, in_axes) are not checked


def _moves_to(m, targets):
  """Fewest moves from each state to any of `targets` (breadth-first, over next_state)."""
  ns, dist = np.asarray(m.next_state), np.full(m.num_states, np.inf)
  dist[targets] = 0
  frontier = list(targets)
  while frontier:
    reached = [s for s in range(m.num_states) if dist[s] == np.inf
               and not m.absorbing[s] and np.isin(ns[s], frontier).any()]
    for s in reached:
      dist[s] = dist[frontier[0]] + 1
    frontier = reached
  return dist


def _greedy_np(next_state, absorbing, start, q, max_steps):
  s = int(start)
  for step in range(max_steps + 1):
    if absorbing[s]:
      return step
    s = int(next_state[s, int(np.argmax(q[s]))])
  return -1


@pytest.mark.slow
def test_greedy_on_the_mean_backup_parks_away_from_the_goal():
  """A 27x27 U-maze with the Turtlebot task's rewards (bump -0.5, goal +5, gamma 0.99): acting
  greedily on Q*_eta reaches the goal by the shortest path at eta = +inf, and never at eta =
  0, whose fixed point is the uniform walk's value; without the wall penalty it does. The
  rollout is checked against a NumPy one on the float64 reference's Q, under jit and vmap."""
  etas = jnp.asarray([0.0, 1.0, INF])
  rollout = jax.jit(jax.vmap(greedy_steps_to_goal, in_axes=(None, 0, None)), static_argnums=2)
  steps = {}
  for bump in (-0.5, 0.0):
    m = mdps.grid_maze(mdps.scaled_umaze_text(3), bump_reward=bump, goal_reward=5.0)
    ns, ab = np.asarray(m.next_state), np.asarray(m.absorbing)
    res = q_value_iteration(m, etas, 0.99, tol=1e-6, max_iters=20_000)
    steps[bump] = [int(x) for x in rollout(m, res.q, 500)]
    ref = [_greedy_np(ns, ab, m.start, q_value_iteration_np(
        m.transitions, m.rewards, m.absorbing, float(e), 0.99, tol=1e-9, max_iters=20_000)[0],
        500) for e in etas]
    assert steps[bump] == ref
  # the walls, and so the fewest moves, are the same at either bump reward
  shortest = _moves_to(m, np.flatnonzero(ab))[m.start]
  assert shortest == 16
  assert steps[-0.5][0] == -1 and steps[-0.5][2] == shortest
  assert steps[0.0] == [shortest] * 3
  assert 0 < steps[-0.5][1] <= 2 * shortest  # eta 1 still finds the goal, by a longer way


def test_scaled_umaze_is_the_grid_world_at_scale_one():
  assert mdps.read_grid(mdps.scaled_umaze_text(1))[1] == list(mdps.grid_maze().layout)
  with pytest.raises(ValueError, match="positive int"):
    mdps.scaled_umaze_text(0)


def test_greedy_steps_needs_a_deterministic_mdp(chain):
  stochastic = chain.replace(next_state=None)
  with pytest.raises(ValueError, match="deterministic"):
    greedy_steps_to_goal(stochastic, jnp.zeros((21, 3)), 10)


def test_policy_outcomes_match_the_absorbing_chains_fundamental_matrix():
  """The pushed-forward state distribution gives the closed form's expected steps and bumps
  of the uniform walk on the grid world, and epsilon 1 turns any policy into that walk."""
  m = mdps.grid_maze(goal_reward=1.0)
  uniform = jnp.full((m.num_states, m.num_actions), 1.0 / m.num_actions)
  steps, bumps = absorption_np(m.transitions, m.rewards, m.absorbing, m.start, np.asarray(uniform))
  fixed = jax.nn.one_hot(jnp.zeros(m.num_states, jnp.int32), m.num_actions)
  run = jax.jit(jax.vmap(lambda pi, eps: policy_outcomes(m, pi, 40_000, eps)))
  out = run(jnp.stack([uniform, fixed]), jnp.array([0.0, 1.0]))
  for i in range(2):
    assert float(out["reach"][i]) == pytest.approx(1.0, abs=1e-4)
    assert float(out["steps"][i]) == pytest.approx(steps, rel=1e-3)
    assert float(out["bumps"][i]) == pytest.approx(bumps, rel=1e-3)
    assert float(out["visits"][i].sum()) == pytest.approx(float(out["steps"][i]), rel=1e-6)
  assert steps > 100 and bumps > 10  # a long, wall-bumping walk: the check has teeth


def test_maxpain_fixed_points_and_behaviour_match_a_float64_reference():
  """maxpain_qvi's modules and the mixture over them equal float64 NumPy, and so do the
  expected steps and bumps of that soft behaviour policy from the start."""
  m = mdps.grid_maze(bump_reward=-0.2, goal_reward=1.0)  # where each sub-policy acts in part
  eta_p, eta_m, g_p, g_m = 10.0, -10.0, 0.99, 0.9
  plus, minus = maxpain_qvi(m, eta_p, eta_m, g_p, g_m)
  r_plus, r_minus = np.maximum(m.rewards, 0), np.minimum(m.rewards, 0)
  q_p, _, _ = q_value_iteration_np(m.transitions, r_plus, m.absorbing, eta_p, g_p)
  q_m, _, _ = q_value_iteration_np(m.transitions, r_minus, m.absorbing, eta_m, g_m)
  np.testing.assert_allclose(plus.q, q_p, atol=1e-4)
  np.testing.assert_allclose(minus.q, q_m, atol=1e-4)
  pi, w = maxpain_behaviour(plus.q, minus.q, eta_p, eta_m)
  pi_np, w_np = maxpain_behaviour_np(q_p, q_m, eta_p, eta_m)
  assert 10 < w_np.sum() < m.num_states - 10  # both sub-policies act in many states
  np.testing.assert_array_equal(np.asarray(w), w_np)
  np.testing.assert_allclose(pi, pi_np, atol=1e-4)
  out = policy_outcomes(m, pi, 20_000)
  steps, bumps = absorption_np(m.transitions, m.rewards, m.absorbing, m.start, pi_np)
  assert float(out["steps"]) == pytest.approx(steps, rel=1e-3)
  assert float(out["bumps"]) == pytest.approx(bumps, rel=1e-3, abs=1e-5)


@pytest.mark.parametrize("gamma_plus", [0.99, 0.9])
def test_dmp_acts_from_pi_plus_where_the_discounted_goal_outweighs_the_nearest_wall(gamma_plus):
  """DMP's exact modules on a robot maze's cells: V+* = 5 gamma+^(d - 1), d moves to the goal,
  and |V-*| = 5 x 0.9^k, k moves to a cell where a bump can happen (bumping for ever there is
  -0.5 / (1 - 0.9)), so the hard-max weight is 1 exactly where gamma+^(d - 1) >= 0.9^k."""
  m = mdps.layout_grid_maze("umaze", bump_reward=-0.5, goal_reward=5.0)
  plus, minus = maxpain_qvi(m, INF, -INF, gamma_plus, 0.9)
  _, w = maxpain_behaviour(plus.q, minus.q, INF, -INF)
  d = _moves_to(m, list(np.flatnonzero(m.absorbing)))
  k = _moves_to(m, list(np.flatnonzero((np.asarray(m.expected_reward()) < 0).any(1))))
  live = ~np.asarray(m.absorbing)
  rule = gamma_plus ** (d - 1) >= 0.9 ** k
  np.testing.assert_array_equal(np.asarray(w)[live], rule[live])
  assert 10 < rule[live].sum() < live.sum() - 10
