"""MJX mazes against MuJoCo's C engine (mj_step, mj_ray) and the task's rules."""
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from softdmp_jax.envs import sensors
from softdmp_jax.envs.layout import (MAZE_DIR, ROBOT, ROBOT_MAZES, LayoutError, load_layout,
                                     scene_mjcf)
from softdmp_jax.envs.maze_env import make_env
from softdmp_jax.envs.reference import c_rollout, mjx_roller, mujoco_solver_model
from softdmp_jax.envs.solvers import SOLVERS


@pytest.fixture(scope="module")
def env():
  return make_env("umaze", image_size=None, obs_keys=("lidar", "pose", "goal"),
                  start_noise_xy=0.0, start_noise_heading=0.0, max_episode_steps=2000)


@pytest.fixture(scope="module")
def step(env):
  return jax.jit(env.step)


@pytest.fixture(scope="module")
def reset(env):
  return jax.jit(env.reset)


def free_poses(layout, n, rng, margin=0.3):
  cells = [(r, c) for r, row in enumerate(layout.grid) for c, ch in enumerate(row) if ch in ".SG"]
  rows = len(layout.grid)
  out = []
  while len(out) < n:
    r, c = cells[rng.integers(len(cells))]
    x, y = c * layout.cell, (rows - 1 - r) * layout.cell
    x, y = x + rng.uniform(-0.1, 0.1), y + rng.uniform(-0.1, 0.1)
    b = layout.boxes
    dx = np.maximum(np.abs(x - b[:, 0]) - b[:, 2], 0)
    dy = np.maximum(np.abs(y - b[:, 1]) - b[:, 3], 0)
    if np.min(np.hypot(dx, dy)) > margin:
      out.append((x, y, rng.uniform(-np.pi, np.pi)))
  return out


def test_layouts_load_and_merge_walls():
  u = load_layout("umaze")
  x0, x1, y0, y1 = u.extent
  np.testing.assert_allclose([x1 - x0, y1 - y0], [5.5 + 0.15, 4.0 + 0.15])
  assert len(u.boxes) == 6  # 4 outer walls (the left one cut by the divider) + divider
  divider = [b for b in u.boxes if abs(b[1] - 2.0) < 1e-9 and b[3] < 0.1]
  assert len(divider) == 1 and abs(2 * divider[0][2] - (3.5 + 0.15)) < 1e-9
  for name in ROBOT_MAZES:
    lay = load_layout(name)
    assert 4 <= len(lay.boxes) <= 10, name


WALLED_OFF = ("cell = 0.5\nwall = 0.15\nwall_height = 0.5\n"
              "#######\n#S.#..#\n#..#.G#\n#######\n")  # a full wall between S and G


def test_a_goal_the_robot_cannot_reach_is_one_error(tmp_path, capsys):
  """A maze whose goal is walled off from its start fails before anything compiles, in the
  Python API (make_env) and in the CLI; opening the wall (a door wider than the chassis)
  makes it pass."""
  from softdmp_jax import cli
  from softdmp_jax.envs.layout import check_reachable

  path = tmp_path / "walled.txt"
  path.write_text(WALLED_OFF)
  with pytest.raises(LayoutError, match="walled: the goal at .* cannot be reached"):
    make_env(str(path))
  assert cli.main(["sweep", "smoke_maze", "--set", f"env.maze='{path}'", "--dry-run"]) == 2
  assert "cannot be reached from the start" in capsys.readouterr().err
  door = WALLED_OFF.replace("#S.#..#", "#S....#")
  check_reachable(load_layout_text(tmp_path, door), goal_reach=0.35)
  for name in ROBOT_MAZES:
    check_reachable(load_layout(name), goal_reach=0.35)


def load_layout_text(tmp_path, text):
  path = tmp_path / "maze.txt"
  path.write_text(text)
  return load_layout(str(path))


