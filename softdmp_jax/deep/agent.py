"""Deep DQN, SQL, DMP, softDMP-one and softDMP-sep on the MJX mazes ([softDMP] Section V.C).

One learner serves all five methods. An agent holds a stack of M Q-networks (parameters
stacked on a leading module axis): M = 1 for SQL, which learns the full reward R with one
eta, and M = 2 for the MaxPain methods, Q+ learning r+ = max(R, 0) with eta+ and Q- learning
r- = min(R, 0) with eta-. Every module learns with the same soft target
y = r + gamma (1 - terminal) MM_eta Q_target(s', .) (`operators.soft_q_target`), so

- DQN is the ``sql`` program at eta = +inf,
- DMP is the ``softdmp_one`` program at (eta+, eta-) = (+inf, -inf),

and the three compiled programs (``sql``, ``softdmp_one``, ``softdmp_sep``) differ only in
the number of modules and in where transitions go: ``sql`` and ``softdmp_one`` keep one
buffer that every module samples; ``softdmp_sep`` keeps two, and each transition goes to the
negative buffer (Q-'s) with probability D = pi-(a|s) / (pi-(a|s) + pi+(a|s)), else to the
positive one (Q+'s).

Acting ([softDMP] Section IV.B, `policies.behaviour_probs`): SQL from pi ∝ exp(eta Q);
MaxPain from w pi+ + (1 - w) ¬pi- with hard-max weighting. Exploration on top (project
choice): with probability eps_t a uniform action, eps_t decaying linearly from 1 to the
agent's `epsilon` over `explore_steps`.

Every agent learns online from its own robot; the batch is over agents. eta, alpha, gamma
and epsilon are traced leaves (`policies.HParams`), so one program serves a whole
eta x seed grid. `make_train(env, config)` returns batch-first functions (vmap is inside):
the step counter is shared by the batch, so "learn every k steps" and "copy the target every
T steps" are real branches rather than per-agent selects.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from softdmp_jax import operators as ops
from softdmp_jax.deep import replay as rb
from softdmp_jax.deep.networks import FusionQNet
from softdmp_jax.policies import HParams, behaviour_probs, module_update_mask, sample_action

PROGRAMS = ("sql", "softdmp_one", "softdmp_sep")
# The paper's five methods and the program (and fixed etas) each one is.
METHODS = {"dqn": "sql", "sql": "sql", "dmp": "softdmp_one", "softdmp_one": "softdmp_one",
           "softdmp_sep": "softdmp_sep"}
OPTIMIZERS = ("sgd", "adam", "rmsprop")
# Which buffer each module samples.
BUFFER_OF = {"sql": (0,), "softdmp_one": (0, 0), "softdmp_sep": (0, 1)}


@dataclasses.dataclass(frozen=True)
class DeepConfig:
  """Static settings of one compiled program (documented in docs/reproduction.md).

  program: "sql", "softdmp_one" or "softdmp_sep". n_steps: control steps per agent, run in
  chunks of chunk_steps (one compiled chunk; the host loops and shows progress).
  buffer_size: capacity of each replay buffer; batch_size: minibatch per module and update;
  min_replay: a module learns once its buffer holds this many; train_every: env steps per
  update; target_every: env steps between hard target copies. explore_steps: length of the
  linear epsilon decay. optimizer: the update direction ("sgd", "adam" or "rmsprop") after
  clipping the gradient to max_grad_norm; the step is the agent's alpha times it. huber_delta:
  the Huber loss's threshold. max_episodes: episodes recorded per agent (later ones are
  counted, not stored). conv_features, hidden: network sizes.
  """

  program: str = "sql"
  n_steps: int = 100_000
  chunk_steps: int = 1_000
  buffer_size: int = 10_000
  batch_size: int = 32
  min_replay: int = 1_000
  train_every: int = 1
  target_every: int = 3_000
  explore_steps: int = 20_000
  optimizer: str = "sgd"
  max_grad_norm: float = 10.0
  huber_delta: float = 1.0
  max_episodes: int = 1_000
  conv_features: tuple = (16, 16)
  hidden: int = 256

  def __post_init__(self):
    if self.program not in PROGRAMS:
      raise ValueError(f"unknown program {self.program!r}; choose one of {PROGRAMS}")
    if self.optimizer not in OPTIMIZERS:
      raise ValueError(f"unknown optimizer {self.optimizer!r}; choose one of {OPTIMIZERS}")
    for name in ("n_steps", "chunk_steps", "buffer_size", "batch_size", "min_replay",
                 "train_every", "target_every", "explore_steps", "max_episodes", "hidden"):
      value = getattr(self, name)
      if not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if self.n_steps % self.chunk_steps:
      raise ValueError(f"n_steps ({self.n_steps}) must be a multiple of chunk_steps "
                       f"({self.chunk_steps})")

  @property
  def num_modules(self) -> int:
    return 1 if self.program == "sql" else 2

  @property
  def num_buffers(self) -> int:
    return 2 if self.program == "softdmp_sep" else 1

  @property
  def num_chunks(self) -> int:
    return self.n_steps // self.chunk_steps


@flax.struct.dataclass
class Episodes:
  """One agent's finished episodes in order, [max_episodes] each; `count` may exceed the
  capacity (later episodes are counted, not stored)."""

  length: jax.Array
  collisions: jax.Array
  ret: jax.Array
  success: jax.Array
  count: jax.Array


@flax.struct.dataclass
class AgentState:
  """Everything one agent carries (a batch of agents: a leading axis on every leaf)."""

  env: object
  params: dict  # module axis M first
  target: dict
  opt: object
  replay: rb.Replay
  key: jax.Array
  t: jax.Array  # control steps taken (equal across a batch)
  ep_return: jax.Array
  episodes: Episodes
  loss: jax.Array  # [M], the last update's TD loss per module


class DeepTrainer(NamedTuple):
  """init(keys [N], hp [N]) -> state; chunk(state, hp) -> state after chunk_steps more
  control steps; train(keys, hp) -> state after n_steps. All batch-first and jit-able."""

  init: Callable
  chunk: Callable
  train: Callable
  network: FusionQNet


def module_rewards(program: str, r: jax.Array) -> jax.Array:
  """The reward each module learns: [M, ...]. SQL: R; MaxPain: (r+, r-) = (max(R,0), min(R,0))."""
  return r[None] if program == "sql" else jnp.stack(ops.split_reward(r))


def td_loss(apply_fn, params, target_params, batch: dict, r, eta, gamma, huber_delta):
  """Huber TD loss of one module on one minibatch ([softDMP] Eq. of Section III with the
  deep target network): y = r + gamma (1 - terminal) MM_eta Q_target(s', .).

  Args:
    apply_fn: (params, obs) -> Q [B, A].
    params, target_params: the module's online and target parameters.
    batch: {"obs", "action" [B], "next_obs", "terminal" [B]}.
    r: [B] the module's rewards. eta, gamma: scalars.
    huber_delta: Huber threshold.

  Returns:
    the mean loss, a scalar.
  """
  q = apply_fn(params, batch["obs"])
  q_sa = jnp.take_along_axis(q, batch["action"][:, None], axis=1)[:, 0]
  discount = gamma * (1.0 - batch["terminal"].astype(q.dtype))
  q_next = apply_fn(target_params, batch["next_obs"])
  y = jax.lax.stop_gradient(ops.soft_q_target(r, discount, q_next, eta, axis=-1))
  return jnp.mean(optax.huber_loss(q_sa, y, delta=huber_delta))


def exploration(t, epsilon_final, explore_steps: int):
  """eps_t: linear from 1 at t = 0 to epsilon_final at t = explore_steps, then constant."""
  frac = jnp.clip(t.astype(jnp.float32) / explore_steps, 0.0, 1.0)
  return 1.0 + frac * (epsilon_final - 1.0)


def make_train(env, config: DeepConfig) -> DeepTrainer:
  """Build the training functions of one program on one env (PureJaxRL style).

  `env` must be made with final_obs=True (the transition's s' at an episode end is the
  state the action reached, not the next episode's start).
  """
  if not env.options.final_obs:
    raise ValueError("make_train needs an env made with final_obs=True")
  program, m_count = config.program, config.num_modules
  net = FusionQNet(num_actions=env.num_actions, lidar_scale=env.options.lidar_max,
                   conv_features=tuple(config.conv_features), hidden=config.hidden)
  direction = {"sgd": optax.identity, "adam": optax.scale_by_adam,
               "rmsprop": optax.scale_by_rms}[config.optimizer]()
  tx = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), direction)
  per_module = jax.vmap  # over the module axis; in_axes=(0, None) shares an input

  def init_agent(key, hp: HParams) -> AgentState:
    if hp.eta.shape != (m_count,):
      raise ValueError(f"program {program} needs hyperparameters for {m_count} module(s), "
                       f"got eta of shape {hp.eta.shape}")
    k_env, k_net, k_agent = jax.random.split(key, 3)
    env_state = env.reset(k_env)
    params = per_module(net.init, (0, None))(jax.random.split(k_net, m_count), env_state.obs)
    example = {"obs": env_state.obs, "action": jnp.int32(0), "reward": jnp.float32(0),
               "next_obs": env_state.obs, "terminal": jnp.asarray(False)}
    e = config.max_episodes
    episodes = Episodes(length=jnp.zeros(e, jnp.int32), collisions=jnp.zeros(e, jnp.int32),
                        ret=jnp.zeros(e, jnp.float32), success=jnp.zeros(e, bool),
                        count=jnp.int32(0))
    return AgentState(env=env_state, params=params, target=params,
                      opt=per_module(tx.init)(params),
                      replay=rb.init_replay(example, config.buffer_size, config.num_buffers),
                      key=k_agent, t=jnp.int32(0), ep_return=jnp.float32(0),
                      episodes=episodes, loss=jnp.zeros(m_count, jnp.float32))

  def act(agent: AgentState, hp: HParams) -> AgentState:
    """One control step: choose, step the robot, store the transition, file the episode."""
    key, k_u, k_route = jax.random.split(agent.key, 3)
    obs = agent.env.obs
    q = per_module(net.apply, (0, None))(agent.params, obs)  # [M, A]
    u = jax.random.uniform(k_u, (2,))
    eps = exploration(agent.t, hp.epsilon, config.explore_steps)
    a = sample_action(behaviour_probs(program, q, hp), eps, u[0], u[1])
    nxt = env.step(agent.env, a)
    transition = {"obs": obs, "action": a, "reward": nxt.reward,
                  "next_obs": nxt.info["final_obs"], "terminal": nxt.done}
    if program == "softdmp_sep":
      mask = module_update_mask(program, q, a, hp, jax.random.uniform(k_route)) > 0.5
    else:
      mask = jnp.ones(1, bool)
    replay = rb.add(agent.replay, transition, mask)
    ep_return = agent.ep_return + nxt.reward
    ended = nxt.done | nxt.truncated
    ep, m = agent.episodes, nxt.info["episode_metrics"]
    slot = jnp.where(ended, ep.count, config.max_episodes)
    episodes = Episodes(
        length=ep.length.at[slot].set(m["episode_length"], mode="drop"),
        collisions=ep.collisions.at[slot].set(m["collisions"], mode="drop"),
        ret=ep.ret.at[slot].set(ep_return, mode="drop"),
        success=ep.success.at[slot].set(m["success"], mode="drop"),
        count=ep.count + ended.astype(jnp.int32))
    return agent.replace(env=nxt, replay=replay, key=key, t=agent.t + 1,
                         ep_return=jnp.where(ended, 0.0, ep_return), episodes=episodes)

  def learn(agent: AgentState, hp: HParams) -> AgentState:
    """One minibatch update of every module whose buffer holds min_replay transitions."""
    key, *ks = jax.random.split(agent.key, m_count + 1)
    buffers = BUFFER_OF[program]
    batches = [rb.sample(agent.replay, b, k, config.batch_size) for b, k in zip(buffers, ks)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *batches)  # module axis first
    ready = jnp.stack([agent.replay.size[b] >= config.min_replay for b in buffers])
    r = jnp.stack([module_rewards(program, batch["reward"][m])[m] for m in range(m_count)])
    loss_fn = lambda p, tp, b, rm, e, g: td_loss(net.apply, p, tp, b, rm, e, g,
                                                  config.huber_delta)
    loss, grads = per_module(jax.value_and_grad(loss_fn))(
        agent.params, agent.target, batch, r, hp.eta, hp.gamma)
    updates, opt = per_module(tx.update)(grads, agent.opt, agent.params)

    def apply(p, u, o_new, o_old, alpha, ok):
      p_new = jax.tree.map(lambda x, d: x - alpha * d, p, u)
      pick = lambda a, b: jax.tree.map(lambda x, y: jnp.where(ok, x, y), a, b)
      return pick(p_new, p), pick(o_new, o_old)

    params, opt = per_module(apply)(agent.params, updates, opt, agent.opt, hp.alpha, ready)
    return agent.replace(params=params, opt=opt, key=key,
                         loss=jnp.where(ready, loss, agent.loss))

  def batch_step(state: AgentState, hp: HParams) -> AgentState:
    state = jax.vmap(act)(state, hp)
    t = state.t[0]  # shared by the batch: the branches below are real branches
    state = jax.lax.cond(t % config.train_every == 0, jax.vmap(learn), lambda s, _: s,
                         state, hp)
    return jax.lax.cond(t % config.target_every == 0,
                        lambda s: s.replace(target=s.params), lambda s: s, state)

  def init(keys, hp: HParams) -> AgentState:
    return jax.vmap(init_agent)(keys, hp)

  def chunk(state: AgentState, hp: HParams) -> AgentState:
    return jax.lax.fori_loop(0, config.chunk_steps, lambda _, s: batch_step(s, hp), state)

  def train(keys, hp: HParams) -> AgentState:
    return jax.lax.fori_loop(0, config.num_chunks, lambda _, s: chunk(s, hp), init(keys, hp))

  return DeepTrainer(init=init, chunk=chunk, train=train, network=net)


def hparams_for(method: str, eta=None, eta_plus=None, eta_minus=None, alpha=0.025,
                alpha_minus=0.001, gamma=0.9, gamma_plus=0.99, gamma_minus=0.9,
                epsilon=0.05) -> tuple[str, HParams]:
  """(program, hyperparameters) of one of the paper's methods; defaults are the paper's
  U-maze/T-maze settings (Section V.C). dqn and dmp fix eta to +inf and (+inf, -inf)."""
  if method not in METHODS:
    raise ValueError(f"unknown method {method!r}; choose one of {sorted(METHODS)}")
  if method == "dqn":
    eta = jnp.inf
  if method == "dmp":
    eta_plus, eta_minus = jnp.inf, -jnp.inf
  program = METHODS[method]
  if program == "sql":
    return program, HParams.sql(eta, alpha, gamma, epsilon)
  return program, HParams.maxpain(eta_plus, eta_minus, alpha, alpha_minus, gamma_plus,
                                  gamma_minus, epsilon)
