"""Deep DQN, SQL, DMP, softDMP-one and softDMP-sep on the MJX mazes ([softDMP] Section V.C).

One learner serves all five methods, in one compiled program. Every agent holds two
Q-networks (parameters stacked on a leading module axis) and two replay buffers, and a
traced `learner` says which update its method runs (policies.LEARNERS, policies.METHODS):

- learner 0, SQL: module 0 learns the full reward R with one eta (module 1 is idle); one buffer.
  DQN is SQL at eta = +inf.
- learner 1, softDMP-one: Q+ (module 0) learns r+ = max(R, 0) with eta+, Q- (module 1) learns
  r- = min(R, 0) with eta-; both sample one shared buffer. DMP is softDMP-one at
  (eta+, eta-) = (+inf, -inf).
- learner 2, softDMP-sep: as learner 1, but each transition goes to the negative buffer (Q-'s)
  with probability D = pi-(a|s) / (pi-(a|s) + pi+(a|s)), else to the positive one (Q+'s).

Every module learns with the same soft target y = r + gamma (1 - terminal) MM_eta
Q_target(s', .) (`operators.soft_q_target`). A whole grid of methods, etas and seeds is one
batch: a GPU running a few dozen robots is bound by kernel-launch latency, so one program for
every method costs about what one method alone costs (three programs in turn cost three times
as much). The price is an idle second network and an empty second buffer for SQL agents.

Acting ([softDMP] Section IV.B, `policies.behaviour_probs`): SQL from pi ∝ exp(eta Q);
MaxPain from w pi+ + (1 - w) ¬pi- with hard-max weighting. Which etas the sub-policies act
with is the agent's `behaviour` reading (policies.BEHAVIOURS: the backup's etas, greedy, or
a Boltzmann temperature schedule); the paper does not say. The default, `greedy`, is
the choice of the U-maze grid of the three readings (docs/reproduction.md): only under it does SQL
at eta = 0 avoid the walls, as the paper reports. Exploration on top (project choice): with
probability eps_t a uniform action, eps_t decaying linearly from 1 to the agent's `epsilon`
over `explore_steps`.

Each module learns once its own buffer holds its warm-up (`DeepConfig.min_replay`, and
`min_replay_negative` for softDMP-sep's negative buffer, which fills slowly: D is near 1 only
for pain-seeking actions). Every agent records diagnostics (`Diagnostics`): updates per
module, steps acting from pi+, and the state values in wall-contact and free states.

Every agent learns online from its own robot (`DeepConfig.robots` > 1: from several, all
acting from its networks and feeding its buffers); the batch is over agents. eta, alpha, gamma,
epsilon and learner are traced leaves (`DeepHParams`), so one program serves a whole
method x eta x seed grid. `make_train(env, config)` returns batch-first functions (vmap is inside):
the step counter is shared by the batch, so "learn every k steps" and "copy the target every
T steps" are real branches rather than per-agent selects.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from softdmp_jax import operators as ops
from softdmp_jax.deep import replay as rb
from softdmp_jax.deep.networks import CONVS, default_network
from softdmp_jax.envs.base import EnvContractError, check_env
from softdmp_jax.options import (check_fields, each, nonneg_int, one_of, option, positive,
                                 positive_int, require)
from softdmp_jax.episodes import file_episodes
from softdmp_jax.policies import (BEHAVIOURS, FIXED_ETAS, HParams, acting_etas,
                                  acts_from_plus, behaviour_probs, learner_index, learner_of,
                                  module_rewards, module_update_mask, sample_action)

OPTIMIZERS = ("sgd", "adam", "rmsprop")


@flax.struct.dataclass
class DeepHParams:
  """One agent's hyperparameters, all traced (a batch of agents: a leading axis on each).

  eta, alpha, gamma: [2], modules [Q+, Q-] (SQL: [Q, unused]). epsilon: final exploration
  probability. learner: int32, 0 SQL, 1 softDMP-one, 2 softDMP-sep (policies.LEARNERS).
  maze: int32, the index of the agent's maze in an env of several (`make_env([...])`; 0 in a
  one-maze env), so one program can train on several mazes at once. behaviour: int32, the
  acting reading (index into policies.BEHAVIOURS); tau0, tau_k: the "boltzmann" reading's
  temperature schedule tau_i = tau0 / (1 + i tau_k) over the agent's episodes i.
  tail_start: int32, the control step the last-quarter counters (Diagnostics.tail_*) begin
  at, a sweep's DeepConfig.tail_start: a leaf rather than a constant, so that runs of any
  length (and a run extended by --resume) share one compiled program.
  """

  eta: jax.Array
  alpha: jax.Array
  gamma: jax.Array
  epsilon: jax.Array
  learner: jax.Array
  maze: jax.Array
  behaviour: jax.Array
  tau0: jax.Array
  tau_k: jax.Array
  tail_start: jax.Array


# hparams_for's tail_start when none is given: counters that never begin (tail_from stays -1)
NO_TAIL = np.iinfo(np.int32).max


@dataclasses.dataclass(frozen=True)
class DeepConfig:
  """Static settings of one compiled program (documented in docs/reproduction.md).

  Each field carries its check and help (softdmp_jax.options); the sweep configs'
  [learning] section takes every one of them. The run is n_steps control steps per agent in
  chunks of chunk_steps (one compiled chunk; the host loops and shows progress). The update
  direction is the optimizer's after clipping the gradient to max_grad_norm; the step is
  the agent's alpha times it. conv: "patches" (batched matmuls, fast under the grid's vmap on
  a GPU), "lax" (`lax.conv`) or "auto" (patches on GPUs, lax elsewhere:
  networks.resolve_conv), the same function each way, rounded differently.
  """

  n_steps: int = option(100_000, "control steps per agent", positive_int)
  chunk_steps: int = option(1_000, "steps per compiled chunk (progress unit)", positive_int)
  buffer_size: int = option(10_000, "capacity of each replay buffer", positive_int)
  batch_size: int = option(32, "minibatch per module and update", positive_int)
  min_replay: int = option(1_000, "a module learns once its buffer holds this", positive_int)
  min_replay_negative: int = option(0, "the same for softDMP-sep's negative buffer (0: "
                                    "batch_size, one minibatch)", nonneg_int)
  train_every: int = option(1, "control steps per update", positive_int)
  target_every: int = option(3_000, "control steps between target copies", positive_int)
  explore_steps: int = option(20_000, "linear epsilon decay from 1", positive_int)
  optimizer: str = option("sgd", "update direction", one_of(*OPTIMIZERS))
  max_grad_norm: float = option(10.0, "gradient clipping norm", positive)
  huber_delta: float = option(1.0, "the Huber loss's threshold", positive)
  max_episodes: int = option(1_000, "episodes recorded per agent (later ones are counted)",
                             positive_int)
  conv_features: tuple = option((16, 16), "channels of the camera's convolutions",
                                each(positive_int), kind="ints")
  hidden: int = option(256, "width of the fused dense layer", positive_int)
  conv: str = option("auto", "convolution implementation: auto, patches, lax, "
                     "patches_bf16 (bfloat16 patches and kernels, float32 sums), "
                     "patches_conv (patches cut by one fixed-kernel convolution) or "
                     "patches_shifted (a sum of one matmul per window offset)",
                     one_of(*CONVS))
  robots: int = option(1, "robots per agent, each adding its transition to the agent's "
                       "buffers every control step (1: the paper's setting)", positive_int)
  updates_per_step: int = option(1, "minibatch updates per module each training step (with "
                                 "robots = R, R of them keep the paper's one update per "
                                 "transition)", positive_int)

  def __post_init__(self):
    check_fields(self)
    for name, warm in (("min_replay", self.min_replay),
                       ("min_replay_negative", self.warmup[1]), ("batch_size", self.batch_size)):
      require(warm <= self.buffer_size, (name, "buffer_size"),
              f"{name} ({warm}) exceeds buffer_size ({self.buffer_size}): a buffer can never "
              "hold that many, so its module would never learn")
    require(self.robots <= self.buffer_size, ("robots", "buffer_size"),
            f"robots ({self.robots}) exceeds buffer_size ({self.buffer_size}): one control "
            "step's transitions would overwrite each other")
    require(self.n_steps % self.chunk_steps == 0, ("n_steps", "chunk_steps"),
            f"n_steps ({self.n_steps}) must be a multiple of chunk_steps ({self.chunk_steps})")

  @property
  def tail_start(self) -> int:
    """The first control step of the run's last quarter (Diagnostics.tail_*)."""
    return self.n_steps - self.n_steps // 4

  @property
  def warmup(self) -> tuple[int, int]:
    """Transitions each buffer needs before its module learns: (shared or positive, negative)."""
    return self.min_replay, self.min_replay_negative or self.batch_size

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
  bumps: jax.Array
  count: jax.Array


