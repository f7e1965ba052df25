"""Turtlebot3 Waffle Pi maze navigation in MuJoCo MJX (the paper's Gazebo task, Section V.C).

`make_env(maze, **options)` returns a `MazeEnv` with pure `reset(key)` and `step(state,
action)`, jit-able and vmappable across thousands of robots. Physics: a planar base (slide x,
slide y, hinge yaw) with velocity actuators, steered every substep to the differential-drive
velocities of the chosen action (v along the heading, omega about z); `substeps` MJX steps in
a `lax.scan` make one control period. One env may hold several mazes, each robot in one of
them (so one program trains on all three at once). Rewards (DMP, 2021; docs/sources.md): +5 on reaching the
goal (absorbing), -0.5 for every control step in which the chassis touched a wall (the
episode goes on).
"""
from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import io
import os
import sys

import flax.struct
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

# MJX probes for its optional Warp backend at import and prints "Failed to import warp" when
# it is absent (the default backend is JAX's): a newcomer reads that as a broken install.
with contextlib.redirect_stdout(io.StringIO()) as _probe:
  from mujoco import mjx
for _line in _probe.getvalue().splitlines():
  if not _line.startswith(("Failed to import warp:", "Failed to import mujoco_warp:")):
    print(_line)
if "warp" in sys.modules:  # imported by MJX: its log keeps to warnings, not a line per kernel
  sys.modules["warp"].config.log_level = sys.modules["warp"].LOG_WARNING

from softdmp_jax.envs import sensors
from softdmp_jax.envs.base import Env, State, zero_metrics
from softdmp_jax.envs.solver_patches import patched_solver
from softdmp_jax.options import (check_fields, each, finite, in_range, nonneg, nonneg_int, one_of,
                                 option, positive, positive_int, require)
from softdmp_jax.envs.layout import (COLORS, GOAL_HEIGHT, GOAL_RADIUS, ROBOT, MazeLayout,
                                     check_reachable, load_layout, scene_mjcf)

OBS_KEYS = ("lidar", "image", "pose", "goal")


def _speed(limit, unit):
  return lambda v: None if abs(v) <= limit + 1e-9 else f"exceeds the Waffle Pi's {limit} {unit}"