@pytest.mark.parametrize("text, fragment", [
    ("cell = 0.25\nwall = 0.15\nwall_height = 0.5\n###\n#SX\n#G#\n", "line 5: unknown cell"),
    ("cell = 0.25\nwall = 0.15\n###\n#S#\n#G#\n", "missing header line wall_height"),
    ("cell = 0.25\nwall = 0.15\nwall_height = 0.5\nsize = 3\n###\n", "line 4: unknown header"),
    ("cell = x\nwall = 0.15\nwall_height = 0.5\n###\n", "cell needs a number"),
    ("cell = 0.25\nwall = 0.15\nwall_height = 0.5\n####\n#SS#\n#G.#\n####\n", "exactly one 'S'"),
])
def test_malformed_maze_file(tmp_path, text, fragment):
  path = tmp_path / "bad.txt"
  path.write_text(text)
  with pytest.raises(LayoutError) as err:
    load_layout(path)
  assert fragment in str(err.value)


def test_unknown_maze_and_option():
  with pytest.raises(FileNotFoundError, match="umaze"):
    make_env("no_such_maze")
  with pytest.raises(TypeError, match="unknown option 'n_beam'"):
    make_env("umaze", n_beam=10)
  with pytest.raises(ValueError, match="Waffle Pi"):
    make_env("umaze", linear_velocity=0.5)
  with pytest.raises(ValueError, match="ls_iterations"):
    make_env("umaze", ls_iterations=0)
  with pytest.raises(ValueError, match="reshape JAX's solver"):
    make_env("umaze", impl="warp", solver_loop="fixed")
  with pytest.raises(ValueError, match="one maze per env"):
    make_env(["umaze", "tmaze"], impl="warp")
  with pytest.raises(ValueError, match=r"5 robots in one call exceed env.warp_robots \(4\)"):
    make_env("umaze", impl="warp", warp_robots=4).check_batch(5)


@pytest.mark.parametrize("name", ROBOT_MAZES)
def test_lidar_matches_mj_ray(name):
  env = make_env(name, image_size=None, obs_keys=("lidar",), n_beams=360)
  m, d = env.mj_model, mujoco.MjData(env.mj_model)
  base = m.body("base").id
  scan = jax.jit(lambda o, h: sensors.lidar_scan(env.scene, o, h, jnp.asarray(env.lidar_angles)))
  geomid = np.zeros(1, np.int32)
  for x, y, th in free_poses(env.layout, 8, np.random.default_rng(0)):
    d.qpos[:] = [x, y, th]
    mujoco.mj_forward(m, d)
    origin = d.site("lidar").xpos.copy()
    ours = np.asarray(scan(jnp.asarray(origin, jnp.float32), th))
    ref = np.array([mujoco.mj_ray(m, d, origin, np.array([np.cos(a + th), np.sin(a + th), 0.0]),
                                  None, 1, base, geomid) for a in env.lidar_angles])
    ref = np.where(ref < 0, np.inf, ref)
    assert np.array_equal(np.isfinite(ours), np.isfinite(ref))
    hit = np.isfinite(ref)
    np.testing.assert_allclose(ours[hit], ref[hit], atol=1e-4)


def test_camera_depth_matches_mj_ray_and_sees_goal():
  env = make_env("umaze", image_size=(12, 16), obs_keys=("image",))
  m, d = env.mj_model, mujoco.MjData(env.mj_model)
  base = m.body("base").id
  cam = jax.jit(env.camera)
  rays = np.asarray(env._camera_rays, np.float64)
  geomid = np.zeros(1, np.int32)
  # Facing the goal post from 1 m, plus random poses.
  poses = [(1.5, 3.0, np.pi)] + free_poses(env.layout, 3, np.random.default_rng(1))
  for i, (x, y, th) in enumerate(poses):
    d.qpos[:] = [x, y, th]
    mujoco.mj_forward(m, d)
    img, depth = cam(jnp.asarray([x, y, th], jnp.float32))
    assert img.shape == (12, 16, 3) and img.dtype == jnp.uint8
    origin = d.site("camera").xpos.copy()
    rot = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    ref = np.array([mujoco.mj_ray(m, d, origin, rot @ r, None, 1, base, geomid) for r in rays])
    ref = np.where(ref < 0, np.inf, ref).reshape(12, 16)
    close = np.isfinite(ref) & (ref < 5.0)  # the C floor plane is finite; ours is not
    np.testing.assert_allclose(np.asarray(depth)[close], ref[close], atol=1e-3, rtol=1e-4)
    if i == 0:
      red = (img[..., 0] > 150) & (img[..., 1] < 60)
      assert red.sum() >= 4, "the goal post must be visible in the camera"


