"""The paper's operators and policies: mellowmax for every eta, soft policies, MaxPain mixing.

References:
  [softDMP] Wang & Uchibe, "Reward-Punishment Reinforcement Learning with Maximum Entropy",
            IJCNN 2024 (arXiv:2405.11784). Equation numbers below are that paper's.
  [MM]      Asadi & Littman, "An Alternative Softmax Operator for Reinforcement Learning", ICML 2017.
  [DMP]     Wang, Elfwing & Uchibe, "Modular deep reinforcement learning from reward and
            punishment for robot navigation", Neural Networks 135, 2021.

Every function takes eta as an array (or a Python float) that may be traced, so one compiled
program serves any eta, including +inf (max), -inf (min) and 0 (mean), and vmaps over eta.
Branches are selected with `jnp.where` on *safe* inputs only, so no branch ever produces a
NaN or inf that could leak into gradients through the unselected side of a `where`.
"""
from __future__ import annotations

import functools

import chex
import jax
import jax.numpy as jnp

Array = jax.Array

# |eta| is floored at 2^-66 in the log-mean-exp evaluation: a power of two, so at eta = 0 the
# scaling by |eta| and back is exact and the result is the mean to rounding; the value error
# of the floor is below 2^-66 var(q) / 2, far under float32 resolution.
_ETA_FLOOR = 2.0 ** -66
# Below |eta| * range(q) < this, d MM / d eta is taken from the cumulant series
# var / 2 + eta k3 / 3 instead of the (cancelling) closed form (E_pi q - MM) / eta.
_SERIES_BELOW = 1e-3


def _as_eta(eta, dtype) -> Array:
  eta = jnp.asarray(eta)
  if not jnp.issubdtype(eta.dtype, jnp.floating):
    eta = eta.astype(dtype)
  return eta.astype(dtype)


def _expand_eta(eta: Array, q: Array, axis: int) -> Array:
  """Broadcast eta (shape of q without `axis`, or anything broadcastable to it) against q."""
  if eta.ndim == 0:
    return eta
  reduced = q.shape[:axis] + q.shape[axis + 1:]
  return jnp.expand_dims(jnp.broadcast_to(eta, reduced), axis)


def _mellowmax_value(q: Array, e: Array, axis: int) -> Array:
  # MM_eta(q) = sign(eta) MM_|eta|(sign(eta) q): one code path, shifted by the max, so the
  # exponent is never positive.
  sign = jnp.where(e < 0, -1.0, 1.0).astype(q.dtype)
  qs = sign * q
  a = jnp.abs(e)
  is_inf = jnp.isinf(a)
  a_log = jnp.where(is_inf, 1.0, jnp.maximum(a, _ETA_FLOOR))
  q_top = jnp.max(qs, axis=axis, keepdims=True)
  mean_expm1 = jnp.mean(jnp.expm1(a_log * (qs - q_top)), axis=axis, keepdims=True)
  soft = q_top + jnp.log1p(mean_expm1) / a_log
  return jnp.squeeze(sign * jnp.where(is_inf, q_top, soft), axis)


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def _mellowmax(q: Array, e: Array, axis: int) -> Array:
  return _mellowmax_value(q, e, axis)


@_mellowmax.defjvp
def _mellowmax_jvp(axis, primals, tangents):
  q, e = primals
  dq, de = tangents
  out = _mellowmax_value(q, e, axis)
  es = jnp.squeeze(e, axis) if e.ndim else e
  pi = soft_policy(q, es, axis)
  d_dq = jnp.sum(pi * dq, axis=axis)
  # d MM / d eta = (E_pi[q] - MM) / eta, continued through eta = 0 by its series.
  q_mean = jnp.mean(q, axis=axis, keepdims=True)
  centred = q - q_mean
  var = jnp.mean(centred ** 2, axis=axis)
  k3 = jnp.mean(centred ** 3, axis=axis)
  spread = jnp.max(q, axis=axis) - jnp.min(q, axis=axis)
  near_zero = jnp.abs(es) * spread < _SERIES_BELOW
  finite = ~jnp.isinf(es)
  e_safe = jnp.where(near_zero | ~finite, 1.0, es)
  closed = (jnp.sum(pi * centred, axis=axis) - (out - jnp.squeeze(q_mean, axis))) / e_safe
  series = 0.5 * var + jnp.where(near_zero, es, 0.0) * k3 / 3.0
  d_de = jnp.where(finite, jnp.where(near_zero, series, closed), 0.0)
  return out, d_dq + d_de * jnp.squeeze(de, axis) if de.ndim else d_dq + d_de * de


