"""Deep agents: the shared TD target against direct hard max/min implementations (DQN, DMP),
the replay buffers, and the smoke maze sweep end to end (sweeps/smoke_maze.toml)."""
import csv
import functools
import json
import shutil
import signal
import subprocess
import sys
import time

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from softdmp_jax import cli
from softdmp_jax.config import SWEEP_DIR, load_config
from softdmp_jax.deep import replay as rb
from softdmp_jax.deep.agent import DeepConfig, exploration, module_rewards, td_loss
from softdmp_jax.deep.networks import FusionQNet

INF = float("inf")
A = 5


def _batch(key, b=12, image=(6, 6), beams=8):
  ks = jax.random.split(key, 6)
  obs = lambda k: {"image": jax.random.randint(k, (b,) + image + (3,), 0, 256).astype(jnp.uint8),
                   "lidar": jax.random.uniform(k, (b, beams), minval=0.12, maxval=3.5)}
  return {"obs": obs(ks[0]), "next_obs": obs(ks[1]),
          "action": jax.random.randint(ks[2], (b,), 0, A),
          "reward": jnp.where(jax.random.uniform(ks[3], (b,)) < 0.3, -0.5,
                              jnp.where(jax.random.uniform(ks[4], (b,)) < 0.2, 5.0, 0.0)),
          "terminal": jax.random.uniform(ks[5], (b,)) < 0.2}


_CACHE = {}


def _net_and_params():
  if not _CACHE:
    net = FusionQNet(num_actions=A, hidden=16, conv_features=(4, 4), lidar_features=8)
    batch = _batch(jax.random.key(0))
    k1, k2 = jax.random.split(jax.random.key(1))
    one = jax.tree.map(lambda x: x[0], batch["obs"])
    _CACHE["v"] = (net, net.init(k1, one), net.init(k2, one), batch)
  return _CACHE["v"]


def _direct_loss(net, params, target, batch, r, gamma, reduce):
  """A textbook DQN/MaxPain loss written with jnp.max / jnp.min, no mellowmax."""
  q = net.apply(params, batch["obs"])
  q_sa = q[jnp.arange(q.shape[0]), batch["action"]]
  q_next = net.apply(target, batch["next_obs"])
  y = r + gamma * (1.0 - batch["terminal"]) * reduce(q_next, axis=-1)
  return jnp.mean(optax.huber_loss(q_sa, jax.lax.stop_gradient(y)))


class TargetTest(chex.TestCase):
  """Each check with and without jit (chex variants)."""

  @chex.variants(with_jit=True, without_jit=True)
  def test_dqn_is_sql_at_eta_inf(self):
    net, params, target, batch = _net_and_params()
    ours = self.variant(jax.value_and_grad(
        lambda p: td_loss(net.apply, p, target, batch, batch["reward"], INF, 0.9, 1.0)))
    l1, g1 = ours(params)
    l2, g2 = jax.value_and_grad(
        lambda p: _direct_loss(net, p, target, batch, batch["reward"], 0.9, jnp.max))(params)
    np.testing.assert_allclose(l1, l2, rtol=1e-6)
    chex.assert_trees_all_close(g1, g2, rtol=1e-5, atol=1e-7)

  @chex.variants(with_jit=True, without_jit=True)
  def test_dmp_is_softdmp_at_eta_plus_minus_inf(self):
    """DMP: Q+ learns r+ with max, Q- learns r- with min; the module-stacked (vmapped) loss
    at (+inf, -inf) equals the two direct losses, values and gradients."""
    net, params, target, batch = _net_and_params()
    stacked = jax.tree.map(lambda a, b: jnp.stack([a, b]), params, target)
    targets = jax.tree.map(lambda a, b: jnp.stack([b, a]), params, target)
    r = module_rewards(1, batch["reward"])
    np.testing.assert_array_equal(r[0], np.maximum(batch["reward"], 0))
    np.testing.assert_array_equal(r[1], np.minimum(batch["reward"], 0))

    @self.variant
    def ours(p):
      f = lambda pm, tm, rm, e, g: td_loss(net.apply, pm, tm, batch, rm, e, g, 1.0)
      return jax.vmap(jax.value_and_grad(f))(p, targets, r, jnp.array([INF, -INF]),
                                            jnp.array([0.99, 0.9]))

    loss, grads = ours(stacked)
    for m, (reduce, gamma) in enumerate(((jnp.max, 0.99), (jnp.min, 0.9))):
      pm = jax.tree.map(lambda x: x[m], stacked)
      tm = jax.tree.map(lambda x: x[m], targets)
      l_direct, g_direct = jax.value_and_grad(
          lambda p: _direct_loss(net, p, tm, batch, r[m], gamma, reduce))(pm)
      np.testing.assert_allclose(loss[m], l_direct, rtol=1e-6)
      chex.assert_trees_all_close(jax.tree.map(lambda x: x[m], grads), g_direct, rtol=1e-5,
                                  atol=1e-7)

  @chex.variants(with_jit=True, without_jit=True)
  def test_replay_circular_masked_writes(self):
    example = {"image": jnp.zeros((2, 2, 3), jnp.uint8), "r": jnp.float32(0)}
    buf = rb.init_replay(example, capacity=3, num_buffers=2)

    @self.variant
    def put(b, i, mask):
      return rb.add(b, {"image": jnp.full((2, 2, 3), i, jnp.uint8),
                        "r": i.astype(jnp.float32)}, mask)

    for i in range(5):  # buffer 0 gets every transition, buffer 1 the odd ones
      buf = put(buf, jnp.int32(i), jnp.array([True, i % 2 == 1]))
    assert buf.data["image"].dtype == jnp.uint8
    np.testing.assert_array_equal(buf.size, [3, 2])
    np.testing.assert_array_equal(buf.added, [5, 2])
    np.testing.assert_array_equal(buf.ptr, [2, 2])
    np.testing.assert_array_equal(buf.data["r"][0], [3, 4, 2])  # 0 and 1 overwritten
    np.testing.assert_array_equal(buf.data["r"][1], [1, 3, 0])
    batch = rb.sample(buf, 1, jax.random.key(0), 64)
    assert set(np.asarray(batch["r"]).tolist()) == {1.0, 3.0}  # only filled slots
    assert rb.nbytes(buf) == 2 * 3 * (12 + 4)


