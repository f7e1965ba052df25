"""The deep learner's wiring: which module trains, on which buffer, and how DMP acts.

One tiny trainer serves every check: a 16-unit MLP on the one-hot states of a 5x5 grid world
through the env contract (bumps -0.1, goal +1, 20-step episodes), so the file compiles a
handful of small programs; the learner's wiring does not depend on the env (test_deep_agents
and test_env_contract run it on the mazes and on Catch)."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from softdmp_jax import operators as ops
from softdmp_jax.config import ConfigError, load_config
from softdmp_jax.deep import replay as rb
from softdmp_jax.deep.agent import DeepConfig, hparams_for, make_train, stack_hparams
from softdmp_jax.analysis.summaries import untrained_modules
from softdmp_jax.policies import acting_etas, behaviour_probs

INF = float("inf")
BATCH = 8
GRID = "S...#\n.#...\n...#G\n.....\n"


def _tiny_trainer(separate_buffers=True):
  from softdmp_jax.deep.networks import MLPQ
  from softdmp_jax.envs.grid_env import GridEnv
  from softdmp_jax.tabular.mdp import grid_maze

  env = GridEnv(grid_maze(GRID, bump_reward=-0.1, goal_reward=1.0), max_episode_steps=20)
  cfg = DeepConfig(n_steps=40, chunk_steps=40, buffer_size=64, batch_size=BATCH, min_replay=16,
                   explore_steps=10)
  return make_train(env, cfg, network=MLPQ(env.num_actions, hidden=(16,), key="state"),
                    separate_buffers=separate_buffers)


@pytest.fixture(scope="module")
def trainer():
  return _tiny_trainer()


@functools.lru_cache(maxsize=None)
def _jitted(trainer):
  return (jax.jit(trainer.init), jax.jit(jax.vmap(trainer.learn)), jax.jit(trainer.chunk),
          jax.jit(jax.vmap(trainer.act)))


def _module(params, m):
  return jax.tree.map(lambda x: x[:, m], params)


@pytest.mark.slow
def test_a_zero_learning_rate_freezes_that_module_only(trainer):
  """alpha- = 0 leaves Q-'s parameters where they started while Q+ moves; alpha+ = 0 the
  reverse (softDMP-one and -sep, 40 steps with updates from step 16)."""
  init, _, chunk, _ = _jitted(trainer)
  kw = dict(eta_plus=jnp.full(2, 10.0), eta_minus=jnp.full(2, -10.0))
  hp = stack_hparams([hparams_for("softdmp_one", alpha=0.05, alpha_minus=0.0, **kw),
                      hparams_for("softdmp_sep", alpha=0.0, alpha_minus=0.05, **kw)])
  state0 = init(jax.random.split(jax.random.key(0), 4), hp)
  state = chunk(state0, hp)
  moved = lambda m: np.array([max(float(jnp.abs(a - b)[i].max()) for a, b in zip(
      jax.tree.leaves(_module(state.params, m)), jax.tree.leaves(_module(state0.params, m))))
      for i in range(4)])
  plus, minus = moved(0), moved(1)
  assert (plus[:2] > 0).all() and (minus[:2] == 0).all(), (plus, minus)
  # the sep agents' Q+ is frozen; their Q- trained once its own buffer held a minibatch
  assert (plus[2:] == 0).all(), plus
  updates = np.asarray(state.diag.updates)
  assert (updates[:2] > 0).all()  # updates are counted whatever the step size
  for i in (2, 3):
    if int(state.replay.size[i, 1]) >= BATCH:
      assert minus[i] > 0 and updates[i, 1] > 0
    else:
      assert updates[i, 1] == 0


def _filled(state, rewards_per_buffer):
  """The state with both buffers full of copies of its current transition, each buffer's
  reward set to rewards_per_buffer[k] and every transition terminal."""
  data = state.replay.data
  n, k, cap = data["reward"].shape
  obs = jax.tree.map(lambda x: jnp.broadcast_to(x[:, :1], (n, k, cap) + x.shape[2:]),
                     state.env.obs)  # robot 0's
  reward = jnp.broadcast_to(jnp.asarray(rewards_per_buffer, jnp.float32)[None, :, None],
                            (n, k, cap))
  data = {**data, "obs": obs, "next_obs": obs, "reward": reward,
          "terminal": jnp.ones((n, k, cap), bool)}
  full = jnp.full((n, k), cap, jnp.int32)
  return state.replace(replay=rb.Replay(data=data, ptr=jnp.zeros_like(full), size=full,
                                        added=full))


def test_sep_modules_read_their_own_buffers(trainer):
  """Buffer 0 holds only r = +1, buffer 1 only r = -1, every transition terminal: one update's
  loss is ~huber(1) where a module saw its own reward and ~0 where it saw the other buffer's
  (r+ of -1 and r- of +1 are 0). softDMP-sep: Q+ reads buffer 0, Q- buffer 1; softDMP-one:
  both read buffer 0, so its Q- sees r- = 0."""
  init, learn, _, _ = _jitted(trainer)
  kw = dict(eta_plus=jnp.full(1, 10.0), eta_minus=jnp.full(1, -10.0))
  hp = stack_hparams([hparams_for("softdmp_sep", **kw), hparams_for("softdmp_one", **kw)])
  state = _filled(init(jax.random.split(jax.random.key(1), 2), hp), [1.0, -1.0])
  loss = np.asarray(learn(state, hp).loss)
  q_scale = 0.2  # the untrained network's |Q| stays well below 1 (checked below)
  assert loss[0, 0] > 0.5 - q_scale and loss[0, 1] > 0.5 - q_scale, loss   # sep: own buffers
  assert loss[1, 0] > 0.5 - q_scale and loss[1, 1] < 0.05, loss            # one: shared buffer
  q = jax.vmap(lambda p: trainer.network.apply(jax.tree.map(lambda x: x[0, 0], p),
                                               jax.tree.map(lambda x: x[0, 0], state.env.obs)))
  assert float(jnp.abs(q(jax.tree.map(lambda x: x[None], state.params))).max()) < q_scale


def test_dmp_acts_from_q_plus_or_the_flipped_q_minus():
  """DMP's behaviour policy is the one-hot argmax Q+ where V+ >= |V-| (max Q+ >= |min Q-|)
  and the argmax of Q- (the least punished action) otherwise."""
  rng = np.random.default_rng(0)
  q_plus = rng.uniform(0, 1, (5, 200)).astype(np.float32)
  q_minus = -rng.uniform(0, 1, (5, 200)).astype(np.float32)
  hp = hparams_for("dmp")
  hp = hp.replace(eta=hp.eta[:, None])  # [2] -> [2, 1]: modules first, agents trailing
  probs = np.asarray(behaviour_probs("softdmp_one", jnp.stack([q_plus, q_minus]), hp))
  use_plus = q_plus.max(0) >= np.abs(q_minus.min(0))
  assert use_plus.any() and (~use_plus).any()
  expected = np.where(use_plus, q_plus.argmax(0), q_minus.argmax(0))
  np.testing.assert_array_equal(probs.argmax(0), expected)
  np.testing.assert_allclose(probs.max(0), 1.0)


def test_acting_readings():
  """soft keeps the backup's etas; greedy acts at (+inf, -inf); boltzmann at (1/tau, -1/tau).
  Under greedy, SQL at eta = 0 is the argmax of Q, not a uniform policy."""
  eta = jnp.asarray([0.0, -5.0])
  np.testing.assert_array_equal(acting_etas(0, eta, 0.5), eta)
  np.testing.assert_array_equal(acting_etas(1, eta, 0.5), [INF, -INF])
  np.testing.assert_allclose(acting_etas(2, eta, 0.5), [2.0, -2.0])
  q = jnp.asarray([[0.1, 0.3, 0.2], [0.0, 0.0, 0.0]])
  hp = hparams_for("sql", eta=0.0)
  soft = behaviour_probs("sql", q[:, :, None], hp.replace(eta=hp.eta[:, None]))[:, 0]
  greedy = behaviour_probs("sql", q[:, :, None], hp.replace(eta=hp.eta[:, None]),
                           acting_etas(1, hp.eta, 1.0)[:, None])[:, 0]
  np.testing.assert_allclose(soft, 1 / 3, rtol=1e-6)
  np.testing.assert_array_equal(greedy, [0.0, 1.0, 0.0])
  boltz = behaviour_probs("sql", q[:, :, None], hp.replace(eta=hp.eta[:, None]),
                          acting_etas(2, hp.eta, 0.1)[:, None])[:, 0]
  np.testing.assert_allclose(boltz, ops.soft_policy(q[0], 10.0), rtol=1e-6)


@pytest.mark.slow
def test_one_buffer_trainer_is_the_two_buffer_one_without_sep(trainer):
  """Without softDMP-sep agents the negative buffers stay empty, so a trainer that does not
  allocate them runs the same agents step for step on half the replay; given a softDMP-sep
  agent it refuses at init."""
  init, _, chunk, _ = _jitted(trainer)
  one = _tiny_trainer(separate_buffers=False)
  init1, _, chunk1, _ = _jitted(one)
  one_seed = dict(epsilon=jnp.full(1, 0.05))
  hp = stack_hparams([hparams_for("dqn", **one_seed), hparams_for("sql", eta=0.0, **one_seed),
                      hparams_for("softdmp_one", eta_plus=10.0, eta_minus=-10.0, **one_seed)])
  keys = jax.random.split(jax.random.key(3), 3)
  two_state, one_state = chunk(init(keys, hp), hp), chunk1(init1(keys, hp), hp)
  assert one_state.replay.data["reward"].shape[1] == 1
  assert rb.nbytes(one_state.replay) * 2 == rb.nbytes(two_state.replay)
  np.testing.assert_array_equal(np.asarray(two_state.replay.added)[:, 1], 0)
  np.testing.assert_array_equal(two_state.replay.added[:, 0], one_state.replay.added[:, 0])
  assert (np.asarray(one_state.diag.updates) > 0).any()
  for a, b in zip(jax.tree.leaves(two_state.params), jax.tree.leaves(one_state.params)):
    np.testing.assert_array_equal(a, b)
  for name in ("count", "length", "success", "collisions"):
    np.testing.assert_array_equal(getattr(two_state.episodes, name),
                                  getattr(one_state.episodes, name))
  sep = stack_hparams([hparams_for("softdmp_sep", eta_plus=10.0, eta_minus=-10.0, **one_seed)])
  with pytest.raises(Exception, match="softDMP-sep agent in a trainer made with"):
    jax.block_until_ready(init1(keys[:1], sep))


def test_warmups_no_buffer_can_hold_are_errors():
  with pytest.raises(ValueError, match="exceeds buffer_size"):
    DeepConfig(buffer_size=10, min_replay=1000)
  with pytest.raises(ValueError, match="min_replay_negative"):
    DeepConfig(buffer_size=100, min_replay=50, min_replay_negative=200)
  assert DeepConfig(batch_size=32).warmup == (1000, 32)
  with pytest.raises(ConfigError, match="learning.min_replay .* exceeds learning.buffer_size"):
    load_config("umaze", ["learning.buffer_size=10"])
  with pytest.raises(ConfigError, match="behaviour: must be one of"):
    load_config("umaze", ["learning.behaviour='argmax'"])


def test_untrained_modules_are_found():
  updates = np.array([[10, 0], [10, 3], [0, 0]])
  np.testing.assert_array_equal(untrained_modules("softdmp_sep", updates), [True, False, True])
  np.testing.assert_array_equal(untrained_modules("sql", updates), [False, False, True])


def test_policies_take_the_learner_static_or_traced():
  """behaviour_probs, module_update_mask and module_rewards give the same answer for a
  learner named statically and for its index traced under jit and vmap (policies.LEARNERS)."""
  from softdmp_jax.policies import (LEARNERS, HParams, learner_of, module_rewards,
                                    module_update_mask)

  q = jax.random.normal(jax.random.key(3), (2, 5, 7))  # [M, A, agents]
  hp = HParams.maxpain(jnp.full(7, 2.0), jnp.full(7, -3.0))
  hp = hp.replace(eta=hp.eta.T, alpha=hp.alpha.T, gamma=hp.gamma.T)  # module axis first
  a, u = jnp.arange(7) % 5, jnp.linspace(0.05, 0.95, 7)
  r = jnp.linspace(-1.0, 1.0, 7)
  traced = jax.jit(lambda i: (behaviour_probs(i, q, hp), module_update_mask(i, q, a, hp, u),
                              module_rewards(i, r)))
  for i, name in enumerate(LEARNERS):
    static = (behaviour_probs(name, q, hp), module_update_mask(name, q, a, hp, u),
              module_rewards(name, r))
    for x, y in zip(static, traced(jnp.int32(i))):
      np.testing.assert_allclose(x, y, rtol=1e-6, err_msg=name)
  routed = module_update_mask("softdmp_sep", q, a, hp, u)
  assert set(np.unique(routed)) <= {0.0, 1.0} and (routed.sum(0) == 1).all()
  assert [learner_of(m) for m in ("dqn", "dmp")] == ["sql", "softdmp_one"]
  with pytest.raises(ValueError, match="unknown method"):
    learner_of("ddqn")


def test_every_registered_method_reads_one_registry():
  """policies.REGISTRY is the one list of methods: the config accepts each and labels it, the
  fixed etas are the registry's, the reports order every method, and the figures name it."""
  from softdmp_jax import plots
  from softdmp_jax.config import load_config
  from softdmp_jax.policies import FIXED_ETAS, METHODS, REGISTRY, REPORT_ORDER

  assert set(METHODS) == set(REGISTRY) == set(REPORT_ORDER)
  assert REPORT_ORDER[-2:] == ("dqn", "dmp")  # swept methods first, fixed-eta ones last
  runs = [{"method": m.name, **({} if not m.eta_grid else {"eta": 1.0} if not m.maxpain else
                                {"eta_plus": 1.0, "eta_minus": -1.0})} for m in REGISTRY.values()]
  cfg = load_config("smoke_maze", ["run=" + "[" + ", ".join(
      "{" + ", ".join(f"{k}={v!r}".replace("'", '"') for k, v in r.items()) + "}" for r in runs)
      + "]"])
  for run, m in zip(cfg["run"], REGISTRY.values()):
    assert run["method"] == m.name and run["label"]
    for key, value in FIXED_ETAS.get(m.name, {}).items():
      assert run[key] == value
    assert plots.method_label({**run, "untrained_seeds": 0}).startswith(m.title)