@flax.struct.dataclass
class Diagnostics:
  """What one agent's modules did: updates [2] (gradient updates made per module);
  acted_plus: control steps in which a MaxPain agent's hard-max weight chose pi+ (w = 1);
  value_sum [2, 2]: sums of V+ (module 0; SQL's V) and |V-| (module 1) at the backup's etas
  over the states visited, [module, (free, wall contact)]; value_n [2]: states counted,
  (free, contact); a state is in contact when the step into it touched a wall.

  tail_*: the same over the last quarter of the run's control steps (from
  DeepHParams.tail_start, a sweep's DeepConfig.tail_start), where a verdict reads the
  agents, and tail_added [2] the transitions written to each buffer there (softDMP-sep:
  positive, negative). tail_from: the step those counters began at (-1 before it; a run
  extended past its first tail_start by --resume keeps counting from there, and says so
  here)."""

  updates: jax.Array
  acted_plus: jax.Array
  value_sum: jax.Array
  value_n: jax.Array
  tail_updates: jax.Array
  tail_acted_plus: jax.Array
  tail_value_sum: jax.Array
  tail_value_n: jax.Array
  tail_added: jax.Array
  tail_from: jax.Array


@flax.struct.dataclass
class AgentState:
  """Everything one agent carries (a batch of agents: a leading axis on every leaf)."""

  env: object  # its robots' env states, robot axis R first (config.robots)
  params: dict  # module axis M first
  target: dict
  opt: object
  replay: rb.Replay
  key: jax.Array
  t: jax.Array  # control steps taken (equal across a batch)
  ep_return: jax.Array  # [R], each robot's running episode
  ep_bumps: jax.Array  # [R], contact onsets in the running episode
  episodes: Episodes
  loss: jax.Array  # [2], the last update's TD loss per module
  diag: Diagnostics