def test_soft_target_at_eta_zero_backs_up_the_mean():
  net, params, target, batch = _net_and_params()
  q_next = net.apply(target, batch["next_obs"])
  q = net.apply(params, batch["obs"])
  q_sa = jnp.take_along_axis(q, batch["action"][:, None], 1)[:, 0]
  y_mean = batch["reward"] + 0.9 * (1.0 - batch["terminal"]) * q_next.mean(-1)
  np.testing.assert_allclose(
      td_loss(net.apply, params, target, batch, batch["reward"], 0.0, 0.9, 1.0),
      jnp.mean(optax.huber_loss(q_sa, y_mean)), rtol=1e-5)


def test_exploration_schedule():
  eps = exploration(jnp.array([0, 50, 100, 1000]), 0.05, 100)
  np.testing.assert_allclose(eps, [1.0, 0.525, 0.05, 0.05], rtol=1e-6)


def test_config_rejects_bad_values():
  with pytest.raises(ValueError, match="n_steps"):
    DeepConfig(n_steps=1500, chunk_steps=1000)
  with pytest.raises(ValueError, match="optimizer"):
    DeepConfig(optimizer="lbfgs")
  with pytest.raises(ValueError, match="conv"):
    DeepConfig(conv="fft")


# ------------------------------------------------------------ the smoke sweep, end to end

@pytest.mark.slow
def test_interrupted_sweep_keeps_its_episodes(tmp_path):
  """An interrupt (Ctrl-C or SIGTERM) after the first chunk still writes every agent's
  episodes, the summary and the figures, marked partial."""
  from softdmp_jax.sweeps import run_sweep

  cfg = load_config("smoke_maze", ["learning.n_steps=400", "learning.chunk_steps=200"])

  def log(msg):
    if msg.strip().startswith("chunk 1/"):
      raise KeyboardInterrupt

  with pytest.raises(KeyboardInterrupt):
    run_sweep(cfg, tmp_path, progress=False, log=log)
  out = tmp_path / "smoke_maze"
  g = np.load(out / "agents.partial.npz")
  assert (g["steps"] == 200).all() and (g["count"] >= 2).all()
  rows = list(csv.DictReader(open(out / "summary.csv")))
  assert len(rows) == len(cfg["run"]) and all(int(r["episodes_plotted"]) >= 2 for r in rows)
  assert (out / "scatter.png").is_file() and not (out / "manifest.json").exists()
  assert json.loads((out / "manifest.partial.json").read_text())["interrupted"] is True


@pytest.mark.slow
def test_sigterm_inside_a_chunk_finishes_it_and_keeps_the_grid(tmp_path):
  """SIGTERM (a scheduler, `timeout`) while a chunk runs: the chunk has donated its input
  state, so the sweep lets it finish, then writes every agent's episodes as partial."""
  cmd = [sys.executable, "-u", "-m", "softdmp_jax.cli", "sweep", "smoke_maze", "--out",
         str(tmp_path), "--no-progress", "--set", "learning.n_steps=4000",
         "--set", "learning.checkpoint_every=0"]
  proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
  lines = []
  try:
    for line in proc.stdout:  # the second chunk starts right after the first one's line
      lines.append(line)
      if "chunk 1/20" in line:
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        break
    rest, _ = proc.communicate(timeout=600)
  finally:
    proc.kill()
  log = "".join(lines) + rest
  assert proc.returncode == 130, log[-2000:]
  assert "SIGTERM: stopping after this chunk" in log
  g = np.load(tmp_path / "smoke_maze" / "agents.partial.npz")
  assert (g["steps"] == g["steps"][0]).all() and g["steps"][0] in (400, 600), g["steps"]
  assert (g["count"] > 0).all()


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
  out = tmp_path_factory.mktemp("results")
  code = cli.main(["sweep", "smoke_maze", "--out", str(out), "--no-progress"])
  assert code == 0
  return out / "smoke_maze"


def test_module_rewards_per_kind():
  r = jnp.array([5.0, -0.5, 0.0])
  np.testing.assert_array_equal(module_rewards(0, r), [[5.0, -0.5, 0.0], [0, 0, 0]])
  for kind in (1, 2):
    np.testing.assert_array_equal(module_rewards(kind, r), [[5.0, 0, 0], [0, -0.5, 0]])


@pytest.mark.slow
def test_smoke_sweep_outputs(smoke):
  for f in ("config.json", "manifest.json", "summary.csv", "agents.npz", "learning_curves.png",
            "scatter.png", "success.png"):
    assert (smoke / f).is_file(), f
  rows = list(csv.DictReader(open(smoke / "summary.csv")))
  assert {r["method"] for r in rows} == {"dqn", "sql", "dmp", "softdmp_one", "softdmp_sep"}
  for r in rows:
    assert float(r["episodes_plotted"]) >= 1
    assert 1 <= float(r["step_length_mean"]) <= 100  # the smoke cap is 100 steps
    assert 0 <= float(r["collision_rate_per_step"]) <= 1