def test_mjx_matches_c_engine_with_wall_contacts(env, reset, step):
  """MJX with the maze's fast solver settings (8 Newton iterations, 5 line-search steps,
  tolerance 1e-6, the 4 deepest contacts) against the C engine with MuJoCo's defaults (100,
  50, 1e-8, every pair)."""
  state = reset(jax.random.key(0))
  rng = np.random.default_rng(0)
  actions = np.concatenate([np.full(160, 2), rng.integers(0, 5, 160)])  # into the far wall
  qpos0 = np.asarray(state.data.qpos, np.float64)
  ours, touched = [], []
  for a in actions:
    state = step(state, int(a))
    ours.append(np.asarray(state.data.qpos))
    touched.append(bool(state.info["collision"]))
  ref, ref_contact = c_rollout(env, qpos0, actions, mujoco_solver_model())
  assert ref_contact.sum() > 50, "the test path must press against walls"
  # float32 MJX vs float64 C; sliding contacts amplify rounding over the 320 steps (seen:
  # 5.6e-3 m here; 7.3e-3 on another path with 20 line-search steps, docs/envs.md)
  np.testing.assert_allclose(np.asarray(ours), ref, atol=1e-2)
  assert np.mean(np.asarray(touched) == ref_contact) > 0.97


def test_a_step_reads_only_the_state_so_reset_needs_no_forward_pass(env, reset, step):
  """reset and the auto-reset set only the state (qpos, qvel, warm start, time, ...), no
  mjx.forward: the next mjx.step derives everything else. With every derived quantity of the
  reset's data NaN (body poses, forces, contacts, constraint rows), the episode is the same
  bit for bit."""
  state = reset(jax.random.key(2))
  d = state.data
  # MuJoCo's state components (mjtState, all that mjSTATE_INTEGRATION saves); every other
  # field of mjx.Data is derived from them
  inputs = {"time", "qpos", "qvel", "act", "history", "qacc_warmstart", "plugin_state", "ctrl",
            "qfrc_applied", "xfrc_applied", "eq_active", "mocap_pos", "mocap_quat", "userdata"}
  nan = lambda t: jax.tree.map(
      lambda x: jnp.full_like(x, jnp.nan) if jnp.issubdtype(x.dtype, jnp.floating) else x, t)
  derived = {f.name: nan(getattr(d, f.name)) for f in dataclasses.fields(d)
             if not f.name.startswith("_") and f.name not in inputs}
  assert {"xpos", "geom_xpos", "qacc", "qfrc_constraint"} <= set(derived)
  poisoned = state.replace(data=d.replace(**derived).replace(_impl=nan(d._impl)))
  for a in (2, 2, 0, 4, 1):
    state, poisoned = step(state, a), step(poisoned, a)
    for k in state.obs:
      np.testing.assert_array_equal(np.asarray(state.obs[k]), np.asarray(poisoned.obs[k]))
    for field in ("qpos", "qvel", "qacc_warmstart"):
      np.testing.assert_array_equal(np.asarray(getattr(state.data, field)),
                                    np.asarray(getattr(poisoned.data, field)))


