"""Action selection and buffer routing shared by the tabular and the deep learners.

Action values of one agent come as a stack of M modules, [M, A, ...] (agents, if any,
trailing): M = 1 for SQL/DQN, M = 2 ([Q+, Q-]) for DMP/softDMP. `hp` is any object with
`eta` of shape [M, ...].
"""
from __future__ import annotations

import dataclasses

import flax.struct
import jax
import jax.numpy as jnp

from softdmp_jax import operators as ops

# One vocabulary for both learners. A *method* is one of the paper's five; the *learner* is
# the update it runs (one of LEARNERS; its index is the deep agents' traced `learner` leaf).
LEARNERS = ("sql", "softdmp_one", "softdmp_sep")
INF = float("inf")


@dataclasses.dataclass(frozen=True)
class Method:
  """A method, registered once in REGISTRY; the config, the learners, the summaries, the claims
  and the figures read it from there, so adding a method is one entry (plus a learner in
  LEARNERS if it runs a new update).

  name: the config's `method`. title: its name in figures and tables. learner: the update it
  runs, one of LEARNERS. fixed_etas: the etas it pins (DQN is SQL at eta = +inf, DMP is
  softDMP-one at (eta+, eta-) = (+inf, -inf)); empty for a method swept over eta.
  """

  name: str
  title: str
  learner: str
  fixed_etas: dict = dataclasses.field(default_factory=dict)

  @property
  def maxpain(self) -> bool:
    """Two modules [Q+, Q-] learning r+ = max(R, 0) and r- = min(R, 0)."""
    return self.learner != "sql"

  @property
  def separate_buffers(self) -> bool:
    """Transitions routed by D = pi- / (pi- + pi+) to a positive and a negative buffer."""
    return self.learner == "softdmp_sep"

  @property
  def eta_grid(self) -> bool:
    """Whether a sweep varies its eta (a method without fixed etas)."""
    return not self.fixed_etas


REGISTRY = {m.name: m for m in (
    Method("dqn", "DQN", "sql", {"eta": INF}),
    Method("sql", "SQL", "sql"),
    Method("dmp", "DMP", "softdmp_one", {"eta_plus": INF, "eta_minus": -INF}),
    Method("softdmp_one", "softDMP-one", "softdmp_one"),
    Method("softdmp_sep", "softDMP-sep", "softdmp_sep"),
)}
assert all(m.learner in LEARNERS for m in REGISTRY.values())
METHODS = {name: m.learner for name, m in REGISTRY.items()}
FIXED_ETAS = {name: m.fixed_etas for name, m in REGISTRY.items() if m.fixed_etas}
# the reports' order: the methods with an eta grid first, then those with fixed etas
REPORT_ORDER = tuple(sorted(REGISTRY, key=lambda name: not REGISTRY[name].eta_grid))


def method_info(method: str) -> Method:
  """The registered method of this name; one clear error for any other."""
  if method not in REGISTRY:
    raise ValueError(f"unknown method {method!r}; choose one of {list(REGISTRY)}")
  return REGISTRY[method]


def learner_of(method: str) -> str:
  """The learner a method runs (dqn: sql; dmp: softdmp_one)."""
  return method_info(method).learner


def is_maxpain(method: str) -> bool:
  """Whether a method has the two modules [Q+, Q-] (DMP and the softDMPs)."""
  return method_info(method).maxpain


def learner_index(learner):
  """A learner as its index into LEARNERS: a Python int for a name or int (static), else the
  traced array as it is."""
  if isinstance(learner, str):
    if learner not in LEARNERS:
      raise ValueError(f"unknown learner {learner!r}; choose one of {LEARNERS}")
    return LEARNERS.index(learner)
  return learner


@flax.struct.dataclass
class HParams:
  """Per-agent hyperparameters, pytree leaves so that one compiled program serves a whole
  batch of them; module axis M last (M = 1 for SQL/DQN; [plus, minus] for DMP/softDMP).

  eta, alpha, gamma: [M]. epsilon: exploration probability (scalar); the tabular learner
  uses it throughout, the deep learner as the end of its decaying schedule.
  """

  eta: jax.Array
  alpha: jax.Array
  gamma: jax.Array
  epsilon: jax.Array

  @classmethod
  def sql(cls, eta, alpha=0.1, gamma=0.9, epsilon=0.1) -> "HParams":
    args = jnp.broadcast_arrays(*(jnp.asarray(x, jnp.float32) for x in (eta, alpha, gamma, epsilon)))
    eta, alpha, gamma, epsilon = args
    return cls(eta=eta[..., None], alpha=alpha[..., None], gamma=gamma[..., None], epsilon=epsilon)

  @classmethod
  def maxpain(cls, eta_plus, eta_minus, alpha_plus=0.1, alpha_minus=0.1, gamma_plus=0.9,
              gamma_minus=0.9, epsilon=0.1) -> "HParams":
    args = jnp.broadcast_arrays(*(jnp.asarray(x, jnp.float32) for x in (
        eta_plus, eta_minus, alpha_plus, alpha_minus, gamma_plus, gamma_minus, epsilon)))
    pair = lambda i: jnp.stack(args[i:i + 2], -1)
    return cls(eta=pair(0), alpha=pair(2), gamma=pair(4), epsilon=args[6])


