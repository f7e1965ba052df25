"""The paper's operators against float64 SciPy references and their defining properties."""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import logsumexp

from softdmp_jax import operators as ops

INF = float("inf")
ETAS = (-INF, -1e6, -1e3, -10.0, -1.0, -1e-3, -1e-8, 0.0, 1e-8, 1e-3, 1.0, 10.0, 1e3, 1e6, INF)


def mellowmax_ref(q, eta):
  q = np.asarray(q, np.float64)
  if eta == INF:
    return q.max(-1)
  if eta == -INF:
    return q.min(-1)
  if eta == 0:
    return q.mean(-1)
  return (logsumexp(eta * q, axis=-1) - np.log(q.shape[-1])) / eta


def policy_ref(q, eta):
  q = np.asarray(q, np.float64)
  if np.isinf(eta):
    ext = q.max(-1, keepdims=True) if eta > 0 else q.min(-1, keepdims=True)
    ties = (q == ext).astype(np.float64)
    return ties / ties.sum(-1, keepdims=True)
  z = eta * q
  p = np.exp(z - z.max(-1, keepdims=True))
  return p / p.sum(-1, keepdims=True)


@pytest.fixture(scope="module")
def q_batch():
  return np.random.default_rng(0).normal(size=(6, 5)).astype(np.float32) * 3


class MellowmaxVariantsTest(chex.TestCase):
  """Every function, with and without jit (chex variants), and under vmap over eta."""

  def setUp(self):
    super().setUp()
    self.q = np.random.default_rng(1).normal(size=(4, 5)).astype(np.float32)
    self.etas = np.asarray([-INF, -3.0, 0.0, 1e-8, 2.0, INF], np.float32)

  @chex.variants(with_jit=True, without_jit=True)
  def test_mellowmax(self):
    f = self.variant(ops.mellowmax)
    for eta in self.etas:
      np.testing.assert_allclose(f(self.q, eta), mellowmax_ref(self.q, eta), atol=1e-6)

  @chex.variants(with_jit=True, without_jit=True)
  def test_soft_policy(self):
    f = self.variant(ops.soft_policy)
    for eta in self.etas:
      np.testing.assert_allclose(f(self.q, eta), policy_ref(self.q, eta), atol=1e-6)

  @chex.variants(with_jit=True, without_jit=True)
  def test_flipped_policy(self):
    f = self.variant(ops.flipped_policy)
    for eta in self.etas:
      np.testing.assert_allclose(f(self.q, eta), policy_ref(self.q, -eta), atol=1e-6)

  @chex.variants(with_jit=True, without_jit=True)
  def test_mix_weight_discriminator(self):
    v_plus = jnp.asarray([0.5, 0.2, 0.0, 1.0])
    v_minus = jnp.asarray([-0.4, -0.3, 0.0, -2.0])
    w = self.variant(ops.hard_max_weight)(v_plus, v_minus)
    np.testing.assert_array_equal(w, [1.0, 0.0, 1.0, 0.0])
    pi_p = ops.soft_policy(self.q, 2.0)
    pi_f = ops.flipped_policy(self.q, -1.0)
    mix = self.variant(ops.mix_policies)(pi_p, pi_f, w)
    np.testing.assert_allclose(mix, np.where(np.asarray(w)[:, None] > 0, pi_p, pi_f), atol=1e-7)
    np.testing.assert_allclose(np.sum(mix, -1), 1.0, atol=1e-6)
    lp = ops.log_soft_policy(self.q, 2.0)
    lm = ops.log_soft_policy(self.q, -1.0)
    d = self.variant(ops.discriminator)(lp, lm)
    pp, pm = np.exp(np.asarray(lp, np.float64)), np.exp(np.asarray(lm, np.float64))
    np.testing.assert_allclose(d, pm / (pm + pp), atol=1e-6)

  def test_vmap_over_eta_and_batched_eta(self):
    by_vmap = jax.vmap(ops.mellowmax, in_axes=(None, 0))(self.q, self.etas)
    ref = np.stack([mellowmax_ref(self.q, e) for e in self.etas])
    np.testing.assert_allclose(by_vmap, ref, atol=1e-6)
    # eta as an array broadcast against q without the action axis: one eta per row.
    np.testing.assert_allclose(ops.mellowmax(self.q, self.etas[:4]),
                               [mellowmax_ref(self.q[i], self.etas[i]) for i in range(4)],
                               atol=1e-6)
    pol = jax.vmap(ops.soft_policy, in_axes=(None, 0))(self.q, self.etas)
    np.testing.assert_allclose(pol, np.stack([policy_ref(self.q, e) for e in self.etas]),
                               atol=1e-6)


@pytest.mark.parametrize("eta", ETAS)
def test_mellowmax_matches_float64_logsumexp(q_batch, eta):
  got = np.asarray(ops.mellowmax(q_batch, eta))
  spread = q_batch.max(-1) - q_batch.min(-1)
  np.testing.assert_allclose(got, mellowmax_ref(q_batch, eta), atol=float(2e-6 * spread.max()))