@pytest.mark.slow
def test_fast_solver_keeps_the_trajectory(env, reset, step):
  """The maze's solver defaults (MazeOptions: 8 iterations, 5 line-search steps, tolerance
  1e-6, 4 contacts) give MJX the wall-pressing trajectory of MuJoCo's own settings, in MJX,
  with the same wall contacts at every step. The poses part by float32 rounding amplified
  along the sliding contact (seen: 3.7e-3 m on this path, 1e-5 on 7 others; with 4 Newton
  iterations 0.1 m: docs/envs.md)."""
  mujoco_solver = make_env("umaze", image_size=None, obs_keys=("lidar", "pose", "goal"),
                           start_noise_xy=0.0, start_noise_heading=0.0, max_episode_steps=2000,
                           **SOLVERS["mujoco"])
  assert env.mj_model.opt.iterations == 8 and mujoco_solver.mj_model.opt.iterations == 100
  rng = np.random.default_rng(0)
  actions = np.concatenate([np.full(160, 2), rng.integers(0, 5, 160)])
  ours = mjx_roller(env)(actions)
  ref = mjx_roller(mujoco_solver)(actions)
  np.testing.assert_allclose(np.asarray(ours.data.qpos), np.asarray(ref.data.qpos), atol=1e-2)
  touched = np.asarray(ours.info["collision"])
  assert touched.sum() > 50
  np.testing.assert_array_equal(touched, np.asarray(ref.info["collision"]))


@pytest.mark.slow
def test_fixed_trip_solver_loop_keeps_the_trajectory(env):
  """solver_loop="fixed" (envs.solver_patches) runs MJX's own solver iterations as a masked scan
  of `iterations` trips, here with the line search unrolled (ls_unroll): on the wall-pressing
  path it gives the while loop's poses and the same contacts at every step, and MJX's solve
  still has the one while loop it replaces and the two factorisation calls that
  cholesky="unrolled" replaces (its accuracy: `softdmp bench env --accuracy`, docs/envs.md)."""
  from softdmp_jax.envs.solver_patches import solve_calls
  import mujoco.mjx as mjx

  fixed = make_env("umaze", image_size=None, obs_keys=("lidar", "pose", "goal"),
                   start_noise_xy=0.0, start_noise_heading=0.0, max_episode_steps=2000,
                   **SOLVERS["fixed_unroll"])
  data = mjx.forward(env.mjx_model, mjx.make_data(env.mjx_model))
  calls = solve_calls(env.mjx_model, data)
  assert calls["while_loop"] == 1 and calls["cho_factor"] >= 1
  assert calls["cho_solve"] == calls["cho_factor"]
  rng = np.random.default_rng(0)
  actions = np.concatenate([np.full(160, 2), rng.integers(0, 5, 160)])
  ours, ref = mjx_roller(fixed)(actions), mjx_roller(env)(actions)
  touched = np.asarray(ours.info["collision"])
  assert touched.sum() > 50
  np.testing.assert_array_equal(touched, np.asarray(ref.info["collision"]))
  np.testing.assert_allclose(np.asarray(ours.data.qpos), np.asarray(ref.data.qpos), atol=1e-5)


def test_masked_scan_loop_is_the_while_loop_at_any_unroll():
  """solver_loop="fixed"'s loop (envs.solver_patches.masked_scan_loop) equals lax.while_loop
  exactly whether its trips are rolled, partly or wholly unrolled (newton_unroll), also where
  the while loop stops before the trips run out and the remaining ones are masked."""
  from softdmp_jax.envs.solver_patches import masked_scan_loop, patched_solver
  cond = lambda c: (c[0] < c[2]) & (c[1] < 1e3)
  body = lambda c: (c[0] + 1, c[1] * 1.7 + jnp.sin(c[1]), c[2])
  for stop in (3, 8):  # the while loop ends within the 8 trips, or takes all of them
    init = (jnp.int32(0), jnp.float32(0.3), jnp.int32(stop))
    ref = jax.lax.while_loop(cond, body, init)
    for unroll in (1, 3, 8):
      got = jax.jit(lambda x, u=unroll: masked_scan_loop(cond, body, x, 8, u))(init)
      assert int(got[0]) == int(ref[0]) == stop and float(got[1]) == float(ref[1]), unroll
  with pytest.raises(ValueError, match="1 for the while loop"), \
      patched_solver(None, newton_unroll=2):
    pass