def _one_hot_qvi_run(methods, n_steps, robots=1, updates_per_step=1):
  """The deep learner with a one-hot linear "network" on a 5x5 grid world with walls (bumps
  -0.1, goal +1), uniform behaviour (epsilon 1), replay 64, minibatch 8, target copied every
  step. Returns (state, per method its modules' max error against exact soft QVI of the
  reward each learns, over the states acted from)."""
  from softdmp_jax.envs.grid_env import GridEnv, OneHotLinearQ
  from softdmp_jax.tabular.mdp import grid_maze
  from softdmp_jax.tabular.qvi import q_value_iteration

  mdp = grid_maze("S...#\n.#...\n...#G\n.....\n", bump_reward=-0.1, goal_reward=1.0)
  env = GridEnv(mdp, max_episode_steps=100)
  cfg = DeepConfig(n_steps=n_steps, chunk_steps=n_steps, buffer_size=64, batch_size=8,
                   min_replay=8, target_every=1, explore_steps=1, max_episodes=10,
                   robots=robots, updates_per_step=updates_per_step)
  trainer = make_train(env, cfg, network=OneHotLinearQ(env.num_actions))
  one = lambda x: jnp.full(1, x)
  rates = dict(alpha=0.5, alpha_minus=0.5, gamma=0.9, gamma_plus=0.9, gamma_minus=0.9,
               epsilon=1.0, tail_start=cfg.tail_start)
  plus = mdp.replace(rewards=jnp.maximum(mdp.rewards, 0.0))
  minus = mdp.replace(rewards=jnp.minimum(mdp.rewards, 0.0))
  qvi = lambda m, eta: np.asarray(q_value_iteration(m, eta, 0.9, tol=1e-7).q)
  runs = {"sql 2": ("sql", dict(eta=one(2.0)), [qvi(mdp, 2.0)]),
          "sql -2": ("sql", dict(eta=one(-2.0)), [qvi(mdp, -2.0)]),
          "dqn": ("dqn", dict(eta=one(0.0)), [qvi(mdp, INF)]),
          "dmp": ("dmp", dict(eta_plus=one(0.0), eta_minus=one(0.0)),
                  [qvi(plus, INF), qvi(minus, -INF)]),
          "softdmp_one": ("softdmp_one", dict(eta_plus=one(1.0), eta_minus=one(-1.0)),
                          [qvi(plus, 1.0), qvi(minus, -1.0)]),
          "softdmp_sep": ("softdmp_sep", dict(eta_plus=one(1.0), eta_minus=one(-1.0)),
                          [qvi(plus, 1.0), qvi(minus, -1.0)])}
  runs = [runs[m] for m in methods]
  hp = stack_hparams([hparams_for(m, **etas, **rates) for m, etas, _ in runs])
  state = jax.jit(trainer.train)(jax.random.split(jax.random.key(0), len(runs)), hp)
  tables = np.asarray(state.params["params"]["Dense_0"]["kernel"])  # [agent, module, S, A]
  free = ~np.asarray(mdp.absorbing)  # the goal's row is never acted from
  errors = [[float(np.abs(table[m][free] - ref[free]).max()) for m, ref in enumerate(refs)]
            for (_, _, refs), table in zip(runs, tables)]
  return state, errors