def mellowmax(q: Array, eta, axis: int = -1) -> Array:
  """Mellowmax MM_eta q = (1/eta) log( (1/|A|) sum_a exp(eta q_a) ) for eta in [-inf, +inf].

  [softDMP] Eq. (3) (Eq. `MM_operator`) with the limits of Eq. (4) (`mmq`): max at +inf,
  mellow-max for eta > 0, mean at 0, mellow-min for eta < 0, min at -inf. [MM] Section 3.

  Evaluated as m + (1/eta) log1p(mean_a expm1(eta (q_a - m))) with m the max (eta > 0) or
  min (eta < 0) of q: the exponent is never positive (no overflow for |eta q| up to ~1e9),
  and expm1/log1p keep the tiny differences of small eta at full relative precision, so the
  value is continuous through eta = 0 with no cancellation (at |eta| = 1e-8 it is
  mean + eta var / 2 to float32 precision). The absolute error is about |A| eps range(q).

  Gradients come from a custom JVP: d/dq is the soft policy pi ∝ exp(eta q) (the arg-max or
  arg-min ties at +-inf, uniform at 0); d/d eta is (E_pi q - MM) / eta, its series
  var / 2 + eta k3 / 3 near eta = 0, and 0 at +-inf. All are finite everywhere.

  Args:
    q: action values, at least rank 1, floating.
    eta: entropy parameter; a scalar or an array broadcastable to `q` with `axis` removed.
      May be +-inf. NaN propagates (check user input at the boundary).
    axis: the action axis of `q`.

  Returns:
    MM_eta q, the shape of `q` with `axis` removed.
  """
  q = jnp.asarray(q)
  chex.assert_rank(q, {i for i in range(1, 9)})
  chex.assert_type(q, float)
  axis = axis % q.ndim
  e = _expand_eta(_as_eta(eta, q.dtype), q, axis)
  return _mellowmax(q, e, axis)


def _policy_parts(q: Array, eta, axis: int):
  """Shared set-up of the policies: eta broadcast, the +-inf flag and the tie mask."""
  q = jnp.asarray(q)
  chex.assert_rank(q, {i for i in range(1, 9)})
  chex.assert_type(q, float)
  axis = axis % q.ndim
  e = _expand_eta(_as_eta(eta, q.dtype), q, axis)
  is_inf = jnp.isinf(e)
  extreme = jnp.where(e > 0, jnp.max(q, axis, keepdims=True), jnp.min(q, axis, keepdims=True))
  ties = q == jax.lax.stop_gradient(extreme)
  n_ties = jnp.sum(ties, axis=axis, keepdims=True).astype(q.dtype)
  # eta * q on a finite eta wherever it is read, so no inf * 0 reaches a gradient.
  logits = jnp.where(is_inf, 0.0, e) * q
  return q, axis, is_inf, ties, n_ties, logits


def log_soft_policy(q: Array, eta, axis: int = -1) -> Array:
  """log pi(a) with pi(a) ∝ exp(eta q_a), for eta in [-inf, +inf].

  [softDMP] Section IV.B, pi+ and pi-. At eta = +inf (-inf) the policy is uniform over the
  ties of the argmax (argmin) and -inf elsewhere; at eta = 0 it is uniform.

  Args:
    q: action values, at least rank 1, floating.
    eta: entropy parameter, scalar or broadcastable to `q` without `axis`.
    axis: the action axis.

  Returns:
    log-probabilities, the shape of `q`.
  """
  q, axis, is_inf, ties, n_ties, logits = _policy_parts(q, eta, axis)
  log_hard = jnp.where(ties, -jnp.log(n_ties), -jnp.inf)
  return jnp.where(is_inf, log_hard, jax.nn.log_softmax(logits, axis=axis))


def soft_policy(q: Array, eta, axis: int = -1) -> Array:
  """pi(a) ∝ exp(eta q_a) for eta in [-inf, +inf] ([softDMP] Section IV.B).

  Uniform over argmax ties at +inf, argmin ties at -inf, uniform at 0. Equal to
  exp(log_soft_policy), computed with one exponential per action.

  Args:
    q: action values, at least rank 1, floating.
    eta: entropy parameter, scalar or broadcastable to `q` without `axis`.
    axis: the action axis.

  Returns:
    probabilities summing to one along `axis`, the shape of `q`.
  """
  q, axis, is_inf, ties, n_ties, logits = _policy_parts(q, eta, axis)
  hard = ties.astype(q.dtype) / n_ties
  return jnp.where(is_inf, hard, jax.nn.softmax(logits, axis=axis))