def test_newton_unroll_unrolls_the_fixed_loop_of_the_traced_step():
  """newton_unroll reaches MJX's solve: the traced env step's Newton scan (8 trips) is unrolled
  8 trips per iteration under the preset fixed_unroll_chol_newton and rolled under
  fixed_unroll_chol (no compile: the jaxpr's scans); it needs the fixed loop."""
  import re

  from softdmp_jax.options import OptionError

  def newton_scan_unroll(preset):
    env = make_env("umaze", image_size=None, obs_keys=("lidar",), **SOLVERS[preset])
    text = str(jax.make_jaxpr(lambda s: env.step(s, 2))(env.reset(jax.random.PRNGKey(0))))
    return {u for n, u in re.findall(r"length=(\d+)[^\]]*?unroll=(\d+)", text) if n == "8"}

  assert newton_scan_unroll("fixed_unroll_chol_newton") == {"8"}
  assert newton_scan_unroll("fixed_unroll_chol") == {"1"}
  with pytest.raises(OptionError, match="newton_unroll .* needs solver_loop"):
    make_env("umaze", image_size=None, newton_unroll=8)


def test_unrolled_cholesky_against_float64_numpy():
  """cholesky_unrolled and cholesky_solve_unrolled (the maze solver's cholesky="unrolled") against
  NumPy's float64 factor and solve on random SPD matrices of the sizes they serve, batched
  and under jit; in jax.scipy's (factor, lower) contract either way round; a matrix that is
  not positive definite gives NaN, and sizes past the written-out limit are refused."""
  from softdmp_jax.envs.solver_patches import (UNROLLED_CHOLESKY_MAX_N, cholesky_unrolled,
                                               cholesky_solve_unrolled)
  rng = np.random.default_rng(0)
  for n in (1, 3, UNROLLED_CHOLESKY_MAX_N):
    g = rng.normal(size=(64, n, n))
    a = g @ np.swapaxes(g, -1, -2) + 0.1 * np.eye(n)
    b = rng.normal(size=(64, n))
    factor, x = jax.jit(lambda a, b: (cholesky_unrolled(a), cholesky_solve_unrolled(
        cholesky_unrolled(a), b)))(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32))
    ref = np.linalg.cholesky(a)
    np.testing.assert_allclose(np.asarray(factor), ref, rtol=1e-4, atol=1e-4 * np.abs(ref).max())
    assert np.all(np.triu(np.asarray(factor), 1) == 0)
    xref = np.linalg.solve(a, b[..., None])[..., 0]
    err = np.abs(np.asarray(x) - xref).max(-1) / np.abs(xref).max(-1)
    assert np.all(err < 1e-5 * np.linalg.cond(a)), (n, err.max())  # float32's eps x cond
  # MJX keeps a factor in Data and solves with it elsewhere: jax.scipy's (c, lower) contract
  from softdmp_jax.envs.solver_patches import cho_factor, cho_solve
  a3, b3 = jnp.asarray(a[0], jnp.float32), jnp.asarray(b[:3, :a.shape[-1]].T, jnp.float32)
  for lower in (False, True):
    ours, lib = cho_factor(a3, lower), jax.scipy.linalg.cho_factor(a3, lower)
    assert ours[1] == lib[1]
    np.testing.assert_allclose(np.asarray(ours[0]), np.asarray(lib[0]), rtol=1e-4, atol=1e-5)
    for rhs in (b3[:, 0], b3):  # b [n] and [n, k]
      want = jax.scipy.linalg.cho_solve(lib, rhs)
      for got in (cho_solve(ours, rhs), cho_solve(lib, rhs)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-3, atol=1e-4)
  assert np.isnan(np.asarray(cholesky_unrolled(jnp.asarray([[1.0, 2.0], [2.0, 1.0]])))).any()
  with pytest.raises(ValueError, match="n <="):
    cholesky_unrolled(jnp.eye(UNROLLED_CHOLESKY_MAX_N + 1))