class DeepTrainer(NamedTuple):
  """init(keys [N], hp: DeepHParams [N]) -> state; chunk(state, hp) -> state after chunk_steps more
  control steps; train(keys, hp) -> state after n_steps. All batch-first and jit-able."""

  init: Callable
  chunk: Callable
  train: Callable
  network: nn.Module
  act: Callable  # one agent's control step (unbatched); timed apart by `bench agents`
  learn: Callable  # one agent's minibatch update (unbatched)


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
  return jnp.mean(huber(q_sa - y, huber_delta))


def huber(error: jax.Array, delta) -> jax.Array:
  """The Huber loss: 0.5 e^2 for |e| <= delta, delta (|e| - delta / 2) beyond, with the
  gradient e (resp. delta sign(e)) exact in each branch. (optax.huber_loss computes it as
  0.5 min(|e|, d)^2 + d (|e| - min(|e|, d)), whose float32 gradient is off by 1e-4 of e at
  d = 1000 and by 25% at d = 1e6: a large delta, meant as the squared loss, got wrong
  updates.)"""
  abs_e = jnp.abs(error)
  return jnp.where(abs_e <= delta, 0.5 * error * error, delta * (abs_e - 0.5 * delta))


def exploration(t, epsilon_final, explore_steps: int):
  """eps_t: linear from 1 at t = 0 to epsilon_final at t = explore_steps, then constant."""
  frac = jnp.clip(t.astype(jnp.float32) / explore_steps, 0.0, 1.0)
  return 1.0 + frac * (epsilon_final - 1.0)