@dataclasses.dataclass(frozen=True)
class MazeOptions:
  """Every number of the task, with its default (project choices are marked in docs/envs.md).

  Each field carries its check and help (softdmp_jax.options); the sweep configs' [env]
  section is derived from the fields marked settable. The solver settings (iterations,
  ls_iterations, tolerance, max_contacts, substep_unroll) were chosen by measurement against
  MuJoCo's C engine (layout.scene_mjcf, docs/envs.md).
  """

  linear_velocity: float = option(0.15, "forward speed of every action (m/s)",
                                  _speed(ROBOT["max_linear"], "m/s"))
  angular_velocities: tuple = option((1.5, 0.75, 0.0, -0.75, -1.5),
                                     "the actions' turn rates (rad/s), the ROBOTIS table",
                                     each(_speed(ROBOT["max_angular"], "rad/s")), kind="floats")
  control_period: float = option(0.2, "seconds per action", positive)
  timestep: float = option(0.02, "physics step (s); substeps = control_period / timestep",
                           positive)
  iterations: int = option(8, "the physics solver's Newton iteration cap", positive_int)
  ls_iterations: int = option(5, "the physics solver's line-search cap", positive_int)
  tolerance: float = option(1e-6, "the physics solver's tolerance", positive)
  solver: str = option("newton", "the physics constraint solver: newton or cg (MuJoCo's "
                       "Newton and conjugate-gradient solvers)", one_of("newton", "cg"))
  impl: str = option("jax", "MJX's physics implementation: jax (MJX in JAX) or warp (MuJoCo "
                     "Warp's kernels through MJX: one maze per env, needs the warp extra, "
                     "`pip install -e '.[warp]'`; solver_loop, newton_unroll, ls_unroll and "
                     "cholesky shape JAX's solver only)", one_of("jax", "warp"))
  warp_robots: int = option(32768, "impl = warp: the most robots stepped in one call; MuJoCo "
                            "Warp's contact buffer, which they share, holds one contact per "
                            "wall for each", positive_int)
  solver_loop: str = option("while", "the solver's iteration loop: while (stop when every "
                            "robot of the batch converged) or fixed (always `iterations` "
                            "masked trips, no host round trip; envs.solver_patches)",
                            one_of("while", "fixed"))
  newton_unroll: int = option(1, "lax.scan unroll of the fixed-trip loop (solver_loop = fixed), "
                              "trips per rolled iteration (its `iterations`: the whole solve as "
                              "straight code; envs.solver_patches)", positive_int)
  cholesky: str = option("unrolled", "MJX's Cholesky factorisations of nv x nv matrices (mass "
                         "matrix, implicit integrator, Newton step): unrolled (written out on "
                         "scalars, fused with the code around it, faster on a GPU; "
                         "envs.solver_patches) or library (jax.scipy's, cuSolver and "
                         "cuBLAS calls on a GPU)", one_of("library", "unrolled"))
  max_contacts: int = option(4, "chassis-wall contacts the solver sees (0: one per wall)",
                             nonneg_int)
  contact_timeconst: float = option(0.0, "the contacts' time constant (s) with MuJoCo's "
                                    "refsafe off, so that a coarser timestep keeps it (0: "
                                    "MuJoCo's solref 0.02, which refsafe raises to two "
                                    "timesteps; layout.scene_mjcf)", nonneg)
  substep_unroll: int = option(1, "lax.scan unroll of the physics substeps", positive_int)
  ls_unroll: int = option(0, "lax.scan unroll of the solver's line search, trips per rolled "
                          "iteration (0: auto, its whole cap on a GPU, where it halves the "
                          "fast task's step, and 1 elsewhere; envs.solver_patches)", nonneg_int)
  n_beams: int = option(24, "lidar beams over 360 degrees (the LDS-01 has 360)",
                        in_range(1, 3600))
  lidar_min: float = option(0.12, "lidar's minimum range (m)", nonneg)
  lidar_max: float = option(3.5, "lidar's maximum range (m)", positive)
  lidar_noise: float = option(0.0, "Gaussian sigma of the lidar (m), 0 for none", nonneg)
  image_size: tuple | None = option((32, 32), "camera (H, W), or None for no camera",
                                    toml=False)
  hfov: float = option(1.0856, "camera's horizontal field of view (rad)", positive)
  goal_reach: float = option(0.35, "centre distance (m) that reaches the goal", positive)
  goal_reward: float = option(5.0, "reward for reaching the goal (absorbing)", finite)
  collision_reward: float = option(-0.5, "reward of a control step touching a wall", finite)
  max_episode_steps: int = option(1000, "truncation (control steps)", positive_int)
  start_noise_xy: float = option(0.2, "half-width (m) of the random start box", nonneg)
  start_noise_heading: float = option(0.3, "heading noise at the start (rad)", nonneg)
  obs_keys: tuple = option(("lidar", "image"), f"observations to return, any of {OBS_KEYS}",
                           each(one_of(*OBS_KEYS)), toml=False)
  final_obs: bool = option(False, "also return the observation an episode ended on "
                           "(info['final_obs']; costs a second render)", toml=False)

  def __post_init__(self):
    check_fields(self)
    ratio = self.control_period / self.timestep
    require(abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1,
            ("control_period", "timestep"), f"control_period ({self.control_period}) must be "
            f"a multiple of timestep ({self.timestep})")
    require(self.newton_unroll == 1 or self.solver_loop == "fixed",
            ("newton_unroll", "solver_loop"), f"newton_unroll ({self.newton_unroll}) unrolls "
            "the fixed-trip loop: it needs solver_loop = \"fixed\"")
    require(self.impl == "jax" or (self.solver_loop, self.newton_unroll, self.ls_unroll)
            == ("while", 1, 0), ("impl", "solver_loop", "newton_unroll", "ls_unroll"),
            "solver_loop, newton_unroll and ls_unroll reshape JAX's solver: with impl = "
            "\"warp\" keep them at \"while\", 1 and 0")
    require(self.impl == "jax" or importlib.util.find_spec("warp") is not None, "impl",
            "impl = \"warp\" needs the warp-lang package: pip install -e '.[warp]'")
    require(self.lidar_min < self.lidar_max, ("lidar_min", "lidar_max"),
            f"lidar_min ({self.lidar_min}) must be below lidar_max ({self.lidar_max})")
    require(self.image_size is None or (len(self.image_size) == 2
                                        and min(self.image_size) >= 1),
            "image_size", f"image_size must be (H, W) or None, got {self.image_size!r}")
    require("image" not in self.obs_keys or self.image_size is not None,
            ("obs_keys", "image_size"), "obs_keys has 'image' but image_size is None")

  @property
  def substeps(self) -> int:
    return int(round(self.control_period / self.timestep))