def test_collision_flag_iff_touching(env):
  m, d = env.mj_model, mujoco.MjData(env.mj_model)
  rng = np.random.default_rng(3)
  r = ROBOT["collision_radius"]
  checked = 0
  for _ in range(300):
    x, y = rng.uniform(0.0, 5.5), rng.uniform(0.0, 4.0)
    qpos = np.array([x, y, rng.uniform(-3, 3)])
    dist = float(env.wall_distance(jnp.asarray(qpos, jnp.float32)))
    if abs(dist) < 1e-4 or dist < -r:  # skip the boundary and centres inside walls
      continue
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    assert (dist < 0) == (d.ncon > 0), (qpos, dist, d.ncon)
    checked += 1
  assert checked > 200


@pytest.mark.slow
def test_a_robot_pressed_to_a_wall_escapes_only_by_turning_one_way(env, reset, step):
  """The trap behind the greedy MaxPain agents' long contacts (docs/reproduction.md): every
  action drives forward, so a robot pressed against a wall stays in contact while
  it drives straight or alternates hard left and right, and leaves it within 8 control
  steps by holding one hard turn."""
  straight, left, right = 2, 0, env.num_actions - 1
  for heading in (3.14, 2.4):
    s = reset(jax.random.PRNGKey(0))
    s = s.replace(data=s.data.replace(qpos=s.data.qpos.at[2].set(heading)))
    for _ in range(60):
      if bool(s.info["collision"]):
        break
      s = step(s, straight)
    for _ in range(3):  # pressed into it
      s = step(s, straight)
    assert bool(s.info["collision"])

    def contacts(actions):
      t, out = s, []
      for a in actions:
        t = step(t, a)
        out.append(bool(t.info["collision"]))
      return np.asarray(out)

    assert contacts([straight] * 20).all(), heading
    assert contacts([left, right] * 10).all(), heading
    for turn in (left, right):
      c = contacts([turn] * 20)
      assert not c[8:].any(), (heading, turn, c)


def _waypoint_action(env, qpos, target):
  """Greedy discrete steering toward a waypoint."""
  desired = np.arctan2(target[1] - qpos[1], target[0] - qpos[0])
  err = (desired - qpos[2] + np.pi) % (2 * np.pi) - np.pi
  turn = np.asarray(env.options.angular_velocities) * env.options.control_period
  return int(np.argmin(np.abs(err - turn)))


def test_scripted_path_reaches_goal(env, reset, step):
  state = reset(jax.random.key(1))
  waypoints = [(4.6, 1.0), (4.6, 3.0), (0.5, 3.0)]
  total, reached = 0.0, False
  for _ in range(600):
    qpos = np.asarray(state.data.qpos)
    while len(waypoints) > 1 and np.hypot(*(np.asarray(waypoints[0]) - qpos[:2])) < 0.2:
      waypoints.pop(0)
    state = step(state, _waypoint_action(env, qpos, waypoints[0]))
    total += float(state.reward)
    if bool(state.done):
      reached = True
      break
  assert reached and float(state.reward) == 5.0
  driven = int(state.info["episode_metrics"]["episode_length"])
  assert driven > 200
  # the shortest collision-free path is a lower bound of any driven one (turns not counted)
  from softdmp_jax.bench.env import task_horizon
  bound = task_horizon("umaze")["steps"]
  assert 200 < bound <= driven, (bound, driven)
  assert bool(state.info["episode_metrics"]["success"])
  # auto-reset: back at the start, counters zeroed
  assert int(state.metrics["episode_length"]) == 0 and int(state.metrics["collisions"]) == 0
  np.testing.assert_allclose(np.asarray(state.data.qpos[:2]), env.layout.start, atol=1e-5)