def _one_robot(f, in_axes=0):
  """jax.vmap(f, in_axes) over a robot axis of length 1, running f unbatched."""
  def run(*args):
    axes = in_axes if isinstance(in_axes, tuple) else (in_axes,) * len(args)
    one = [x if ax is None else jax.tree.map(lambda v: v[0], x) for x, ax in zip(args, axes)]
    return jax.tree.map(lambda v: v[None], f(*one))
  return run


def needs_separate_buffers(learner) -> bool:
  """Whether a batch of agents (their `learner` leaves) has a softDMP-sep agent, whose
  negative buffer make_train must allocate (separate_buffers)."""
  return bool(np.any(np.asarray(learner) == learner_index("softdmp_sep")))


def _refuse_separate_buffers(learner):
  if needs_separate_buffers(learner):
    raise ValueError("a softDMP-sep agent in a trainer made with separate_buffers=False: "
                     "its negative buffer does not exist (make_train(..., "
                     "separate_buffers=True))")


def _lidar_scale(env, obs) -> float:
  """The range a lidar observation is divided by: the env's sensor maximum."""
  if "lidar" not in obs:
    return 1.0
  if not hasattr(env, "lidar_max"):
    raise EnvContractError(f"{type(env).__name__} has a 'lidar' observation but no lidar_max "
                           "(the sensor's range, which the network divides by)")
  return float(env.lidar_max)