def test_one_hot_linear_deep_learner_reaches_exact_qvi():
  """End to end (issue 17): the deep learner, with a one-hot linear "network" on a small grid
  world (envs.grid_env), replay buffers and minibatches, drives every method's modules to
  exact soft QVI of the reward each learns: SQL at eta 2 and -2, DQN (max), DMP's Q+ (max) and
  Q- (min), softDMP-one and -sep at (1, -1). The behaviour is uniform (epsilon 1), so every
  (state, action) is visited; the dynamics are deterministic, so the TD targets are exact and
  the fixed point is QVI's. Seen: errors <= 1e-4 after 50,000 steps (3e-3 after 30,000)."""
  methods = ["sql 2", "sql -2", "dqn", "dmp", "softdmp_one", "softdmp_sep"]
  state, errors = _one_hot_qvi_run(methods, 50_000)
  for method, errs, updates in zip(methods, errors, np.asarray(state.diag.updates)):
    for m, err in enumerate(errs):
      assert updates[m] > 30_000, (method, m, updates)
      assert err < 1e-3, (method, m, err)
  assert (np.asarray(state.replay.added)[-1] > 0).all()  # sep routed to both buffers


@pytest.mark.slow
def test_robots_per_agent_feed_one_learner_to_exact_qvi():
  """Four robots per agent (`learning.robots`): every control step adds four transitions to
  the agent's buffers and makes one update, and the robots' episodes are all filed. On the
  grid world SQL and softDMP-sep still reach exact soft QVI, in 20,000 steps (80,000
  transitions, 20,000 updates); seen: errors of 1e-5-1e-4, against 9e-4 / 3e-2 for one robot
  after 12,500 steps."""
  n, robots = 20_000, 4
  state, errors = _one_hot_qvi_run(["sql 2", "softdmp_sep"], n, robots)
  for method, errs in zip(["sql", "sep"], errors):
    assert max(errs) < 1e-3, (method, errs)
  added = np.asarray(state.replay.added)
  assert added[0, 0] == robots * n and added[0, 1] == 0, added  # SQL: every robot, buffer 0
  assert added[1].sum() == robots * n and added[1].min() > 0.4 * robots * n, added
  updates = np.asarray(state.diag.updates)
  assert (updates[:, 0] > n - 10).all() and (updates[:, 0] <= n).all(), updates
  # episodes are truncated at 100 steps: each robot finishes n / 100 at least (seen: 1,064+)
  assert (np.asarray(state.episodes.count) >= robots * (n // 100)).all(), state.episodes.count
  assert np.asarray(state.ep_return).shape == (2, robots)
  # the diagnostics count robot-steps: every robot's state is counted once per control step,
  # and the summary's fractions divide by that count
  acted = np.asarray(state.diag.value_n).sum(1)
  np.testing.assert_array_equal(acted, robots * n)
  assert 0 < int(state.diag.acted_plus[1]) <= acted[1]
  # the last quarter's counters: from step n - n / 4, every robot-step, one update a step
  d, quarter = state.diag, n // 4
  np.testing.assert_array_equal(d.tail_from, n - quarter)
  np.testing.assert_array_equal(np.asarray(d.tail_value_n).sum(1), robots * quarter)
  np.testing.assert_array_equal(np.asarray(d.tail_added).sum(1), robots * quarter)
  np.testing.assert_array_equal(d.tail_added[0], [robots * quarter, 0])  # SQL: one buffer
  assert 0 < int(d.tail_added[1, 1]) < robots * quarter  # softDMP-sep routes both ways
  np.testing.assert_array_equal(d.tail_updates[:, 0], quarter)
  assert int(d.tail_acted_plus[0]) == 0 and 0 < int(d.tail_acted_plus[1]) <= robots * quarter


@pytest.mark.slow
def test_updates_per_step_give_each_transition_its_update():
  """`learning.updates_per_step`: with 4 robots and 4 updates a step the learner gets the
  paper's one update per transition, and reaches exact soft QVI in a quarter of the control
  steps that one update a step needs (above: 20,000). The same 5,000 steps with one update
  each stay far off. Seen: 6e-5 against 3e-2."""
  n, robots = 5_000, 4
  fast, fast_err = _one_hot_qvi_run(["sql 2"], n, robots, updates_per_step=4)
  slow, slow_err = _one_hot_qvi_run(["sql 2"], n, robots)
  assert max(fast_err[0]) < 1e-3 < max(slow_err[0]), (fast_err, slow_err)
  # 4 updates every step once the buffer holds min_replay (8 transitions: 2 steps of 4 robots)
  np.testing.assert_array_equal(np.asarray(fast.diag.updates)[0, 0], 4 * (n - 1))
  np.testing.assert_array_equal(np.asarray(slow.diag.updates)[0, 0], n - 1)
  np.testing.assert_array_equal(np.asarray(fast.diag.tail_updates)[0, 0], 4 * (n // 4))


def test_huber_gradient_is_exact_for_any_delta():
  """The TD loss's Huber gradient is the error in the quadratic branch and delta sign(e)
  beyond, for any delta (optax.huber_loss's float32 gradient is 25% off at delta 1e6)."""
  from softdmp_jax.deep.agent import huber

  e = jnp.asarray([-0.3, -0.1, 0.05, 2.0, -5.0])
  for delta in (1.0, 1e3, 1e6):
    grad = jax.grad(lambda x: huber(x, delta).sum())(e)
    expect = np.where(np.abs(e) <= delta, e, delta * np.sign(e))
    np.testing.assert_allclose(grad, expect, rtol=1e-6)
  np.testing.assert_allclose(huber(e, 1.0), [0.045, 0.005, 0.00125, 1.5, 4.5], rtol=1e-6)