@pytest.mark.slow
def test_vmap_equals_loop_truncation_and_shapes():
  env = make_env("tmaze", image_size=(8, 10), obs_keys=("lidar", "image", "pose", "goal"),
                 max_episode_steps=4, lidar_noise=0.01)
  keys = jax.random.split(jax.random.key(5), 3)
  actions = np.random.default_rng(2).integers(0, 5, (6, 3))
  reset_v, step_v = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
  step_1 = jax.jit(env.step)
  batch = reset_v(keys)
  singles = [jax.tree.map(lambda x, i=i: x[i], batch) for i in range(3)]
  for t in range(6):
    batch = step_v(batch, jnp.asarray(actions[t]))
    singles = [step_1(s, int(a)) for s, a in zip(singles, actions[t])]
    for i, s in enumerate(singles):
      np.testing.assert_allclose(batch.data.qpos[i], s.data.qpos, atol=1e-6)
      np.testing.assert_allclose(batch.obs["lidar"][i], s.obs["lidar"], atol=1e-5)
      assert np.mean(np.asarray(batch.obs["image"][i]) != np.asarray(s.obs["image"])) < 0.02
    assert bool(jnp.all(batch.truncated)) == (t == 3)
  o = batch.obs
  assert o["lidar"].shape == (3, 24) and o["lidar"].dtype == jnp.float32
  assert o["image"].shape == (3, 8, 10, 3) and o["image"].dtype == jnp.uint8
  assert o["pose"].shape == (3, 4) and o["goal"].shape == (3, 3)
  assert float(o["lidar"].min()) >= 0.12 and float(o["lidar"].max()) <= 3.5
  assert env.num_actions == 5 and env.lidar_angles.shape == (24,)
  assert batch.reward.dtype == jnp.float32 and batch.done.dtype == jnp.bool_


@pytest.mark.slow
def test_several_mazes_in_one_env_equal_each_alone():
  """One env of two mazes (walls padded to one count, geometry picked per robot) steps each
  robot as that maze's own env does, wall contacts included; the padding walls are out of
  reach and out of sight."""
  kw = dict(image_size=(6, 8), obs_keys=("lidar", "image", "goal"), n_beams=8)
  names = ("umaze", "three_room")
  both = make_env(list(names), **kw)
  assert both.num_mazes == 2 and both.mj_models[0].ngeom == both.mj_models[1].ngeom
  actions = jnp.asarray(np.concatenate([np.full((180, 2), 2),
                                        np.random.default_rng(1).integers(0, 5, (20, 2))]))
  keys = jax.random.split(jax.random.key(3), 2)

  def roll(e, mazes, k, acts):
    def run(k, acts):
      s = jax.vmap(e.reset)(k, mazes)
      return jax.lax.scan(lambda st, a: (jax.vmap(e.step)(st, a),) * 2, s, acts)[1]
    return jax.jit(run)(k, acts)

  joint = roll(both, jnp.arange(2), keys, actions)
  assert (np.asarray(joint.info["maze"]) == [0, 1]).all()
  for i, name in enumerate(names):
    alone = roll(make_env(name, **kw), jnp.zeros(1, jnp.int32), keys[i:i + 1],
                 actions[:, i:i + 1])
    pick = lambda x: np.asarray(x)[:, i]
    # The padded model's extra (inactive) contact rows change float32 rounding, and sliding
    # along a wall amplifies it, as between MJX and the C engine (seen: 1.2e-3 m at most)
    free = slice(0, 40)  # before the first contact: equal to rounding
    np.testing.assert_allclose(pick(joint.data.qpos)[free], np.asarray(alone.data.qpos)[free, 0],
                               atol=1e-5)
    np.testing.assert_allclose(pick(joint.data.qpos), np.asarray(alone.data.qpos)[:, 0],
                               atol=5e-3)
    np.testing.assert_allclose(pick(joint.obs["lidar"]), np.asarray(alone.obs["lidar"])[:, 0],
                               atol=1e-2)
    assert np.mean(pick(joint.obs["image"]) != np.asarray(alone.obs["image"])[:, 0]) < 0.05
    touched = pick(joint.info["collision"])
    assert np.mean(touched == np.asarray(alone.info["collision"])[:, 0]) > 0.97
    assert touched.sum() > 5 and not touched[free].any(), "contacts only after the free part"


def test_mazes_stepped_together_need_one_wall_height(tmp_path):
  text = (MAZE_DIR / "umaze.txt").read_text().replace("wall_height = 0.5", "wall_height = 0.3")
  (tmp_path / "low.txt").write_text(text)
  with pytest.raises(ValueError, match="one wall_height"):
    make_env(["umaze", str(tmp_path / "low.txt")])
  with pytest.raises(ValueError, match="more than n_walls"):
    scene_mjcf(load_layout("tmaze"), n_walls=2)


