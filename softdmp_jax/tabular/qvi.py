"""Exact soft Q value iteration, Q <- r + gamma E[MM_eta Q(s', .)] ([softDMP] Eqs. (2)-(4), V.A)."""
from __future__ import annotations

import math

import chex
import flax.struct
import jax
import jax.numpy as jnp

from softdmp_jax.operators import mellowmax, split_reward
from softdmp_jax.policies import BEHAVIOURS, HParams, acting_etas, acts_from_plus, behaviour_probs
from softdmp_jax.tabular.mdp import TabularMDP


@flax.struct.dataclass
class QVIResult:
  """Batch shape B = broadcast shape of (eta, gamma).

  q: Q*_eta, B + [S, A]. v: V*_eta = MM_eta Q*, B + [S] (0 at absorbing states).
  iterations: B, sweeps until this lane's residual was first seen <= tol (checked every
  `check_every` sweeps, so a multiple of it); the lane's Q is frozen there. residual: B,
  the lane's residual at that last check (> tol only if max_iters was hit).
  """

  q: jax.Array
  v: jax.Array
  iterations: jax.Array
  residual: jax.Array


def state_values(mdp: TabularMDP, q: jax.Array, eta, axis: int = -1) -> jax.Array:
  """V(s) = MM_eta Q(s, .), and 0 at absorbing states ([softDMP] Eq. (2)).

  `q` has its state axis just before the action `axis`, and any batch axes after it
  broadcast against `eta`.
  """
  v = mellowmax(q, eta, axis=axis)
  absorbing = mdp.absorbing.reshape(mdp.absorbing.shape + (1,) * (v.ndim - 1))
  return jnp.where(absorbing, 0.0, v)


def expected_next_value(mdp: TabularMDP, v: jax.Array) -> jax.Array:
  """E[V(s') | s, a] for v of shape [S, ...]: a gather for deterministic MDPs (O(S A) per
  sweep instead of the dense O(S^2 A) matmul), else a contraction with P."""
  if mdp.next_state is not None:
    return v[mdp.next_state]
  return jnp.einsum("sat,t...->sa...", mdp.transitions, v)


def bellman_backup(mdp: TabularMDP, q: jax.Array, eta, gamma, r_sa=None) -> jax.Array:
  """(T_eta Q)(s, a) = r(s, a) + gamma E[MM_eta Q(s', .)] for Q of shape [S, A, lanes...]."""
  r_sa = mdp.expected_reward() if r_sa is None else r_sa
  r_sa = r_sa.reshape(r_sa.shape + (1,) * (q.ndim - 2))
  return r_sa + gamma * expected_next_value(mdp, state_values(mdp, q, eta, axis=1))


def _qvi_lanes(mdp: TabularMDP, eta, gamma, tol, max_iters, check_every):
  """QVI for a vector of lanes, iterating V = MM_eta(r + gamma E V) on V [S, L] (lanes minor,
  so the action reduction is a vector op); Q is formed once at the end. The Q iterates are
  those of Q <- T Q from Q = 0, since Q_k+1 = r + gamma E V_k."""
  r_sa = mdp.expected_reward()
  r = r_sa.reshape(r_sa.shape + (1,))

  def sweep(v):
    return state_values(mdp, r + gamma * expected_next_value(mdp, v), eta, axis=1)

  def cond(carry):
    _, it, res, _ = carry
    return (jnp.max(res) > tol) & (it < max_iters)

  def body(carry):
    v, it, res, iters = carry
    v_prev = v
    for _ in range(check_every - 1):
      v_prev = sweep(v_prev)
    v_new = sweep(v_prev)
    # sup|Q_k+1 - Q_k| = gamma sup|E (V_k - V_k-1)| <= gamma sup|V_k - V_k-1| (equal when
    # every state is some successor). A converged lane is frozen, so its result does not
    # depend on which lanes share its chunk (a sharded run equals a single-device one).
    active = res > tol
    res = jnp.where(active, gamma * jnp.max(jnp.abs(v_new - v_prev), axis=0), res)
    return (jnp.where(active, v_new, v), it + check_every, res,
            jnp.where(active, it + check_every, iters))

  n_lanes = eta.shape[0]
  init = (jnp.zeros((mdp.num_states, n_lanes), r_sa.dtype), jnp.asarray(0, jnp.int32),
          jnp.full((n_lanes,), jnp.inf, r_sa.dtype), jnp.zeros((n_lanes,), jnp.int32))
  v, _, res, iters = jax.lax.while_loop(cond, body, init)
  q = r + gamma * expected_next_value(mdp, v)
  return jnp.moveaxis(q, -1, 0), jnp.moveaxis(state_values(mdp, q, eta, axis=1), -1, 0), iters, res