def flipped_policy(q_minus: Array, eta_minus, axis: int = -1) -> Array:
  """The pain-avoiding "flipped" sub-policy ¬pi-(a|s) ∝ exp(-eta- Q-(s, a)).

  [softDMP] Section IV.B. With eta- <= 0 and Q- <= 0 this prefers actions whose punishment
  value is closest to zero: at eta- = -inf it is the argmax of Q- (Fig. 2c).

  Args:
    q_minus: punishment action values Q-, action axis `axis`.
    eta_minus: entropy parameter of the punishment module (<= 0 in the paper).
    axis: the action axis.

  Returns:
    probabilities, the shape of `q_minus`.
  """
  return soft_policy(q_minus, -_as_eta(eta_minus, jnp.asarray(q_minus).dtype), axis)


def hard_max_weight(v_plus: Array, v_minus: Array) -> Array:
  """Hard-max weighting w(s) = 1[V+(s) >= |V-(s)|] ([DMP] Section 3.5, [softDMP] Section V.C).

  Args:
    v_plus: reward state values V+ = MM_{eta+} Q+(s, .).
    v_minus: punishment state values V- = MM_{eta-} Q-(s, .) (sign ignored).

  Returns:
    w in {0., 1.}, the broadcast shape of the inputs, dtype of `v_plus`.
  """
  v_plus = jnp.asarray(v_plus)
  chex.assert_type(v_plus, float)
  return (v_plus >= jnp.abs(v_minus)).astype(v_plus.dtype)


def mix_policies(pi_plus: Array, pi_flipped: Array, w: Array, axis: int = -1) -> Array:
  """Behaviour policy pi_bar = w pi+ + (1 - w) ¬pi- ([softDMP] Section IV.B).

  Args:
    pi_plus: reward-seeking sub-policy pi+.
    pi_flipped: pain-avoiding sub-policy ¬pi-, same shape.
    w: mixing weight in [0, 1], the shape of the policies without `axis`.
    axis: the action axis.

  Returns:
    the mixture, the shape of `pi_plus`.
  """
  chex.assert_equal_shape([pi_plus, pi_flipped])
  w = jnp.expand_dims(jnp.asarray(w, pi_plus.dtype), axis % pi_plus.ndim)
  return w * pi_plus + (1.0 - w) * pi_flipped


def discriminator(log_pi_plus: Array, log_pi_minus: Array) -> Array:
  """Optimal discriminator D = pi-(a|s) / (pi-(a|s) + pi+(a|s)) ([softDMP] Section IV.C).

  The probability that the transition was generated by the pain-seeking pi-; it sends the
  transition to the negative replay buffer. Computed from log-probabilities as
  sigmoid(log pi- - log pi+), so nearly hard policies (eta ~ 1e4) whose probabilities
  underflow float32 still give the right ratio. Where both sub-policies give the action
  probability exactly zero (possible only with infinite eta), D = 1/2: neither explains it.

  Args:
    log_pi_plus: log pi+(a|s) of the taken action (any shape).
    log_pi_minus: log pi-(a|s) of the taken action, same shape.

  Returns:
    D in [0, 1], same shape.
  """
  chex.assert_equal_shape([log_pi_plus, log_pi_minus])
  neither = jnp.isneginf(log_pi_plus) & jnp.isneginf(log_pi_minus)
  lp = jnp.where(neither, 0.0, log_pi_plus)
  lm = jnp.where(neither, 0.0, log_pi_minus)
  # Finite stand-ins for -inf keep the sigmoid's gradient finite.
  floor = jnp.finfo(lp.dtype).min / 4
  diff = jnp.maximum(lm, floor) - jnp.maximum(lp, floor)
  return jax.nn.sigmoid(diff)


def soft_q_target(r: Array, discount: Array, q_next: Array, eta, axis: int = -1) -> Array:
  """Soft Q-learning target y = r + discount * MM_eta Q(s', .) ([softDMP] Section III).

  The one backup every method shares: DQN is eta = +inf, SQL any eta; the MaxPain modules
  use it with (r+, eta+) and (r-, eta-) ([softDMP] Section IV.A). `discount` carries
  gamma * (1 - terminal).

  Args:
    r: rewards, shape B.
    discount: gamma (1 - terminal), shape B.
    q_next: next-state action values, B + [A] (action axis `axis`).
    eta: entropy parameter, scalar or shape B.
    axis: the action axis of `q_next`.

  Returns:
    targets, shape B.
  """
  chex.assert_equal_shape([r, discount])
  return r + discount * mellowmax(q_next, eta, axis=axis)


def split_reward(r: Array) -> tuple[Array, Array]:
  """MaxPain reward split r+ = max(R, 0), r- = min(R, 0) ([softDMP] Section IV.A)."""
  r = jnp.asarray(r)
  return jnp.maximum(r, 0.0), jnp.minimum(r, 0.0)