# Readings of the behaviour policy (the paper leaves it open; docs/reproduction.md):
# "soft": Boltzmann at the backup's etas (pi ∝ exp(eta Q)); "greedy": the argmax sub-policies
# (eta = +inf, flipped argmax of Q-), epsilon-greedy over the same hard-max mixture;
# "boltzmann": softmax with its own temperature tau_i = tau0 / (1 + i tau_k), i the episode
# (the earlier DMP's), i.e. eta+ = 1 / tau and eta- = -1 / tau for acting only.
BEHAVIOURS = ("soft", "greedy", "boltzmann")


def acting_etas(reading, eta, tau) -> jax.Array:
  """The etas the behaviour policy acts with, [M, ...], for a reading index into BEHAVIOURS
  (static or traced); the backup keeps `eta`. tau: the Boltzmann temperature (> 0)."""
  eta = jnp.asarray(eta)
  sign = jnp.where(jnp.arange(eta.shape[0]).reshape((-1,) + (1,) * (eta.ndim - 1)) == 0,
                   1.0, -1.0)
  greedy = sign * jnp.inf
  boltz = sign / jnp.asarray(tau, eta.dtype)
  reading = jnp.asarray(reading)
  return jnp.where(reading == 0, eta, jnp.where(reading == 1, greedy, boltz)).astype(eta.dtype)


def behaviour_probs(learner, q_s: jax.Array, hp, eta_act=None) -> jax.Array:
  """The behaviour policy at the agents' states, before exploration.

  learner: a name in LEARNERS or its index, static or traced (then both policies are
  computed and one selected). q_s: [M, A, ...] (agents trailing); hp leaves [M, ...].
  eta_act: the etas the sub-policies act with (`acting_etas`), default hp.eta; the hard-max
  weight always compares the values at the backup's etas. Returns [A, ...].
  """
  eta_act = hp.eta if eta_act is None else eta_act
  i = learner_index(learner)
  sql = lambda: ops.soft_policy(q_s[0], jnp.abs(eta_act[0]), axis=0)
  maxpain = lambda: ops.mix_policies(ops.soft_policy(q_s[0], eta_act[0], axis=0),
                                     ops.flipped_policy(q_s[1], eta_act[1], axis=0),
                                     acts_from_plus(q_s, hp), axis=0)
  if isinstance(i, int):
    return sql() if i == 0 else maxpain()
  return jnp.where(i == 0, sql(), maxpain())


def acts_from_plus(q_s: jax.Array, hp) -> jax.Array:
  """MaxPain's hard-max weight w = 1[V+ >= |V-|] at the backup's etas: 1 where the agent
  acts from pi+, 0 where from the flipped ¬pi-. q_s: [2, A, ...]."""
  return ops.hard_max_weight(ops.mellowmax(q_s[0], hp.eta[0], axis=0),
                             ops.mellowmax(q_s[1], hp.eta[1], axis=0))


def sample_action(probs: jax.Array, epsilon, u_explore, u_policy) -> jax.Array:
  """Epsilon-uniform exploration over `probs` [A, ...] by inverse CDF on two uniforms.

  With probability epsilon the action is uniform; u_explore / epsilon is then uniform too.
  """
  n = probs.shape[0]
  greedy = jnp.sum(jnp.cumsum(probs, axis=0) < u_policy * jnp.sum(probs, axis=0), axis=0)
  explore = jnp.floor(u_explore / jnp.maximum(epsilon, 1e-30) * n)
  a = jnp.where(u_explore < epsilon, explore, greedy)
  return jnp.clip(a, 0, n - 1).astype(jnp.int32)


def module_rewards(learner, r: jax.Array) -> jax.Array:
  """The reward each module learns, [2, ...] ([softDMP] Section IV.A): SQL (R, 0), the
  MaxPain learners (r+, r-) = (max(R, 0), min(R, 0)). learner: static or traced; a one-module
  learner takes the first row."""
  r_plus, r_minus = ops.split_reward(r)
  single = jnp.asarray(learner_index(learner)) == 0
  return jnp.stack([jnp.where(single, r, r_plus), jnp.where(single, 0.0, r_minus)])


def module_update_mask(learner, q_s: jax.Array, a, hp, u_disc):
  """Which modules learn from this transition (softDMP-sep: which buffer it goes to), [M, ...]
  in {0, 1}: all for sql and softdmp_one; for softdmp_sep the negative one with probability
  D = pi-(a|s) / (pi-(a|s) + pi+(a|s)), else the positive one. learner: a name in LEARNERS
  or its index, static or traced."""
  ones = jnp.ones((q_s.shape[0],) + q_s.shape[2:], q_s.dtype)
  i = learner_index(learner)
  if isinstance(i, int) and i != 2:
    return ones
  take = lambda logp: jnp.take_along_axis(logp, a[None], axis=0)[0]
  d = ops.discriminator(take(ops.log_soft_policy(q_s[0], hp.eta[0], axis=0)),
                        take(ops.log_soft_policy(q_s[1], hp.eta[1], axis=0)))
  to_negative = (u_disc < d).astype(q_s.dtype)
  routed = jnp.stack([1.0 - to_negative, to_negative])
  return routed if isinstance(i, int) else jnp.where(i == 2, routed, ones)