def q_value_iteration(mdp: TabularMDP, eta, gamma, tol: float = 1e-6, max_iters: int = 10_000,
                      *, chunk: int | None = None, check_every: int = 8) -> QVIResult:
  """Iterate the soft Bellman operator from Q = 0 until sup|Q_k+1 - Q_k| <= tol.

  (The residual used is gamma sup_s |V_k+1(s) - V_k(s)|, which bounds sup|Q_k+1 - Q_k| from
  above and equals it when every state is the successor of some state-action pair.)

  The operator is a gamma-contraction for every eta (mellowmax is a non-expansion), so the
  iteration converges from any start. `eta` and `gamma` may be arrays of any broadcastable
  shapes B (for example a whole eta grid): the lanes are laid on the minor axis of Q, split
  into chunks of `chunk` lanes that stay in cache, and each chunk runs its own `while_loop`
  until its slowest lane converges. Pure and jit-able; eta and gamma may be traced.
  `jax.vmap` over eta or gamma takes the same path as passing the batch as an array (a
  custom batching rule), and a vmap over a batch of same-shape MDPs works too. (The custom
  rule has no derivative rule: differentiate the fixed point, not the iteration.)

  Args:
    mdp: the MDP.
    eta: entropy parameter(s) in [-inf, +inf], shape broadcastable with `gamma`.
    gamma: discount(s) in [0, 1).
    tol: sup-norm tolerance on successive Q iterates.
    max_iters: cap on sweeps.
    chunk: lanes per while-loop (static); default 256 on a CPU (cache-sized), all lanes in
      one loop on an accelerator (fewer, larger kernels).
    check_every: sweeps between convergence checks (static).

  Returns:
    QVIResult with batch shape B.
  """
  dtype = mdp.transitions.dtype
  eta, gamma = jnp.broadcast_arrays(jnp.asarray(eta, dtype), jnp.asarray(gamma, dtype))
  return _qvi_batched(tol, max_iters, chunk, check_every)(mdp, eta, gamma)


def _qvi_batched(tol, max_iters, chunk, check_every):
  """QVI of an (eta, gamma) batch of one shape, as a function whose `jax.vmap` over eta or
  gamma is the same call on the larger batch (so a vmapped call lays its lanes out on the
  minor axis and chunks them like a batched one, instead of vmapping the while loops: 18x
  slower on the 2-core CPU). A vmap over the MDP falls back to JAX's own batching."""

  @jax.custom_batching.custom_vmap
  def qvi(mdp, eta, gamma):
    return _qvi_impl(mdp, eta, gamma, tol, max_iters, chunk, check_every)

  @qvi.def_vmap
  def rule(axis_size, in_batched, mdp, eta, gamma):
    mdp_batched, eta_batched, gamma_batched = in_batched
    if any(jax.tree.leaves(mdp_batched)):
      axes = jax.tree.map(lambda b: 0 if b else None, mdp_batched)
      out = jax.vmap(lambda m, e, g: _qvi_impl(m, e, g, tol, max_iters, chunk, check_every),
                     in_axes=(axes, 0 if eta_batched else None, 0 if gamma_batched else None)
                     )(mdp, eta, gamma)
    else:
      lead = lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + x.shape)
      out = qvi(mdp, lead(eta, eta_batched), lead(gamma, gamma_batched))
    return out, jax.tree.map(lambda _: True, out)

  return qvi


