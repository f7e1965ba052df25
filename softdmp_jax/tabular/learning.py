"""Model-free tabular soft Q-learning and tabular softDMP ([softDMP] Sections III, IV, V.A).

One learner serves every method. Its action values are a stack of M tables:

- ``sql``: M = 1, one table learns the full reward R with one eta (eta = +inf is Q-learning,
  eta = -inf the "min" operator). It acts from pi ∝ exp(eta Q) for eta >= 0 and from the
  flipped policy ∝ exp(-eta Q) for eta < 0, as in the paper's grid world and chain
  ("min operator with flipped policy"; Figs 3, 5).
- ``softdmp_one``: M = 2, Q+ learns r+ = max(R, 0) with eta+, Q- learns r- = min(R, 0) with
  eta-, both from every transition (the tabular analogue of one shared replay buffer).
- ``softdmp_sep``: as ``softdmp_one``, but each transition updates Q- with probability
  D = pi-(a|s) / (pi-(a|s) + pi+(a|s)), else Q+ (the separate-buffer scheme, Section IV.C).

The two MaxPain methods act from pi_bar = w pi+ + (1 - w) ¬pi- with hard-max weighting
w = 1[V+(s) >= |V-(s)|], V+- = MM_{eta+-} Q+-(s, .). DMP is ``softdmp_one`` at
(eta+, eta-) = (+inf, -inf).

Project choices (documented in docs/tabular.md): exploration is an epsilon-uniform mixture
on top of the behaviour policy (epsilon a traced hyperparameter, default 0.1); learning rates
are constant (default 0.1); Q starts at 0; episodes end at an absorbing state or after
`max_episode_steps` (truncation, which bootstraps), and the agent restarts at the MDP's start.

All hyperparameters are pytree leaves, so `jax.vmap` over a (seed x eta x ...) grid runs one
compiled program. The whole run is a `lax.scan` over chunks of steps, each chunk drawing its
uniforms in one call (softdmp_jax.random) and filing finished episodes into fixed-size records.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp

from softdmp_jax import operators as ops
from softdmp_jax.options import OptionError, check_fields, one_of, option, positive_int
from softdmp_jax.episodes import file_episodes
from softdmp_jax.policies import (LEARNERS, HParams, behaviour_probs, module_rewards,
                                  module_update_mask, sample_action)
from softdmp_jax.random import counter_uniforms
from softdmp_jax.tabular.mdp import TabularMDP

TabularHParams = HParams  # the name the tabular code and its users know


@dataclasses.dataclass(frozen=True)
class TabularConfig:
  """Static settings: they shape the program. Everything that may vary in a batch is in
  TabularHParams. Each field carries its check and help (softdmp_jax.options); the sweep
  configs' [learning] section takes the settable ones (the method is each [[run]]'s)."""

  method: str = option("sql", "the learner (policies.LEARNERS; a config's dqn and dmp run "
                       "sql and softdmp_one)", one_of(*LEARNERS), toml=False)
  n_steps: int = option(30_000, "agent steps per run", positive_int)
  chunk_steps: int = option(1_000, "steps per compiled chunk", positive_int)
  max_episode_steps: int = option(200, "truncation length", positive_int)
  max_episodes: int = option(2_000, "episodes recorded per run (later ones are counted)",
                             positive_int)

  def __post_init__(self):
    if self.method not in LEARNERS:
      raise OptionError(("method",), f"unknown tabular method {self.method!r}; choose one of "
                        f"{LEARNERS}")
    check_fields(self)

  @property
  def num_modules(self) -> int:
    return 1 if self.method == "sql" else 2

  @property
  def num_chunks(self) -> int:
    return -(-self.n_steps // self.chunk_steps)


@flax.struct.dataclass
class EpisodeRecords:
  """Finished episodes in order, [N, max_episodes] each; `count` [N] may exceed the
  capacity, in which case later episodes are counted but not stored."""

  length: jax.Array
  ret: jax.Array
  success: jax.Array
  count: jax.Array


@flax.struct.dataclass
class TabularState:
  """All agents of a run; N = prod(batch shape). q: [N, S, M, A]."""

  q: jax.Array
  s: jax.Array
  ep_len: jax.Array
  ep_ret: jax.Array
  steps: jax.Array
  key: jax.Array
  records: EpisodeRecords


class TabularTrainer(NamedTuple):
  """init(key, hparams) -> state; run(state, hparams, n_chunks) -> state (n_chunks static);
  train(key, hparams) -> state, the whole configured run.

  `hparams` leaves may carry any batch shape B in front of the module axis (a whole
  eta x seed grid); `key` has shape B too (one stream per agent, so an agent's run does not
  depend on which batch it is in). Inside, agents lie on the minor axis, where the
  action-axis reductions of the policies are plain vector operations (about 3x faster on a
  CPU than the layout `jax.vmap` produces); `jax.vmap` over `train` works as well.
  """

  init: Callable
  run: Callable
  train: Callable


def chunk_uniforms(key, n_steps: int):
  """One agent's key for the next chunk and this chunk's uniforms [n_steps, 4]: explore,
  policy, discriminator, transition."""
  key, sub = jax.random.split(key)
  return key, counter_uniforms(sub, (n_steps, 4))


def make_train(mdp: TabularMDP, config: TabularConfig) -> TabularTrainer:
  """Build the pure training functions for one MDP and static config (PureJaxRL style)."""
  method = config.method
  n_m = config.num_modules
  n_a = mdp.num_actions
  deterministic = mdp.next_state is not None

  def lanes(hp: TabularHParams) -> TabularHParams:
    """Flatten the batch and move it last: eta/alpha/gamma [M, N], epsilon [N]."""
    if hp.eta.shape[-1] != n_m:
      raise ValueError(f"{method} needs hyperparameters for {n_m} module(s), got module "
                       f"axis of size {hp.eta.shape[-1]}")
    flat = lambda x: x.reshape(-1, n_m).T
    return TabularHParams(eta=flat(hp.eta), alpha=flat(hp.alpha), gamma=flat(hp.gamma),
                          epsilon=hp.epsilon.reshape(-1))

  def init(key, hp: TabularHParams) -> TabularState:
    n = hp.epsilon.size
    keys = key.reshape(-1)
    if keys.shape[0] != n:
      raise ValueError(f"need one key per agent: keys have batch {key.shape}, "
                       f"hyperparameters {hp.epsilon.shape}")
    e = config.max_episodes
    records = EpisodeRecords(length=jnp.zeros((n, e), jnp.int32),
                             ret=jnp.zeros((n, e), jnp.float32),
                             success=jnp.zeros((n, e), bool), count=jnp.zeros(n, jnp.int32))
    return TabularState(q=jnp.zeros((n, mdp.num_states, n_m, n_a), jnp.float32),
                        s=jnp.full(n, mdp.start, jnp.int32), ep_len=jnp.zeros(n, jnp.int32),
                        ep_ret=jnp.zeros(n, jnp.float32), steps=jnp.zeros(n, jnp.int32),
                        key=keys, records=records)

  def env_step(s, a, u):
    if deterministic:
      s2 = mdp.next_state[s, a]
    else:
      cdf = jnp.cumsum(mdp.transitions[s, a], axis=-1)
      s2 = jnp.minimum(jnp.sum(cdf < u[:, None], axis=-1), mdp.num_states - 1)
    return s2, mdp.rewards[s, a, s2], mdp.absorbing[s2]

  def step(hp, carry, u):
    q, s, ep_len, ep_ret = carry
    agents = jnp.arange(s.shape[0])
    q_s = jnp.moveaxis(q[agents, s], 0, -1)  # [M, A, N]
    a = sample_action(behaviour_probs(method, q_s, hp), hp.epsilon, u[0], u[1])
    s2, r, terminal = env_step(s, a, u[3])
    r_m = module_rewards(method, r)[:n_m]
    discount = hp.gamma * (1.0 - terminal.astype(jnp.float32))
    q_next = jnp.moveaxis(q[agents, s2], 0, -1)
    y = ops.soft_q_target(r_m, discount, q_next, hp.eta, axis=1)  # [M, N]
    q_sa = jnp.take_along_axis(q_s, a[None, None], axis=1)[:, 0]
    mask = module_update_mask(method, q_s, a, hp, u[2])
    q = q.at[agents, s, :, a].add((mask * hp.alpha * (y - q_sa)).T)
    ep_len, ep_ret = ep_len + 1, ep_ret + r
    done = terminal | (ep_len >= config.max_episode_steps)
    out = (done, ep_len, ep_ret, terminal)
    carry = (q, jnp.where(done, mdp.start, s2), jnp.where(done, 0, ep_len),
             jnp.where(done, 0.0, ep_ret))
    return carry, out

  def chunk(state: TabularState, hp: TabularHParams) -> TabularState:
    next_key, u = jax.vmap(lambda k: chunk_uniforms(k, config.chunk_steps))(state.key)
    carry = (state.q, state.s, state.ep_len, state.ep_ret)
    (q, s, ep_len, ep_ret), outs = jax.lax.scan(
        lambda c, x: step(hp, c, x), carry, jnp.transpose(u, (1, 2, 0)))
    done, length, ret, success = (o.T for o in outs)  # one agent's chunk: [T] each
    records = jax.vmap(lambda r, d, l, g, s: file_episodes(r, d, length=l, ret=g, success=s))(
        state.records, done, length, ret, success)
    return TabularState(q=q, s=s, ep_len=ep_len, ep_ret=ep_ret,
                        steps=state.steps + config.chunk_steps, key=next_key,
                        records=records)

  def run(state, hp, n_chunks: int):
    hp = lanes(hp)
    return jax.lax.fori_loop(0, n_chunks, lambda _, st: chunk(st, hp), state)

  def train(key, hp):
    return run(init(key, hp), hp, config.num_chunks)

  return TabularTrainer(init=init, run=run, train=train)