def make_train(env, config: DeepConfig, network=None,
               separate_buffers: bool = True) -> DeepTrainer:
  """Build the training functions on one env (PureJaxRL style).

  `env`: any env that keeps the contract of `envs.base` (checked first), with final_obs on
  (the transition's s' at an episode end is the state the action reached, not the next
  episode's start). network: a flax module from one observation to Q [num_actions];
  default `networks.default_network`: the paper's camera + lidar FusionQNet (config's
  conv_features, hidden, conv) on a robot's observation, an MLP on a flat one. Any other,
  such as `envs.grid_env.OneHotLinearQ` on a grid world, trains the same way.
  separate_buffers: give every agent softDMP-sep's negative buffer beside its shared or
  positive one; False halves the replay of a batch without softDMP-sep agents (every other
  learner writes only buffer 0), and `init` then refuses a softDMP-sep agent with an error
  instead of routing its transitions nowhere.
  """
  state = check_env(env)  # before anything compiles: one message naming what is missing
  net = network if network is not None else default_network(
      state.obs, env.num_actions, lidar_scale=_lidar_scale(env, state.obs),
      conv_features=config.conv_features, hidden=config.hidden, conv=config.conv)
  direction = {"sgd": optax.identity, "adam": optax.scale_by_adam,
               "rmsprop": optax.scale_by_rms}[config.optimizer]()
  tx = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), direction)
  per_module = jax.vmap  # over the module axis; in_axes=(0, None) shares an input
  # over an agent's robots; one robot (the paper's setting) runs unbatched, since a vmap
  # batch of one rounds differently from the unbatched program
  per_robot = jax.vmap if config.robots > 1 else _one_robot
  num_buffers = 2 if separate_buffers else 1

  def init_agent(key, hp: DeepHParams) -> AgentState:
    if hp.eta.shape != (2,) or hp.learner.shape != ():
      raise ValueError(f"one agent's hyperparameters need eta of shape (2,) and a scalar "
                       f"learner, got {hp.eta.shape} and {hp.learner.shape}")
    k_env, k_net, k_agent = jax.random.split(key, 3)
    # one robot takes the env key unsplit: a split would give the paper's setting other runs
    k_robots = k_env[None] if config.robots == 1 else jax.random.split(k_env, config.robots)
    env_state = per_robot(env.reset, (0, None))(k_robots, hp.maze)  # robot axis first
    obs = jax.tree.map(lambda x: x[0], env_state.obs)
    params = per_module(net.init, (0, None))(jax.random.split(k_net, 2), obs)
    example = {"obs": obs, "action": jnp.int32(0), "reward": jnp.float32(0),
               "next_obs": obs, "terminal": jnp.asarray(False)}
    e = config.max_episodes
    episodes = Episodes(length=jnp.zeros(e, jnp.int32), collisions=jnp.zeros(e, jnp.int32),
                        ret=jnp.zeros(e, jnp.float32), success=jnp.zeros(e, bool),
                        bumps=jnp.zeros(e, jnp.int32), count=jnp.int32(0))
    counters = dict(updates=jnp.zeros(2, jnp.int32), acted_plus=jnp.int32(0),
                    value_sum=jnp.zeros((2, 2), jnp.float32), value_n=jnp.zeros(2, jnp.int32))
    diag = Diagnostics(**counters, **{f"tail_{k}": v for k, v in counters.items()},
                       tail_added=jnp.zeros(2, jnp.int32), tail_from=jnp.int32(-1))
    if not separate_buffers:  # a traced check: init runs under jit
      jax.debug.callback(_refuse_separate_buffers, hp.learner)
    return AgentState(env=env_state, params=params, target=params,
                      opt=per_module(tx.init)(params),
                      replay=rb.init_replay(example, config.buffer_size, num_buffers),
                      key=k_agent, t=jnp.int32(0), ep_return=jnp.zeros(config.robots),
                      ep_bumps=jnp.zeros(config.robots, jnp.int32), episodes=episodes,
                      loss=jnp.zeros(2, jnp.float32), diag=diag)

  def act(agent: AgentState, hp: DeepHParams) -> AgentState:
    """One control step of the agent's robots: each chooses from the agent's networks and
    steps; their transitions go to the buffers and their finished episodes to the record,
    in robot order."""
    key, k_u, k_route = jax.random.split(agent.key, 3)
    tau = hp.tau0 / (1.0 + agent.episodes.count.astype(jnp.float32) * hp.tau_k)
    eta_act = acting_etas(hp.behaviour, hp.eta, tau)
    eps = exploration(agent.t, hp.epsilon, config.explore_steps)

    def decide(obs, u, u_route):
      """One robot: its action, whether its transition goes to the negative buffer, V+ and
      |V-| of its state, and whether the hard-max weight chose pi+."""
      q = per_module(net.apply, (0, None))(agent.params, obs)  # [2, A]
      a = sample_action(behaviour_probs(hp.learner, q, hp, eta_act), eps, u[0], u[1])
      routed = module_update_mask(hp.learner, q, a, hp, u_route)
      values = jnp.stack([ops.mellowmax(q[0], hp.eta[0]), jnp.abs(ops.mellowmax(q[1], hp.eta[1]))])
      return a, routed[1] > 0.5, values, acts_from_plus(q, hp) > 0.5

    obs = agent.env.obs  # [R, ...]
    a, to_negative, values, plus = per_robot(decide)(
        obs, jax.random.uniform(k_u, (config.robots, 2)),
        jax.random.uniform(k_route, (config.robots,)))
    nxt = per_robot(env.step)(agent.env, a)
    transition = {"obs": obs, "action": a, "reward": nxt.reward,
                  "next_obs": nxt.info["final_obs"], "terminal": nxt.done}
    negative = (hp.learner == 2) & to_negative  # one-buffer learners: all to buffer 0
    replay = rb.add(agent.replay, transition,
                    jnp.stack([~negative, negative], axis=1)[:, :num_buffers])
    ep_return = agent.ep_return + nxt.reward
    # a bump is a contact that starts: this step touched, the one before (same episode) did not
    was_touching = agent.env.info["collision"] & (agent.env.metrics["episode_length"] > 0)
    ep_bumps = agent.ep_bumps + (nxt.info["collision"] & ~was_touching).astype(jnp.int32)
    ended = nxt.done | nxt.truncated
    m = nxt.info["episode_metrics"]
    episodes = file_episodes(agent.episodes, ended, length=m["episode_length"],
                             collisions=m["collisions"], ret=ep_return, success=m["success"],
                             bumps=ep_bumps)
    contact = was_touching.astype(jnp.int32)  # the state acted in
    d = agent.diag
    acted_plus = jnp.sum((hp.learner != 0) & plus, dtype=jnp.int32)
    diag = d.replace(acted_plus=d.acted_plus + acted_plus,
                     value_sum=d.value_sum.at[:, contact].add(values.T),
                     value_n=d.value_n.at[contact].add(1))
    # the last quarter's counters: zeroed where it begins, then counting
    step, start = agent.t, hp.tail_start
    fresh = step == start
    tail = {k: jnp.where(fresh, 0, getattr(d, k)) for k in (
        "tail_updates", "tail_acted_plus", "tail_value_sum", "tail_value_n", "tail_added")}
    on = step >= start
    added = jnp.stack([jnp.sum(~negative), jnp.sum(negative)]).astype(jnp.int32)
    diag = diag.replace(
        tail_updates=tail["tail_updates"],
        tail_acted_plus=tail["tail_acted_plus"] + jnp.where(on, acted_plus, 0),
        tail_value_sum=tail["tail_value_sum"].at[:, contact].add(jnp.where(on, values.T, 0.0)),
        tail_value_n=tail["tail_value_n"].at[contact].add(on.astype(jnp.int32)),
        tail_added=tail["tail_added"] + jnp.where(on, added, 0),
        tail_from=jnp.where(fresh, step, d.tail_from))
    return agent.replace(env=nxt, replay=replay, key=key, t=agent.t + 1,
                         ep_return=jnp.where(ended, 0.0, ep_return),
                         ep_bumps=jnp.where(ended, 0, ep_bumps), episodes=episodes, diag=diag)

  def learn(agent: AgentState, hp: DeepHParams) -> AgentState:
    """One minibatch update of every live module whose buffer holds min_replay transitions."""
    key, k0, k1 = jax.random.split(agent.key, 3)
    buffers = jnp.stack([0, jnp.where(hp.learner == 2, 1, 0)])  # Q- reads the negative buffer
    batches = [rb.sample(agent.replay, buffers[m], k, config.batch_size)
               for m, k in enumerate((k0, k1))]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *batches)  # module axis first
    live = jnp.stack([True, hp.learner != 0])
    ready = live & (agent.replay.size[buffers] >= jnp.asarray(config.warmup)[buffers])
    r = jnp.stack([module_rewards(hp.learner, batch["reward"][m])[m] for m in range(2)])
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
    d = agent.diag
    on = agent.t - 1 >= hp.tail_start  # act has counted this step already
    diag = d.replace(updates=d.updates + ready.astype(jnp.int32),
                     tail_updates=d.tail_updates + (ready & on).astype(jnp.int32))
    return agent.replace(params=params, opt=opt, key=key,
                         loss=jnp.where(ready, loss, agent.loss), diag=diag)

  def learn_all(state: AgentState, hp: DeepHParams) -> AgentState:
    if config.updates_per_step == 1:  # no loop: one update needs no fori_loop's carry copy
      return jax.vmap(learn)(state, hp)
    return jax.lax.fori_loop(0, config.updates_per_step,
                             lambda _, s: jax.vmap(learn)(s, hp), state)

  def batch_step(state: AgentState, hp: DeepHParams) -> AgentState:
    state = jax.vmap(act)(state, hp)
    t = state.t[0]  # shared by the batch: the branches below are real branches
    state = jax.lax.cond(t % config.train_every == 0, learn_all, lambda s, _: s, state, hp)
    return jax.lax.cond(t % config.target_every == 0,
                        lambda s: s.replace(target=s.params), lambda s: s, state)

  def init(keys, hp: DeepHParams) -> AgentState:
    return jax.vmap(init_agent)(keys, hp)

  def chunk(state: AgentState, hp: DeepHParams) -> AgentState:
    return jax.lax.fori_loop(0, config.chunk_steps, lambda _, s: batch_step(s, hp), state)

  def train(keys, hp: DeepHParams) -> AgentState:
    return jax.lax.fori_loop(0, config.num_chunks, lambda _, s: chunk(s, hp), init(keys, hp))

  return DeepTrainer(init=init, chunk=chunk, train=train, network=net, act=act, learn=learn)