def _qvi_impl(mdp, eta, gamma, tol, max_iters, chunk, check_every) -> QVIResult:
  eta, gamma = jnp.broadcast_arrays(eta, gamma)
  batch = eta.shape
  n = math.prod(batch)
  if chunk is None:
    chunk = 256 if jax.default_backend() == "cpu" else n
  chunk = max(1, min(chunk, n))
  n_chunks = -(-n // chunk)
  pad = n_chunks * chunk - n

  def lanes(x):  # pad by repeating the last lane, so padding converges with the rest
    x = x.reshape(-1)
    return jnp.concatenate([x, jnp.broadcast_to(x[-1:], (pad,))]).reshape(n_chunks, chunk)

  q, v, iters, res = jax.lax.map(
      lambda eg: _qvi_lanes(mdp, eg[0], eg[1], tol, max_iters, check_every),
      (lanes(eta), lanes(gamma)))
  unflat = lambda x: x.reshape((-1,) + x.shape[2:])[:n].reshape(batch + x.shape[2:])
  return QVIResult(q=unflat(q), v=unflat(v), iterations=unflat(iters), residual=unflat(res))


def greedy_steps_to_goal(mdp: TabularMDP, q: jax.Array, max_steps: int) -> jax.Array:
  """Steps the greedy policy argmax_a Q(s, a) takes from `mdp.start` to an absorbing state,
  or -1 if it has not reached one within `max_steps` (a deterministic MDP only).

  It shows what acting greedily on a backup's fixed point does: the `greedy` reading
  (`learning.behaviour`) of [softDMP] Section IV.B's behaviour policy, for SQL at eta = 0 as
  in Section V.B. The mean operator's Q*_0 is the uniform walk's value, and acting greedily
  on it is one policy improvement over that walk, which can stop in open space away from the
  goal (docs/tabular.md, "Exact QVI on the robot mazes' cell grids"). Ties go to the
  first action, as `jnp.argmax` breaks them. Pure and jit-able; vmap over `q`.

  Args:
    mdp: a deterministic MDP (`mdp.next_state` set).
    q: [S, A] action values.
    max_steps: the rollout's length (static).

  Returns:
    int32 scalar: the number of steps, or -1.
  """
  if mdp.next_state is None:
    raise ValueError("greedy_steps_to_goal needs a deterministic MDP (mdp.next_state set)")
  chex.assert_rank(q, 2)
  chex.assert_shape(q, (mdp.num_states, mdp.num_actions))

  def step(carry, _):
    s, steps = carry
    arrived = mdp.absorbing[s]
    s_next = jnp.where(arrived, s, mdp.next_state[s, jnp.argmax(q[s])])
    return (s_next, steps + jnp.where(arrived, 0, 1)), None

  (s, steps), _ = jax.lax.scan(step, (jnp.asarray(mdp.start, jnp.int32), jnp.int32(0)), None,
                               length=max_steps)
  return jnp.where(mdp.absorbing[s], steps, -1).astype(jnp.int32)


def maxpain_qvi(mdp: TabularMDP, eta_plus, eta_minus, gamma_plus, gamma_minus,
                tol: float = 1e-6, max_iters: int = 10_000) -> tuple[QVIResult, QVIResult]:
  """The MaxPain modules' exact fixed points: Q+* of r+ = max(R, 0) backed up with MM_eta+,
  Q-* of r- = min(R, 0) backed up with MM_eta- ([softDMP] Section IV.A, Eqs. (2)-(4) per
  module). The reward is split per transition, as the learners split each sampled reward.

  Args:
    mdp: the MDP.
    eta_plus, eta_minus: Q+'s eta in [0, +inf] and Q-'s in [-inf, 0], any shapes that
      broadcast with the discounts.
    gamma_plus, gamma_minus: the modules' discounts in [0, 1).
    tol, max_iters: as `q_value_iteration`.

  Returns:
    (plus, minus): the two modules' QVIResults.
  """
  r_plus, r_minus = split_reward(mdp.rewards)
  plus = q_value_iteration(mdp.replace(rewards=r_plus), eta_plus, gamma_plus, tol, max_iters)
  minus = q_value_iteration(mdp.replace(rewards=r_minus), eta_minus, gamma_minus, tol,
                            max_iters)
  return plus, minus


def maxpain_behaviour(q_plus: jax.Array, q_minus: jax.Array, eta_plus, eta_minus,
                      eta_act=None) -> tuple[jax.Array, jax.Array]:
  """The MaxPain behaviour policy w pi+ + (1 - w) ¬pi- in every state, with w = 1[V+ >= |V-|]
  compared at the backup's etas ([softDMP] Section IV.B): the deep and tabular agents'
  `policies.behaviour_probs`, applied to a table of action values.

  Args:
    q_plus, q_minus: [S, A] action values of Q+ and Q-.
    eta_plus, eta_minus: the backup's etas (scalars).
    eta_act: [2] the etas the sub-policies act with (`policies.acting_etas`; default the
      backup's: the `soft` reading).

  Returns:
    (pi, w): pi [S, A] the behaviour policy, w [S] 1 where it acts from pi+.
  """
  chex.assert_equal_shape([q_plus, q_minus])
  hp = HParams.maxpain(eta_plus, eta_minus)
  q_s = jnp.stack([q_plus.T, q_minus.T])  # [modules, A, S]: states as the agents' axis
  pi = behaviour_probs("softdmp_one", q_s, hp, eta_act=eta_act)
  return pi.T, acts_from_plus(q_s, hp)


def policy_outcomes(mdp: TabularMDP, pi: jax.Array, horizon: int, epsilon=0.0) -> dict:
  """What a stochastic policy does from `mdp.start` over `horizon` steps, exactly: the state
  distribution d_t+1 = d_t P_pi pushed forward, with absorbing states keeping their mass.

  Args:
    mdp: the MDP.
    pi: [S, A] the policy (rows sum to 1).
    horizon: steps (static), an episode's cap.
    epsilon: acts uniformly with this probability (epsilon-greedy exploration over pi).

  Returns:
    dict of scalars: `reach`, the probability of an absorbing state within the horizon;
    `steps`, the expected steps taken (absorption or the horizon ends them); `bumps`, the
    expected steps whose reward is negative (a wall's); `visits` [S], the expected visits to
    each non-absorbing state (so `visits @ w / steps` is the share of steps acting from pi+).
  """
  chex.assert_shape(pi, (mdp.num_states, mdp.num_actions))
  pi = (1.0 - epsilon) * pi + epsilon / mdp.num_actions
  p_pi = jnp.einsum("sa,sat->st", pi, mdp.transitions)
  bump = jnp.einsum("sa,sat->s", pi, mdp.transitions * (mdp.rewards < 0))
  absorbing = mdp.absorbing

  def step(carry, _):
    d, visits = carry
    live = jnp.where(absorbing, 0.0, d)
    return (live @ p_pi + jnp.where(absorbing, d, 0.0), visits + live), live @ bump

  d0 = jax.nn.one_hot(mdp.start, mdp.num_states, dtype=pi.dtype)
  (d, visits), bumps = jax.lax.scan(step, (d0, jnp.zeros_like(d0)), None, length=horizon)
  return {"reach": jnp.where(absorbing, d, 0.0).sum(), "steps": visits.sum(),
          "bumps": bumps.sum(), "visits": visits}


def behaviour_outcomes(mdp: TabularMDP, eta_sql, eta_plus, eta_minus, gamma, gamma_minus,
                       horizon: int, epsilon=0.0, tol: float = 1e-6,
                       max_iters: int = 10_000) -> dict:
  """`policy_outcomes` of the behaviour policies at the exact fixed points, under the `soft`
  and `greedy` readings (`policies.BEHAVIOURS`): SQL's at each eta (Q* of R, discount gamma)
  and MaxPain's at each (eta+, eta-) pair (`maxpain_qvi`, discounts gamma and gamma_minus).
  What a learner that reached the fixed point would do, with no learning in the way.

  Args:
    mdp: the MDP.
    eta_sql: [E] SQL's etas (>= 0).
    eta_plus, eta_minus: [P] the MaxPain pairs.
    gamma, gamma_minus: SQL's and Q+'s discount, and Q-'s.
    horizon, epsilon: as `policy_outcomes`.
    tol, max_iters: as `q_value_iteration`.

  Returns:
    {"sql": ..., "maxpain": ...}, each a dict of arrays [E or P, 2] (the readings soft,
    greedy): reach, steps, bumps, visits [E or P, 2, S], from_plus (MaxPain only: the share
    of steps acting from pi+), and converged [E or P] (every fixed point within tol); MaxPain
    also has w [P, S], 1 where it acts from pi+.
  """
  readings = jnp.asarray([BEHAVIOURS.index("soft"), BEHAVIOURS.index("greedy")])
  tau = 1.0  # read by the boltzmann reading only

  def sql(q, eta, reading):
    hp = HParams.sql(eta)
    pi = behaviour_probs("sql", q.T[None], hp, acting_etas(reading, hp.eta, tau))
    return policy_outcomes(mdp, pi.T, horizon, epsilon)

  def maxpain(q_plus, q_minus, eta_p, eta_m, reading):
    pi, w = maxpain_behaviour(q_plus, q_minus, eta_p, eta_m,
                              acting_etas(reading, jnp.stack([eta_p, eta_m]), tau))
    out = policy_outcomes(mdp, pi, horizon, epsilon)
    return {**out, "from_plus": out["visits"] @ w / out["steps"], "w": w}

  eta_sql, eta_plus, eta_minus = (jnp.asarray(x, jnp.float32)
                                  for x in (eta_sql, eta_plus, eta_minus))
  res = q_value_iteration(mdp, eta_sql, gamma, tol, max_iters)
  plus, minus = maxpain_qvi(mdp, eta_plus, eta_minus, gamma, gamma_minus, tol, max_iters)
  over = lambda f, n: jax.vmap(jax.vmap(f, (None,) * n + (0,)), (0,) * n + (None,))
  out_sql = over(sql, 2)(res.q, eta_sql, readings)
  out_mp = over(maxpain, 4)(plus.q, minus.q, eta_plus, eta_minus, readings)
  # w compares the backup's values, so it is the same under every reading
  return {"sql": {**out_sql, "converged": res.residual <= tol},
          "maxpain": {**out_mp, "w": out_mp["w"][:, 0],
                      "converged": (plus.residual <= tol) & (minus.residual <= tol)}}