def test_limits_are_exact(q_batch):
  np.testing.assert_array_equal(ops.mellowmax(q_batch, INF), q_batch.max(-1))
  np.testing.assert_array_equal(ops.mellowmax(q_batch, -INF), q_batch.min(-1))
  np.testing.assert_allclose(ops.mellowmax(q_batch, 0.0), q_batch.mean(-1), rtol=1e-6, atol=1e-6)
  np.testing.assert_allclose(ops.soft_policy(q_batch, 0.0), 0.2, atol=1e-7)
  ties = jnp.asarray([1.0, 3.0, 3.0, -2.0, -2.0])
  np.testing.assert_allclose(ops.soft_policy(ties, INF), [0, 0.5, 0.5, 0, 0])
  np.testing.assert_allclose(ops.soft_policy(ties, -INF), [0, 0, 0, 0.5, 0.5])


@pytest.mark.parametrize("eta", [1e-8, -1e-8, 1e-6, -1e-6])
def test_no_cancellation_near_zero(q_batch, eta):
  q64 = q_batch.astype(np.float64)
  series = q64.mean(-1) + eta * q64.var(-1) / 2
  np.testing.assert_allclose(ops.mellowmax(q_batch, eta), series, rtol=3e-7, atol=3e-7)


def test_finite_at_extreme_eta_and_q():
  q = jnp.asarray([[1e3, -1e3, 0.0, 999.0, -999.5]], jnp.float32)
  for eta in (1e6, -1e6, 1e5, -1e5):
    out = ops.mellowmax(q, eta)
    assert np.all(np.isfinite(out)), eta
    np.testing.assert_allclose(out, mellowmax_ref(q, eta), atol=1e-3)
    assert np.all(np.isfinite(ops.soft_policy(q, eta)))


@pytest.mark.parametrize("eta", [-INF, -2.0, -1e-9, 0.0, 1e-9, 2.0, INF])
def test_gradients_finite_and_correct(q_batch, eta):
  q = jnp.asarray(q_batch[:2])
  gq = jax.grad(lambda x: ops.mellowmax(x, eta).sum())(q)
  assert np.all(np.isfinite(gq))
  # d MM / d q is the soft policy, at every eta including the limits.
  np.testing.assert_allclose(gq, policy_ref(q, eta), atol=1e-5)
  ge = jax.grad(lambda e: ops.mellowmax(q, e).sum())(jnp.float32(eta))
  assert np.isfinite(ge)
  if np.isinf(eta):
    assert ge == 0.0
  else:
    h = 1e-4
    fd = (mellowmax_ref(q, eta + h) - mellowmax_ref(q, eta - h)).sum() / (2 * h)
    np.testing.assert_allclose(ge, fd, rtol=1e-3, atol=1e-5)


def test_policy_gradients_finite(q_batch):
  for eta in (-INF, 0.0, INF, 3.0):
    g = jax.grad(lambda x: ops.soft_policy(x, eta)[:, 0].sum())(jnp.asarray(q_batch))
    assert np.all(np.isfinite(g))
    lp = ops.log_soft_policy(jnp.asarray(q_batch), eta)
    gd = jax.grad(lambda a: ops.discriminator(a, lp).sum())(lp)
    assert np.all(np.isfinite(gd))


def test_properties_bounds_monotone_shift_nonexpansion():
  rng = np.random.default_rng(2)
  q1 = rng.normal(size=(64, 5)).astype(np.float32)
  q2 = q1 + rng.normal(size=(64, 5)).astype(np.float32) * 0.3
  etas = jnp.asarray(sorted(ETAS), jnp.float32)
  mm1 = np.asarray(jax.vmap(ops.mellowmax, (None, 0))(q1, etas))  # [E, 64]
  mm2 = np.asarray(jax.vmap(ops.mellowmax, (None, 0))(q2, etas))
  tol = 1e-6
  assert np.all(mm1 >= q1.min(-1) - tol) and np.all(mm1 <= q1.max(-1) + tol)
  assert np.all(np.diff(mm1, axis=0) >= -tol), "MM_eta must be non-decreasing in eta"
  shifted = np.asarray(jax.vmap(ops.mellowmax, (None, 0))(q1 + 2.5, etas))
  np.testing.assert_allclose(shifted, mm1 + 2.5, atol=5e-6)
  assert np.all(np.abs(mm1 - mm2) <= np.abs(q1 - q2).max(-1) + tol), "non-expansion"


def test_discriminator_hard_policies():
  lp = jnp.log(jnp.asarray([1.0, 0.0, 0.0]))
  lm = jnp.log(jnp.asarray([0.0, 1.0, 0.0]))
  np.testing.assert_allclose(ops.discriminator(lp, lm), [0.0, 1.0, 0.5])
  # probabilities that underflow float32 still give the right ratio in log space
  np.testing.assert_allclose(ops.discriminator(jnp.float32(-200.0), jnp.float32(-201.0)),
                             1 / (1 + np.e), rtol=1e-6)