def warp_problem(options: MazeOptions, mazes: int, robots: int) -> str | None:
  """Why MuJoCo Warp's physics (options.impl = "warp") cannot step `robots` robots in
  `mazes` mazes in one call, or None (also for JAX's physics, which steps any batch)."""
  if options.impl != "warp":
    return None
  if mazes > 1:
    return ("impl = \"warp\" steps one maze per env: MuJoCo Warp's model is shared by every "
            "robot of a call, so the mazes cannot differ inside one")
  if robots > options.warp_robots:
    return (f"{robots} robots in one call exceed env.warp_robots ({options.warp_robots}), for "
            "which MuJoCo Warp's shared contact buffer is sized: raise it")
  return None


def _warp_model_and_data(mj_model, device, robots: int):
  """MuJoCo Warp's model and a zero state template for `mj_model` on `device`, for at most
  `robots` robots stepped in one call.

  The line-search and iteration caps are settings here (`ls_iterations`, `iterations`), so
  their overflow warnings, printed from the kernels on every capped solve, are switched off;
  the capacity warnings stay on. Warp's state keeps the contacts of every robot of a call in
  one buffer (`naconmax`, not batched by `vmap`), so it is sized for one contact per wall
  and robot (the chassis is the only body that collides, a sphere meeting a box at one
  point); its constraint rows are per robot (`njmax`, four per contact of a pyramidal cone)."""
  from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType
  model = mjx.put_model(mj_model, device=device, impl="warp")
  opt = model.opt._impl
  quiet = int(opt.warn_overflow) & ~int(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
  model = model.replace(opt=model.opt.replace(_impl=opt.replace(warn_overflow=quiet)))
  walls = int(np.sum(mj_model.geom_contype != 0)) - 1
  data = mjx.make_data(mj_model, device=device, impl="warp", naconmax=walls * robots,
                       njmax=4 * walls)
  return model, data


@flax.struct.dataclass
class MazeGeometry:
  """One robot's maze, chosen once per reset and step (`MazeEnv.geometry`) and passed to
  the pure pieces: the MJX model with that maze's walls, the sensors' scene (walls, goal)
  and the start pose."""

  model: mjx.Model
  scene: sensors.Scene
  start: jax.Array
  start_heading: jax.Array


def _stacked_differences(models) -> dict:
  """{leaf index: the leaf of every model stacked} for the leaves where the models differ.
  Models of one structure only (scene_mjcf's n_walls): leaves of other shapes are an error.
  (Treedefs holding numpy arrays do not compare equal across models, hence the shapes.)"""
  flat = [jax.tree.flatten(m) for m in models]
  shapes = [[(np.shape(x), np.asarray(x).dtype) for x in leaves] for leaves, _ in flat]
  if any(s != shapes[0] for s in shapes[1:]):
    raise ValueError("the mazes' MJX models differ in structure; pad them to one wall count")
  out = {}
  for i, first in enumerate(flat[0][0]):
    each = [np.asarray(leaves[i]) for leaves, _ in flat]
    if any(x.shape != each[0].shape or not np.array_equal(x, each[0]) for x in each[1:]):
      out[i] = jnp.stack(each)
  return out


class MazeEnv(Env):
  """A maze with one robot; see `make_env`. Built from several layouts, it is one env whose
  every robot lives in one of them: `reset(key, maze)` picks the layout by index, and one
  vmapped program steps robots of all the mazes together (the walls are padded to one count,
  so the MJX models share a structure and differ only in geometry)."""

  def __init__(self, layouts, options: MazeOptions):
    layouts = (layouts,) if isinstance(layouts, MazeLayout) else tuple(layouts)
    if not layouts:
      raise ValueError("MazeEnv needs at least one layout")
    heights = {l.wall_height for l in layouts}
    if len(heights) > 1:
      raise ValueError(f"mazes stepped together need one wall_height, got {sorted(heights)}")
    for l in layouts:
      check_reachable(l, options.goal_reach)
    self.layouts, self.layout = layouts, layouts[0]
    self.options = options
    n_box = max(len(l.boxes) for l in layouts)
    n_walls = n_box if len(layouts) > 1 else None
    name = "turtlebot3_" + "+".join(l.name for l in layouts) if n_walls else None
    self.mj_models = tuple(mujoco.MjModel.from_xml_string(
        scene_mjcf(l, options.timestep, options.ls_iterations, n_walls, name,
                   iterations=options.iterations, tolerance=options.tolerance,
                   max_contacts=options.max_contacts, solver=options.solver,
                   contact_timeconst=options.contact_timeconst))
        for l in layouts)
    self.mj_model = self.mj_models[0]
    # this process's device: in a multi-process run jax.devices()[0] may be another's
    device = jax.local_devices()[0]
    put = lambda m: mjx.put_model(m, device=device)
    if options.impl == "warp":
      problem = warp_problem(options, len(layouts), 1)
      if problem:
        raise ValueError(problem)
      self.mjx_model, self._warp_data = _warp_model_and_data(self.mj_model, device,
                                                             options.warp_robots)
    else:
      self.mjx_model = put(self.mj_model)
    # the leaves in which the mazes' models differ, stacked (none for one maze)
    self._geometry = _stacked_differences(
        [self.mjx_model, *(put(m) for m in self.mj_models[1:])])
    self.num_actions = len(options.angular_velocities)
    self.lidar_angles = np.linspace(0.0, 2 * np.pi, options.n_beams, endpoint=False,
                                    dtype=np.float32)
    # the sensors' walls padded by repeating a maze's first wall, which changes no ray's hit
    walls = np.stack([np.concatenate([l.boxes, np.repeat(l.boxes[:1], n_box - len(l.boxes), 0)])
                      for l in layouts])
    self._scenes = sensors.Scene(walls=jnp.asarray(walls, jnp.float32),
                                 wall_height=layouts[0].wall_height,
                                 goal=jnp.asarray([l.goal for l in layouts], jnp.float32),
                                 goal_radius=GOAL_RADIUS, goal_height=GOAL_HEIGHT)
    self.scene = self._scenes.replace(walls=self._scenes.walls[0], goal=self._scenes.goal[0])
    self._starts = jnp.asarray([l.start for l in layouts], jnp.float32)  # [mazes, 2]
    self._headings = jnp.asarray([l.start_heading for l in layouts], jnp.float32)
    lidar_site = self.mj_model.site("lidar")
    cam_site = self.mj_model.site("camera")
    self._lidar_offset = jnp.asarray(lidar_site.pos, jnp.float32)
    self._camera_offset = jnp.asarray(cam_site.pos, jnp.float32)
    self._actions = jnp.asarray(
        [[options.linear_velocity, w] for w in options.angular_velocities], jnp.float32)
    if options.image_size is not None:
      h, w = options.image_size
      self._camera_rays = jnp.asarray(sensors.camera_rays(h, w, options.hfov))

  def check_batch(self, robots: int) -> None:
    problem = warp_problem(self.options, 1, robots)
    if problem:
      raise ValueError(problem)

  @property
  def num_mazes(self) -> int:
    return len(self.layouts)

  @property
  def final_obs(self) -> bool:
    return self.options.final_obs

  @property
  def lidar_max(self) -> float:
    return self.options.lidar_max

  def geometry(self, maze=0) -> MazeGeometry:
    """The geometry of maze index `maze` (an int, traced or not): the shared MJX model with
    that maze's differing leaves, its walls and goal, its start."""
    leaves, treedef = jax.tree.flatten(self.mjx_model)
    for i, stacked in self._geometry.items():  # empty for one maze: the model as it is
      leaves[i] = stacked[maze]
    scene = self._scenes.replace(walls=self._scenes.walls[maze], goal=self._scenes.goal[maze])
    return MazeGeometry(model=jax.tree.unflatten(treedef, leaves), scene=scene,
                        start=self._starts[maze], start_heading=self._headings[maze])

  # ----------------------------------------------------------------- pieces

  def _sensor_origin(self, qpos, offset):
    c, s = jnp.cos(qpos[2]), jnp.sin(qpos[2])
    return jnp.stack([qpos[0] + c * offset[0] - s * offset[1],
                      qpos[1] + s * offset[0] + c * offset[1], offset[2]])

  def _lidar(self, geo: MazeGeometry, qpos, key=None):
    o = self.options
    raw = sensors.lidar_scan(geo.scene, self._sensor_origin(qpos, self._lidar_offset),
                             qpos[2], jnp.asarray(self.lidar_angles))
    if o.lidar_noise > 0 and key is not None:
      raw = raw + o.lidar_noise * jax.random.normal(key, raw.shape)
    return jnp.clip(raw, o.lidar_min, o.lidar_max)

  def _camera(self, geo: MazeGeometry, qpos):
    h, w = self.options.image_size
    return sensors.camera_image(geo.scene, self._sensor_origin(qpos, self._camera_offset),
                                qpos[2], self._camera_rays, h, w, COLORS)

  def _wall_distance(self, geo: MazeGeometry, qpos) -> jax.Array:
    b = geo.scene.walls
    dx = jnp.maximum(jnp.abs(qpos[0] - b[:, 0]) - b[:, 2], 0.0)
    dy = jnp.maximum(jnp.abs(qpos[1] - b[:, 1]) - b[:, 3], 0.0)
    return jnp.min(jnp.sqrt(dx * dx + dy * dy)) - ROBOT["collision_radius"]

  def _goal_distance(self, geo: MazeGeometry, qpos) -> jax.Array:
    return jnp.hypot(qpos[0] - geo.scene.goal[0], qpos[1] - geo.scene.goal[1])

  def lidar(self, qpos, key=None, maze=0):
    """Ranges [n_beams] in [lidar_min, lidar_max]; Gaussian noise if configured."""
    return self._lidar(self.geometry(maze), qpos, key)

  def camera(self, qpos, maze=0):
    """First-person RGB uint8 [H, W, 3] and depth [H, W]."""
    return self._camera(self.geometry(maze), qpos)

  def wall_distance(self, qpos, maze=0) -> jax.Array:
    """Signed distance from the chassis sphere to the nearest wall (< 0: touching)."""
    return self._wall_distance(self.geometry(maze), qpos)

  def goal_distance(self, qpos, maze=0) -> jax.Array:
    return self._goal_distance(self.geometry(maze), qpos)

  def observe(self, geo: MazeGeometry, data, key=None) -> dict:
    """The observations (options.obs_keys) of a robot in maze `geo` (`geometry`)."""
    qpos = data.qpos
    out = {}
    for k in self.options.obs_keys:
      if k == "lidar":
        out[k] = self._lidar(geo, qpos, key)
      elif k == "image":
        out[k] = self._camera(geo, qpos)[0]
      elif k == "pose":
        out[k] = jnp.stack([qpos[0], qpos[1], jnp.cos(qpos[2]), jnp.sin(qpos[2])])
      elif k == "goal":
        dx, dy = geo.scene.goal[0] - qpos[0], geo.scene.goal[1] - qpos[1]
        bearing = jnp.arctan2(dy, dx) - qpos[2]
        out[k] = jnp.stack([jnp.hypot(dx, dy), jnp.cos(bearing), jnp.sin(bearing)])
    return out

  def physics(self, geo: MazeGeometry, data, action):
    """One control period in maze `geo`: substeps of MJX, steering every substep to the
    action's (v, omega). Returns (data, touched): touched if the chassis met a wall at any
    substep."""
    v, w = self._actions[action, 0], self._actions[action, 1]
    o = self.options
    unroll = o.ls_unroll or (o.ls_iterations if jax.default_backend() == "gpu" else 1)
    trips = o.iterations if o.solver_loop == "fixed" else None
    chol = o.cholesky == "unrolled"
    solver_loop = (patched_solver(trips, unroll, chol, o.newton_unroll)
                   if o.impl == "jax" and (trips is not None or unroll > 1 or chol)
                   else contextlib.nullcontext())

    def substep(d, _):
      th = d.qpos[2]
      d = d.replace(ctrl=jnp.stack([v * jnp.cos(th), v * jnp.sin(th), w]))
      with solver_loop:
        d = mjx.step(geo.model, d)
      return d, self._wall_distance(geo, d.qpos) < 0.0

    data, touched = jax.lax.scan(substep, data, None, length=self.options.substeps,
                                 unroll=self.options.substep_unroll)
    return data, jnp.any(touched)

  def _start_qpos(self, geo: MazeGeometry, key):
    o = self.options
    k_xy, k_h = jax.random.split(key)
    xy = geo.start + jax.random.uniform(
        k_xy, (2,), minval=-o.start_noise_xy, maxval=o.start_noise_xy)
    heading = geo.start_heading + jax.random.uniform(
        k_h, (), minval=-o.start_noise_heading, maxval=o.start_noise_heading)
    return jnp.stack([xy[0], xy[1], heading]).astype(jnp.float32)

  # ----------------------------------------------------------------- API

  def reset(self, key, maze=0) -> State:
    """A robot at a random start of maze index `maze` (an int, traced or not; 0 in a one-maze
    env)."""
    k_start, k_obs, k_next = jax.random.split(key, 3)
    geo = self.geometry(maze)
    # Only the state (qpos, zero velocity and warm start) is set: the first mjx.step
    # recomputes every derived quantity from it, as after the auto-reset in `step`, and
    # the observations read qpos alone. A forward here would only add tracing and compile.
    data = (self._warp_data if self.options.impl == "warp" else mjx.make_data(geo.model))
    data = data.replace(qpos=self._start_qpos(geo, k_start))
    obs = self.observe(geo, data, k_obs)
    false = jnp.asarray(False)
    info = {"collision": false, "key": k_next, "episode_metrics": zero_metrics(),
            "maze": jnp.asarray(maze, jnp.int32)}
    if self.options.final_obs:
      info["final_obs"] = obs
    return State(data=data, obs=obs, reward=jnp.asarray(0.0, jnp.float32), done=false,
                 truncated=false, metrics=zero_metrics(), info=info)

  def step(self, state: State, action) -> State:
    """Apply `action` (an int in [0, num_actions)) for one control period. When the episode
    ends (goal reached, or max_episode_steps), the returned state is already reset to a new
    random start ('auto-reset by where'); `obs` is then the new start's observation and
    `info['final_obs']` the one the action reached."""
    o = self.options
    key, k_obs, k_reset = jax.random.split(state.info["key"], 3)
    maze = state.info["maze"]
    geo = self.geometry(maze)
    reached_data, touched = self.physics(geo, state.data, action)
    reached = self._goal_distance(geo, reached_data.qpos) < o.goal_reach
    reward = jnp.where(reached, o.goal_reward, jnp.where(touched, o.collision_reward, 0.0))
    steps = state.metrics["episode_length"] + 1
    truncated = (steps >= o.max_episode_steps) & ~reached
    ended = reached | truncated
    metrics = {"episode_length": steps,
               "collisions": state.metrics["collisions"] + touched.astype(jnp.int32),
               "success": reached}
    # The auto-reset only puts the robot back: a new start pose, zero velocity and time.
    # Derived quantities (xpos, contacts, ...) stay those of the reached state until the next
    # mjx.step, which recomputes them from qpos before integrating; a fresh make_data + forward
    # per step cost more than the physics itself.
    data = reached_data.replace(
        qpos=jnp.where(ended, self._start_qpos(geo, k_reset), reached_data.qpos),
        qvel=jnp.where(ended, 0.0, reached_data.qvel),
        qacc_warmstart=jnp.where(ended, 0.0, reached_data.qacc_warmstart),
        time=jnp.where(ended, 0.0, reached_data.time))
    obs = self.observe(geo, data, k_obs)
    info = {"collision": touched, "key": key, "maze": maze}
    if o.final_obs:
      info["final_obs"] = self.observe(geo, reached_data, k_obs)
    new_metrics = jax.tree.map(lambda m, z: jnp.where(ended, z, m), metrics,
                               zero_metrics())
    info["episode_metrics"] = metrics  # this episode up to and including this step
    return State(data=data, obs=obs, reward=reward.astype(jnp.float32), done=reached,
                 truncated=truncated, metrics=new_metrics, info=info)


def make_env(maze="umaze", options: MazeOptions | None = None, **overrides) -> MazeEnv:
  """A Turtlebot3 maze environment.

  Args:
    maze: a name in mazes/ ("umaze", "tmaze", "three_room"), a path to a layout file or a
      loaded MazeLayout; or a list of them, for one env whose robots each live in one maze
      (`reset(key, maze_index)`).
    options: the MazeOptions (a spec's, say); default MazeOptions().
    **overrides: any field of MazeOptions, over `options` (an unknown name is an error).

  Returns:
    MazeEnv with reset(key) -> State, step(state, action) -> State, mj_model, mjx_model,
    lidar_angles and num_actions.
  """
  fields = {f.name for f in dataclasses.fields(MazeOptions)}
  unknown = sorted(set(overrides) - fields)
  if unknown:
    raise TypeError(f"make_env: unknown option {unknown[0]!r}; options: {', '.join(sorted(fields))}")
  for k in ("angular_velocities", "image_size", "obs_keys"):
    if isinstance(overrides.get(k), list):
      overrides[k] = tuple(overrides[k])
  options = (MazeOptions(**overrides) if options is None else
             dataclasses.replace(options, **overrides))
  names = [maze] if isinstance(maze, (str, os.PathLike, MazeLayout)) else list(maze)
  return MazeEnv([m if isinstance(m, MazeLayout) else load_layout(m) for m in names], options)