def hparams_for(method: str, eta=None, eta_plus=None, eta_minus=None, alpha=0.025,
                alpha_minus=0.001, gamma=0.9, gamma_plus=0.99, gamma_minus=0.9,
                epsilon=0.05, maze=0, behaviour="greedy", tau0=1.0, tau_k=0.1,
                tail_start=NO_TAIL) -> DeepHParams:
  """Hyperparameters of one of the paper's methods, any batch shape (arrays broadcast);
  defaults are the paper's U-maze/T-maze settings (Section V.C). dqn and dmp fix their etas
  to +inf and (+inf, -inf). For SQL/DQN, alpha and gamma are its own; for the MaxPain
  methods alpha and gamma_plus are Q+'s, alpha_minus and gamma_minus Q-'s. maze: the maze
  index in an env of several. behaviour: a name in policies.BEHAVIOURS (or its index, any
  batch shape); tau0, tau_k: the "boltzmann" reading's temperature schedule. tail_start: the
  step the last-quarter counters begin at (a run's DeepConfig.tail_start; NO_TAIL: never)."""
  learner = learner_index(learner_of(method))
  given = {"eta": eta, "eta_plus": eta_plus, "eta_minus": eta_minus}
  for name, value in FIXED_ETAS.get(method, {}).items():  # keep the batch shape of what came
    given[name] = jnp.full(jnp.shape(given[name]) if given[name] is not None else (), value)
  eta, eta_plus, eta_minus = given["eta"], given["eta_plus"], given["eta_minus"]
  if learner == 0:
    if eta is None:
      raise ValueError(f"{method} needs eta")
    eta_plus, eta_minus, gamma_plus, alpha_minus, gamma_minus = eta, 0.0, gamma, 0.0, 0.0
  elif eta_plus is None or eta_minus is None:
    raise ValueError(f"{method} needs eta_plus and eta_minus")
  if isinstance(behaviour, str):
    if behaviour not in BEHAVIOURS:
      raise ValueError(f"unknown behaviour {behaviour!r}; choose one of {BEHAVIOURS}")
    behaviour = BEHAVIOURS.index(behaviour)
  if not np.all(np.asarray(tau0) > 0) or not np.all(np.asarray(tau_k) >= 0):
    raise ValueError(f"the temperature schedule needs tau0 > 0 and tau_k >= 0, got {tau0}, "
                     f"{tau_k}")
  hp = HParams.maxpain(eta_plus, eta_minus, alpha, alpha_minus, gamma_plus, gamma_minus, epsilon)
  shape = jnp.broadcast_shapes(hp.epsilon.shape, jnp.shape(behaviour), jnp.shape(tau0),
                               jnp.shape(tau_k))
  hp = jax.tree.map(lambda x: jnp.broadcast_to(x, shape + x.shape[len(hp.epsilon.shape):]), hp)
  f32 = lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), shape)
  return DeepHParams(eta=hp.eta, alpha=hp.alpha, gamma=hp.gamma, epsilon=hp.epsilon,
                     learner=jnp.full(shape, learner, jnp.int32),
                     maze=jnp.broadcast_to(jnp.asarray(maze, jnp.int32), shape),
                     behaviour=jnp.broadcast_to(jnp.asarray(behaviour, jnp.int32), shape),
                     tau0=f32(tau0), tau_k=f32(tau_k),
                     tail_start=jnp.broadcast_to(jnp.asarray(tail_start, jnp.int32), shape))


def stack_hparams(hps: list[DeepHParams]) -> DeepHParams:
  """Concatenate batches of hyperparameters (for example one per method) into one batch."""
  return jax.tree.map(lambda *x: jnp.concatenate(x), *hps)