@pytest.mark.slow
def test_smoke_sweep_learning_state(smoke):
  g = np.load(smoke / "agents.npz")
  cfg = load_config("smoke_maze")
  methods = np.repeat([r["method"] for r in cfg["run"]], cfg["learning"]["seeds"])
  assert (g["steps"] == 600).all()
  added = g["replay_added"]
  # every transition is stored once: in the first buffer, or (softDMP-sep) in one of two
  np.testing.assert_array_equal(added.sum(1), 600)
  sep = methods == "softdmp_sep"
  assert (added[sep] > 0).all() and (added[~sep, 1] == 0).all()
  loss = g["loss"]
  assert np.isfinite(loss).all() and (loss[:, 0] > 0).all()
  single = np.isin(methods, ["dqn", "sql"])
  assert (loss[single, 1] == 0).all() and (loss[~single, 1] > 0).all()  # SQL's module 2 idles
  for c, ln in zip(g["count"], g["length"]):
    # every step belongs to an episode: finished ones add up to at most the steps taken
    assert ln[:min(c, ln.size)].sum() <= 600
    assert c >= 6  # 600 steps with 100-step truncation
  assert (g["collisions"] <= g["length"]).all()


@pytest.mark.slow
def test_smoke_sweep_diagnostics(smoke):
  """What each module did: every live module trained (sep's negative buffer included), the
  states counted are the steps taken, only MaxPain agents act from pi+, a bump onset is a
  contact step, and the summary carries the diagnostics and intervals."""
  g = np.load(smoke / "agents.npz")
  cfg = load_config("smoke_maze")
  methods = np.repeat([r["method"] for r in cfg["run"]], cfg["learning"]["seeds"])
  single = np.isin(methods, ["dqn", "sql"])
  assert (g["updates"][:, 0] > 0).all() and (g["updates"][~single, 1] > 0).all()
  assert (g["updates"][single, 1] == 0).all()
  np.testing.assert_array_equal(g["value_n"].sum(1), g["steps"])
  assert (g["acted_plus"][single] == 0).all() and (g["acted_plus"] <= g["steps"]).all()
  assert (g["bumps"] <= g["collisions"]).all() and g["bumps"].sum() > 0
  rows = list(csv.DictReader(open(smoke / "summary.csv")))
  for r in rows:
    assert int(r["untrained_seeds"]) == 0
    lo, hi = (float(x) for x in r["step_length_ci95"].strip("[]").split(","))
    assert lo <= float(r["step_length_mean"]) + 0.05 and float(r["step_length_mean"]) <= hi + 0.05
    if r["method"] == "softdmp_sep":
      assert 0 < float(r["routed_negative_frac"]) < 1
      assert 0 < float(r["routed_negative_frac_last_quarter"]) < 1
    # the last quarter's columns, read from the agents' last-quarter counters
    assert int(r["tail_from_step"]) == int(g["steps"][0]) * 3 // 4
    assert int(r["untrained_seeds_last_quarter"]) == 0
    assert 0 <= float(r["contact_state_frac_last_quarter"]) <= 1
  np.testing.assert_array_equal(g["tail_value_n"].sum(1), g["steps"] // 4)


def _check_trace(path, steps, maxpain):
  """A rollout's trace: one row per step, and the greedy actions are those of the Q values
  it records (at MaxPain agents, of the module the recorded hard-max weight picked, which is
  1 exactly where V+ >= |V-|)."""
  import csv

  rows = list(csv.DictReader(path.open()))
  assert len(rows) == steps
  mods = ("q_plus", "q_minus") if maxpain else ("q",)
  assert ("from_plus" in rows[0]) == maxpain
  for r in rows:
    q = np.array([[float(r[f"{m}_a{a}"]) for a in range(5)] for m in mods])
    acting = 0
    if maxpain:
      plus = float(r["v_q_plus"]) >= abs(float(r["v_q_minus"]))
      assert int(r["from_plus"]) == plus, r
      acting = 0 if plus else 1
    assert int(r["action"]) == int(np.argmax(q[acting])), r


@pytest.mark.slow
def test_rollout_of_a_trained_agent(smoke, tmp_path, capsys):
  """params.npz holds every agent's final parameters ([agents, modules, ...] per leaf), and
  `softdmp rollout` animates one agent from them: a frame for the start and each step; an
  unknown label or seed is one message."""
  from PIL import Image

  g = np.load(smoke / "agents.npz")
  with np.load(smoke / "params.npz") as f:
    shapes = {k: f[k].shape for k in f.files}
  assert shapes and all(k.startswith("params/") and v[:2] == (len(g["labels"]), 2)
                        for k, v in shapes.items()), shapes
  out = tmp_path / "dqn.gif"
  assert cli.main(["rollout", str(smoke), "--run", "DQN", "--seed", "1", "--steps", "12",
                   "--out", str(out)]) == 0
  assert Image.open(out).n_frames == 13
  log = capsys.readouterr().out
  assert "12 steps of DQN (seed 1)" in log and "in contact" in log and "(per step: dqn.csv)" in log
  _check_trace(tmp_path / "dqn.csv", 12, maxpain=False)
  assert cli.main(["rollout", str(smoke), "--run", "DQN", "--seed", "1", "--steps", "12",
                   "--frame-every", "5", "--out", str(tmp_path / "sparse.gif")]) == 0
  assert Image.open(tmp_path / "sparse.gif").n_frames == 4  # steps 0, 5, 10 and the last, 12
  _check_trace(tmp_path / "sparse.csv", 12, maxpain=False)
  assert cli.main(["rollout", str(smoke), "--run", "DQN", "--frame-every", "0"]) == 2
  assert "--frame-every must be a positive integer" in capsys.readouterr().err
  assert cli.main(["rollout", str(smoke), "--run", "nope"]) == 2
  assert "no configuration 'nope'" in capsys.readouterr().err
  assert cli.main(["rollout", str(smoke), "--run", "DQN", "--seed", "5"]) == 2
  assert "seed 5 is not among its seeds 0..1" in capsys.readouterr().err
  # the report's agents: each one's first episode, then only their parameters kept
  folder = tmp_path / "smoke_maze"
  shutil.copytree(smoke, folder)
  assert cli.main(["rollout", str(folder), "--report", "--run", "DQN"]) == 2
  assert "drop --run" in capsys.readouterr().err
  assert cli.main(["rollout", str(folder), "--report", "--steps", "12", "--keep-params"]) == 0
  log = capsys.readouterr().out
  gifs = sorted((folder / "rollouts").glob("*.gif"))
  assert 1 <= len(gifs) <= 2 and "best configuration: " in log and "now keeps only agents" in log
  assert all(Image.open(p).n_frames <= 13 for p in gifs)
  for p in gifs:  # the best configuration, and the best softDMP where it is another
    maxpain = p.name.lower().startswith(("dmp", "softdmp"))
    _check_trace(p.with_suffix(".csv"), Image.open(p).n_frames - 1, maxpain)
  with np.load(folder / "params.npz") as f:
    kept = list(f["agents"])
    assert len(kept) == len(gifs) and all(f[k].shape[0] == len(kept) for k in shapes)
  others = [i for i in range(len(g["labels"])) if i not in kept]
  label, seed = g["labels"][others[0]], others[0] % 2
  assert cli.main(["rollout", str(folder), "--run", str(label), "--seed", str(seed)]) == 2
  assert "keeps only the parameters of the agents its report shows" in capsys.readouterr().err


def test_rollout_program_is_reused_until_its_maze_file_changes(tmp_path):
  """The rollout's env and jitted program are built once per sweep and maze layout, for
  every agent of a report; a maze file edited since builds them anew."""
  import dataclasses

  from softdmp_jax.config import load_spec
  from softdmp_jax.deep.rollout import _program
  from softdmp_jax.envs.layout import MAZE_DIR

  maze = tmp_path / "my_umaze.txt"
  maze.write_text((MAZE_DIR / "umaze.txt").read_text())
  spec = dataclasses.replace(load_spec("smoke_maze"), maze=str(maze))
  first = _program(spec)
  assert _program(spec) is first
  maze.write_text(maze.read_text().replace("#.G...", "#..G.."))
  moved = _program(spec)
  assert moved is not first
  assert moved[0].layout.goal != first[0].layout.goal


@pytest.mark.slow
def test_kill_9_then_resume_equals_the_uninterrupted_run(tmp_path, smoke):
  """A sweep killed with SIGKILL after its first checkpoint, then resumed, ends with exactly
  the episodes, losses and buffer counts of the uninterrupted run (the `smoke` fixture)."""
  out = tmp_path / "smoke_maze"
  cmd = [sys.executable, "-m", "softdmp_jax.cli", "--devices", str(jax.local_device_count()),
         "sweep", "smoke_maze", "--out", str(tmp_path), "--no-progress"]
  proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
  try:
    deadline = time.time() + 600
    while not (out / "checkpoint" / "1").is_dir() and proc.poll() is None:
      assert time.time() < deadline, "no checkpoint appeared"
      time.sleep(0.2)
  finally:
    proc.kill()
    proc.wait()
  assert not (out / "agents.npz").exists(), "the run finished before it could be killed"
  assert cli.main(["sweep", "smoke_maze", "--out", str(tmp_path), "--no-progress",
                   "--resume"]) == 0
  manifest = json.loads((out / "manifest.json").read_text())
  assert manifest["timing"]["resumed_from_chunk"] >= 1
  assert not (out / "checkpoint").exists()  # removed once the results are complete
  resumed, full = np.load(out / "agents.npz"), np.load(smoke / "agents.npz")
  for k in ("steps", "count", "length", "collisions", "ret", "success", "replay_added"):
    np.testing.assert_array_equal(resumed[k], full[k], err_msg=k)
  # the last minibatch loss, a mean of 16: seen to differ by up to 1e-8 (on a loss of
  # 1.3e-4) in some orders of the test suite (XLA's CPU reductions), while every episode
  # above is identical; since the physics solver stops at its tolerance (1e-6), such
  # rounding can change its iteration count, and the loss was seen 3e-4 (relative) apart
  np.testing.assert_allclose(resumed["loss"], full["loss"], rtol=2e-3, atol=1e-7)
  # a finished sweep is not run again
  assert cli.main(["sweep", "smoke_maze", "--out", str(tmp_path), "--resume"]) == 0


@pytest.mark.slow
def test_a_kept_checkpoint_extends_a_finished_run(tmp_path, smoke, capsys):
  """A finished 400-step sweep that kept its last checkpoint, resumed with the config's 600
  steps, ends with exactly the episodes and buffer counts of the 600-step run (the `smoke`
  fixture). Resumed with fewer steps than its checkpoint holds, it is refused by name, and
  the finished folder is left as it was."""
  base = ["sweep", "smoke_maze", "--out", str(tmp_path), "--no-progress"]
  out = tmp_path / "smoke_maze"
  assert cli.main(base + ["--set", "learning.n_steps=400",
                          "--set", "learning.keep_checkpoint=true"]) == 0
  assert (out / "manifest.json").is_file() and (out / "checkpoint" / "2").is_dir()
  _check_inspect(out, smoke, capsys)
  capsys.readouterr()
  assert cli.main(base + ["--resume", "--set", "learning.n_steps=200"]) == 2
  assert "after chunk 2 (400 steps), past this run's 200" in capsys.readouterr().err
  assert json.loads((out / "config.json").read_text())["learning"]["n_steps"] == 400
  assert (out / "manifest.json").is_file()
  assert cli.main(base + ["--resume"]) == 0
  manifest = json.loads((out / "manifest.json").read_text())
  assert manifest["timing"]["resumed_from_chunk"] == 2
  assert manifest["timing"]["steps_done"] == 600
  assert not (out / "checkpoint").exists()  # this run did not keep it
  extended, full = np.load(out / "agents.npz"), np.load(smoke / "agents.npz")
  for k in ("steps", "count", "length", "collisions", "ret", "success", "replay_added"):
    np.testing.assert_array_equal(extended[k], full[k], err_msg=k)
  np.testing.assert_allclose(extended["loss"], full["loss"], rtol=2e-3, atol=1e-7)


def _check_inspect(out, no_checkpoint, capsys):
  """`softdmp inspect` on a kept checkpoint: one row per agent, in the sweep's order, over
  exactly the transitions its buffers hold (agents.npz counts them independently), the
  hard-max weight's share only for MaxPain agents and the stuck share only where the
  buffer order is robot order; a folder without a checkpoint is refused by name."""
  assert cli.main(["inspect", str(out)]) == 0
  rows = list(csv.DictReader(open(out / "walls.csv")))
  g = np.load(out / "agents.npz")
  cfg = json.loads((out / "config.json").read_text())
  assert [r["label"] for r in rows] == list(g["labels"])
  assert [int(r["seed"]) for r in rows] == [0, 1] * len(cfg["run"])
  held = np.minimum(g["replay_added"], cfg["learning"]["buffer_size"])
  for r, h in zip(rows, held):
    sep = r["method"] == "softdmp_sep"
    assert int(r["transitions"]) == (h.sum() if sep else h[0]), r["label"]
    assert int(r["step"]) == 400 and 0 <= float(r["contact_frac"]) <= 1
    assert (r["stuck_frac"] == "nan") == sep
    if not sep:
      assert 0 <= float(r["stuck_frac"]) <= float(r["contact_frac"])
    assert (r["acts_plus_free"] == "") == (r["method"] in ("dqn", "sql"))
    assert float(r["spread_free"]) >= 0
    assert abs(sum(map(float, r["actions_free"].split())) - 1) < 0.02
  capsys.readouterr()
  assert cli.main(["inspect", str(no_checkpoint)]) == 2
  assert "no checkpoint" in capsys.readouterr().err


@pytest.mark.slow
def test_smoke_sweep_on_4_devices_equals_1_device(tmp_path, smoke):
  """The grid laid over 4 forced CPU devices (14 agents padded to 16) gives every agent the
  episodes it has on the device count of this process (1 or the cores)."""
  from conftest import subprocess_env
  env = subprocess_env(host_devices=4)
  cmd = [sys.executable, "-m", "softdmp_jax.cli", "sweep", "smoke_maze", "--out", str(tmp_path),
         "--no-progress"]
  res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
  assert res.returncode == 0, res.stderr[-2000:]
  assert "4 device(s)" in res.stdout
  four, one = np.load(tmp_path / "smoke_maze" / "agents.npz"), np.load(smoke / "agents.npz")
  for k in ("steps", "count", "length", "collisions", "ret", "success", "replay_added"):
    np.testing.assert_array_equal(four[k], one[k], err_msg=k)
  # Not bitwise: XLA's CPU kernels for 4 agents per device and for 7 or 14 round differently,
  # and 600 SGD updates carry that into the parameters (seen: losses within 0.5%). Over a long
  # run the trajectories will part; the tabular learner is bitwise (test_tabular_learning).
  np.testing.assert_allclose(four["loss"], one["loss"], rtol=2e-2, atol=1e-6)


def _free_port() -> int:
  import socket

  with socket.socket() as s:
    s.bind(("localhost", 0))
    return s.getsockname()[1]


def _wait_for(path, proc, what, timeout=600):
  deadline = time.time() + timeout
  while not path.exists() and proc.poll() is None:
    assert time.time() < deadline, f"no {what} appeared"
    time.sleep(0.1)


@pytest.mark.slow
def test_2_processes_killed_then_resumed_equal_1_process(tmp_path, smoke):
  """Two CPU processes joined by jax.distributed (localhost coordinator) each train half of
  the grid. Process 1 is killed with SIGKILL after its first checkpoint, process 0 once its
  share is finished; resumed, process 0 keeps its finished share, process 1 continues from its
  checkpoint, and process 0 merges the shards into the files of the one-process run."""
  from conftest import subprocess_env
  env = subprocess_env()
  shards = tmp_path / "smoke_maze" / "shards"

  def start(port, *extra):
    cmd = lambda i: [sys.executable, "-m", "softdmp_jax.cli", "--devices", "1", "--coordinator",
                     f"localhost:{port}", "--num-processes", "2", "--process-id", str(i),
                     "sweep", "smoke_maze", "--out", str(tmp_path), "--no-progress", *extra]
    return [subprocess.Popen(cmd(i), env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True) for i in range(2)]

  p0, p1 = start(_free_port())
  try:
    # a multi-process run's checkpoints are per-process .npz files (softdmp_jax/checkpoint.py)
    _wait_for(shards / "process001" / "checkpoint" / "chunk000001.npz", p1,
              "checkpoint of process 1")
    assert p1.poll() is None, "process 1 finished before it could be killed"
    p1.kill()
    _wait_for(shards / "process000" / "timing.json", p0, "finished share of process 0")
  finally:
    for p in (p0, p1):
      p.kill()
      p.communicate()
  assert (shards / "process000" / "timing.json").is_file()
  assert not (shards / "process001" / "timing.json").exists()
  assert not (tmp_path / "smoke_maze" / "agents.npz").exists()

  procs = start(_free_port(), "--resume")
  logs = [p.communicate(timeout=900)[0] for p in procs]
  for p, log in zip(procs, logs):
    assert p.returncode == 0, log[-3000:]
  assert "this share already finished; not rerun" in logs[0]
  assert "process 1 of 2: agents 7-13" in logs[1] and "resumed from the checkpoint" in logs[1]
  assert "merged the 2 processes" in logs[0]
  out = tmp_path / "smoke_maze"
  two, one = np.load(out / "agents.npz"), np.load(smoke / "agents.npz")
  np.testing.assert_array_equal(two["labels"], one["labels"])
  for k in ("steps", "count", "length", "collisions", "ret", "success", "replay_added"):
    np.testing.assert_array_equal(two[k], one[k], err_msg=k)
  np.testing.assert_allclose(two["loss"], one["loss"], rtol=2e-2, atol=1e-6)  # as on 4 devices
  assert not shards.exists()  # merged, then removed
  timing = json.loads((out / "manifest.json").read_text())["timing"]
  assert timing["processes"] == 2 and timing["agents"] == 14
  _assert_same_summary(out / "summary.csv", smoke / "summary.csv")


def _assert_same_summary(a, b):
  """Two summary.csv files agree: every column exactly but the state values (v_*), which
  come from the networks' Q and round like the losses (compared to rtol 1e-3)."""
  ra, rb_ = list(csv.DictReader(open(a))), list(csv.DictReader(open(b)))
  assert len(ra) == len(rb_) and list(ra[0]) == list(rb_[0])
  for x, y in zip(ra, rb_):
    for k in x:
      if k.startswith("v_") and x[k]:
        np.testing.assert_allclose(float(x[k]), float(y[k]), rtol=1e-3, err_msg=k)
      else:
        assert x[k] == y[k], (k, x[k], y[k])


@pytest.mark.parametrize("method", ["concat", "conv", "shifted"])
@pytest.mark.parametrize("shape,stride", [((32, 32), 2), ((7, 5), 2), ((6, 6), 1)])
def test_patch_conv_equals_flax_conv(shape, stride, method):
  """The networks' patch-matmul convolution, its patches cut each way, equals nn.Conv (SAME
  padding, odd sizes too) with the same parameters, to float32 rounding, and under a vmap over
  agents with their own parameters (the grid's layout) equals each agent alone."""
  import flax.linen as nn
  from softdmp_jax.deep.networks import PatchConv
  x = jax.random.uniform(jax.random.key(0), (2,) + shape + (3,))
  ours = PatchConv(5, 3, stride, method=method)
  params = ours.init(jax.random.key(1), x)
  params = jax.tree.map(lambda p: p + 0.1, params)  # a nonzero bias too
  ref = nn.Conv(5, (3, 3), strides=(stride, stride), padding="SAME")
  np.testing.assert_allclose(ours.apply(params, x), ref.apply(params, x), rtol=1e-5, atol=1e-6)
  agents = jax.tree.map(lambda p: jnp.stack([p, -p, 2 * p]), params)
  xs = jnp.stack([x, x[::-1], 1 - x])
  batched = jax.vmap(ours.apply)(agents, xs)
  for i in range(3):
    alone = ref.apply(jax.tree.map(lambda p: p[i], agents), xs[i])
    np.testing.assert_allclose(batched[i], alone, rtol=1e-5, atol=1e-5)


def test_network_convs_share_parameters():
  """FusionQNet's convolution paths take one parameter tree and give the same Q (bfloat16
  patches: to bfloat16's rounding); "auto"
  picks lax.conv off GPUs (its episodes are bitwise across device layouts there)."""
  from softdmp_jax.deep.networks import resolve_conv
  _, _, _, batch = _net_and_params()
  nets = [FusionQNet(num_actions=A, hidden=16, conv_features=(4, 4), lidar_features=8, conv=c)
          for c in ("patches", "lax", "patches_bf16", "patches_conv", "patches_shifted")]
  params = nets[0].init(jax.random.key(2), batch["obs"])
  for net in nets[1:]:
    chex.assert_trees_all_equal_shapes(params, net.init(jax.random.key(2), batch["obs"]))
  q = [np.asarray(net.apply(params, batch["obs"])) for net in nets]
  for other in (q[1], q[3], q[4]):
    np.testing.assert_allclose(q[0], other, rtol=1e-5, atol=1e-6)
  # bfloat16 keeps 8 significant bits: close, and not equal (the option is a real change)
  scale = np.abs(q[0]).max()
  assert np.abs(q[2] - q[0]).max() < 2e-2 * scale and not np.array_equal(q[2], q[0])
  assert resolve_conv("auto") == ("patches" if jax.default_backend() == "gpu" else "lax")


def test_hinted_replay_write_equals_replay_add():
  """The candidate write (unique, sorted scatter indices) stores what the default
  `replay.add` stores, buffers, pointers and counts, under vmap and past wrap-around."""
  add_hinted = lambda r, x, m: rb.add(r, x, m, hinted=True)
  example = {"obs": jnp.zeros((2, 2, 3), jnp.uint8), "r": jnp.float32(0)}
  ours = theirs = jax.vmap(lambda _: rb.init_replay(example, 3, 2))(jnp.arange(4))
  step = lambda f: jax.jit(jax.vmap(f))
  for t in range(7):
    x = {"obs": jnp.full((4, 2, 2, 3), t, jnp.uint8), "r": jnp.arange(4.0) + t}
    mask = jnp.stack([jnp.arange(4) % 2 == t % 2, jnp.arange(4) % 2 != t % 2], axis=1)
    ours, theirs = step(add_hinted)(ours, x, mask), step(rb.add)(theirs, x, mask)
  chex.assert_trees_all_equal(ours, theirs)
  assert int(theirs.added.sum()) == 28


def test_replay_add_of_several_robots_equals_their_writes_in_turn():
  """An agent's robots write their transitions at once (leaves [R, ...], mask [R, K]): the
  buffers, pointers and counts equal R single writes in robot order, past wrap-around, under
  jit and vmap, hinted or not; more transitions than the capacity at once is an error."""
  example = {"obs": jnp.zeros((2, 3), jnp.uint8), "r": jnp.float32(0)}
  robots, cap = 3, 4
  rng = np.random.default_rng(0)
  together = {h: jax.vmap(lambda _: rb.init_replay(example, cap, 2))(jnp.arange(2))
              for h in (False, True)}
  in_turn = together[False]
  one = jax.jit(jax.vmap(rb.add))
  many = {h: jax.jit(jax.vmap(functools.partial(rb.add, hinted=h))) for h in together}
  for t in range(6):
    x = {"obs": jnp.asarray(rng.integers(0, 255, (2, robots, 2, 3)), jnp.uint8),
         "r": jnp.asarray(rng.normal(size=(2, robots)), jnp.float32)}
    mask = jnp.asarray(rng.random((2, robots, 2)) < 0.6)
    together = {h: many[h](together[h], x, mask) for h in together}
    for i in range(robots):
      in_turn = one(in_turn, jax.tree.map(lambda v: v[:, i], x), mask[:, i])
  chex.assert_trees_all_equal(together[False], in_turn)
  chex.assert_trees_all_equal(together[True], in_turn)
  with pytest.raises(ValueError, match="exceed the buffers' capacity"):
    rb.add(rb.init_replay(example, 2), jax.tree.map(lambda v: v[0], x),
           jnp.ones((robots, 1), bool))


@pytest.mark.slow
def test_joint_sweep_of_two_mazes_resumes_and_equals_each_alone(tmp_path, smoke):
  """Two maze sweeps run as one batch of agents (`softdmp sweep A B`), interrupted after
  their second chunk (the interrupt saves a checkpoint of exactly that point, beside the
  periodic one after chunk 1) and resumed, write each its own folder, and the U-maze agents
  end with the episodes they have when the U-maze runs alone (the `smoke` fixture)."""
  from softdmp_jax.sweeps import run_maze_sweeps

  tmaze = tmp_path / "smoke_tmaze.toml"
  tmaze.write_text((SWEEP_DIR / "smoke_maze.toml").read_text().replace(
      'maze = "umaze"', 'maze = "tmaze"'))

  said = []

  def log(msg):
    said.append(msg.strip())
    if msg.strip().startswith("chunk 2/"):
      raise KeyboardInterrupt

  with pytest.raises(KeyboardInterrupt):
    run_maze_sweeps([load_config("smoke_maze"), load_config(str(tmaze))], tmp_path,
                     progress=False, log=log)
  saving = next(i for i, m in enumerate(said) if m.startswith("saving the state after chunk 2 ("))
  assert said[saving].endswith(" GiB) ...") and said[saving + 1].startswith("saved a checkpoint")
  for name in ("smoke_maze", "smoke_tmaze"):
    assert (np.load(tmp_path / name / "agents.partial.npz")["steps"] == 400).all()
  assert (tmp_path / "smoke_maze+smoke_tmaze" / "checkpoint").is_dir()
  assert cli.main(["sweep", "smoke_maze", str(tmaze), "--out", str(tmp_path),
                   "--no-progress", "--resume"]) == 0
  joint, alone = np.load(tmp_path / "smoke_maze" / "agents.npz"), np.load(smoke / "agents.npz")
  for k in ("steps", "count", "length", "collisions", "ret", "success", "replay_added"):
    np.testing.assert_array_equal(joint[k], alone[k], err_msg=k)
  # the last minibatch loss: the joint program has another batch size, so XLA's CPU kernels
  # round differently and the parameters drift apart in the last digits (seen: up to 0.3% of
  # the loss, depending on the order of the test suite), while every action and episode
  # above is the same
  np.testing.assert_allclose(joint["loss"], alone["loss"], rtol=1e-2, atol=1e-6)
  other = np.load(tmp_path / "smoke_tmaze" / "agents.npz")
  assert len(other["count"]) == len(alone["count"]) and (other["steps"] == 600).all()
  assert not np.array_equal(other["collisions"], alone["collisions"])  # another maze
  for name in ("smoke_maze", "smoke_tmaze"):
    manifest = json.loads((tmp_path / name / "manifest.json").read_text())
    assert manifest["timing"]["joint"] == ["smoke_maze", "smoke_tmaze"]
    assert manifest["timing"]["resumed_from_chunk"] == 2
    assert (tmp_path / name / "scatter.png").is_file()
    assert not (tmp_path / name / "agents.partial.npz").exists()
  assert not (tmp_path / "smoke_maze+smoke_tmaze").exists()  # the shared checkpoints are gone


def test_resume_with_another_config_names_the_first_difference(tmp_path):
  """A checkpoint saved under one config refuses to resume under another, naming the first
  key that differs (even inside a joint sweep's list of configs), before anything loads."""
  from softdmp_jax.checkpoint import CheckpointError, SweepCheckpoints

  cfg = {"joint": [{"learning": {"alpha": 0.025, "seeds": 5}}, {"learning": {"alpha": 0.03}}]}
  state = {"x": jnp.arange(3.0)}
  ckpt = SweepCheckpoints(tmp_path / "checkpoint", cfg)
  ckpt.save(1, state)
  ckpt.close()
  step, back = SweepCheckpoints(tmp_path / "checkpoint", cfg).restore(state)
  assert step == 1 and np.array_equal(back["x"], state["x"])
  other = {"joint": [cfg["joint"][0], {"learning": {"alpha": 0.02}}]}
  with pytest.raises(CheckpointError, match=r"joint\.1\.learning\.alpha differs \(0\.03 "
                                            r"against 0\.02\)"):
    SweepCheckpoints(tmp_path / "checkpoint", other).restore(state)
  # saved before env.cholesky existed: it reads as the value every such run had
  old = {"env": {"maze": "umaze"}, "learning": {"alpha": 0.025}}
  ckpt = SweepCheckpoints(tmp_path / "old", old)
  ckpt.save(1, state)
  ckpt.close()
  stated = {**old, "env": {"maze": "umaze", "cholesky": "library"}}
  assert SweepCheckpoints(tmp_path / "old", stated).restore(state)[0] == 1
  with pytest.raises(CheckpointError, match=r"env\.cholesky differs \('library' against "
                                            r"'unrolled'\)"):
    SweepCheckpoints(tmp_path / "old", {**old, "env": {"maze": "umaze",
                                                       "cholesky": "unrolled"}}).restore(state)


def test_resume_into_another_state_layout_is_refused_by_name(tmp_path):
  """Same config, other arrays (a two-buffer checkpoint resumed by a one-buffer trainer):
  one CheckpointError naming the array, not orbax's shape error or a state of wrong shape."""
  from softdmp_jax.checkpoint import CheckpointError, SweepCheckpoints

  cfg = {"learning": {"seeds": 2}}
  two = {"replay": jnp.zeros((2, 5, 3)), "step": jnp.int32(4)}
  ckpt = SweepCheckpoints(tmp_path / "checkpoint", cfg)
  ckpt.save(1, two)
  ckpt.close()
  one = {"replay": jnp.zeros((1, 5, 3)), "step": jnp.int32(4)}
  with pytest.raises(CheckpointError, match=r"array 00000 saved as float32\[2, 5, 3\], "
                                            r"expected float32\[1, 5, 3\].*without --resume"):
    SweepCheckpoints(tmp_path / "checkpoint", cfg).restore(one)
  with pytest.raises(CheckpointError, match=r"2 arrays saved, 3 expected"):
    SweepCheckpoints(tmp_path / "checkpoint", cfg).restore({**two, "extra": jnp.ones(2)})
  step, back = SweepCheckpoints(tmp_path / "checkpoint", cfg).restore(two)
  assert step == 1 and back["replay"].shape == (2, 5, 3)


@pytest.mark.parametrize("own_files", [False, True], ids=["orbax", "per-process npz"])
def test_donating_restore_frees_the_template_only_once_the_layout_matches(tmp_path, own_files,
                                                                          monkeypatch):
  """restore(like, donate=True) deletes like's buffers (a resume holds one state at its peak)
  and returns the saved values, typed PRNG keys and empty arrays included; a refused layout
  leaves like usable. Both storages: orbax's, and the .npz per process of a multi-process run
  (its layout read from the .npy headers alone)."""
  from softdmp_jax.checkpoint import CheckpointError, SweepCheckpoints

  monkeypatch.setattr(SweepCheckpoints, "_own_files", property(lambda self: own_files))
  cfg = {"learning": {"seeds": 2}}
  saved = {"key": jax.random.split(jax.random.key(3), 2), "x": jnp.arange(6.0).reshape(2, 3),
           "empty": jnp.zeros((2, 0))}
  ckpt = SweepCheckpoints(tmp_path / "checkpoint", cfg)
  ckpt.save(4, saved)
  ckpt.close()
  wrong = {**saved, "x": jnp.zeros((3, 3))}
  with pytest.raises(CheckpointError,
                     match=r"saved as float32\[2, 3\], expected float32\[3, 3\]"):
    SweepCheckpoints(tmp_path / "checkpoint", cfg).restore(wrong, donate=True)
  assert not wrong["x"].is_deleted() and float(wrong["x"].sum()) == 0.0
  like = {"key": jax.random.split(jax.random.key(0), 2), "x": jnp.zeros((2, 3)),
          "empty": jnp.zeros((2, 0))}
  step, back = SweepCheckpoints(tmp_path / "checkpoint", cfg).restore(like, donate=True)
  assert step == 4 and like["x"].is_deleted() and like["key"].is_deleted()
  np.testing.assert_array_equal(back["x"], saved["x"])
  np.testing.assert_array_equal(jax.random.key_data(back["key"]), jax.random.key_data(saved["key"]))
  assert jax.random.key_impl(back["key"]) == jax.random.key_impl(saved["key"])
  assert back["empty"].shape == (2, 0)