def test_contact_timeconst_keeps_the_walls_stiffness_at_a_coarser_timestep():
  """contact_timeconst sets every contact's time constant and turns MuJoCo's refsafe off, so
  that MuJoCo keeps it at a timestep whose refsafe would raise it to two steps; 0 leaves
  MuJoCo's own solref and refsafe."""
  import mujoco
  refsafe = mujoco.mjtDisableBit.mjDSBL_REFSAFE
  layout = load_layout("umaze")
  kept = mujoco.MjModel.from_xml_string(scene_mjcf(layout, 0.04, contact_timeconst=0.04))
  assert kept.opt.disableflags & refsafe and kept.opt.timestep == 0.04
  np.testing.assert_array_equal(kept.geom_solref, np.tile([0.04, 1.0], (kept.ngeom, 1)))
  own = mujoco.MjModel.from_xml_string(scene_mjcf(layout, 0.04))
  assert not own.opt.disableflags & refsafe
  np.testing.assert_array_equal(own.geom_solref, np.tile([0.02, 1.0], (own.ngeom, 1)))
  with pytest.raises(ValueError, match="contact_timeconst must be >= 0"):
    scene_mjcf(layout, contact_timeconst=-0.01)


@pytest.mark.slow
def test_warp_physics_matches_the_c_engine_for_every_robot_of_a_batch():
  """impl = "warp" steps the mazes with MuJoCo Warp's kernels: on the wall-pressing paths its
  poses stay as close to the C engine's as MJX's JAX physics (test above), and a batch with
  more contacts at once than Warp's own default buffer holds (48, shared by the robots of a
  call; with it, robots of this batch part from the C engine by up to 0.5 m) matches the C
  engine robot by robot, in the buffer `warp_robots` sizes."""
  from softdmp_jax.envs.reference import wall_pressing_paths

  kw = dict(image_size=None, obs_keys=("pose",), start_noise_xy=0.0, start_noise_heading=0.0,
            max_episode_steps=2000)
  env = make_env("umaze", impl="warp", warp_robots=96, **kw)
  c_model = mujoco_solver_model()

  def rollout(qpos, actions):
    state = env.reset(jax.random.key(0))
    state = state.replace(data=state.data.replace(qpos=qpos))
    def body(s, a):
      s = env.step(s, a)
      return s, (s.data.qpos, s.info["collision"])
    return jax.lax.scan(body, state, actions)[1]
  batched = jax.jit(jax.vmap(rollout))

  start = np.asarray(jax.jit(env.reset)(jax.random.key(0)).data.qpos)
  paths = np.stack(wall_pressing_paths(8))
  qpos, touched = batched(jnp.tile(jnp.asarray(start), (8, 1)), jnp.asarray(paths))
  for p, q, t in zip(paths, np.asarray(qpos), np.asarray(touched)):
    ref, ref_contact = c_rollout(env, start.astype(np.float64), p, c_model)
    assert ref_contact.sum() > 50
    np.testing.assert_allclose(q, ref, atol=1e-2)  # seen: 2.6e-3 m
    assert np.mean(t == ref_contact) > 0.97

  starts = np.asarray(free_poses(env.layout, 96, np.random.default_rng(1)), np.float32)
  straight = np.full((96, 60), 2)
  qpos, touched = batched(jnp.asarray(starts), jnp.asarray(straight))
  assert np.asarray(touched).sum(0).max() > 48
  compared = 0
  for s, a, q in zip(starts, straight, np.asarray(qpos)):
    ref, _ = c_rollout(env, s.astype(np.float64), a, c_model)
    goal = np.hypot(*(ref[:, :2] - np.asarray(env.layout.goal)).T) < env.options.goal_reach
    if goal.any():  # the env resets a robot at its goal; the C rollout goes on
      continue
    np.testing.assert_allclose(q, ref, atol=1e-2)  # seen: 8e-4 m
    compared += 1
  assert compared > 80
