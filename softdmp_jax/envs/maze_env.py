"""Turtlebot3 Waffle Pi maze navigation in MuJoCo MJX (the paper's Gazebo task, Section V.C).

`make_env(maze, **options)` returns a `MazeEnv` with pure `reset(key)` and `step(state,
action)`, jit-able and vmappable across thousands of robots. Physics: a planar base (slide x,
slide y, hinge yaw) with velocity actuators, steered every substep to the differential-drive
velocities of the chosen action (v along the heading, omega about z); `substeps` MJX steps in
a `lax.scan` make one control period. Rewards (NOTES.md): +5 on reaching the goal (absorbing),
-0.5 for every control step in which the chassis touched a wall (the episode goes on).
"""
from __future__ import annotations

import dataclasses

import flax.struct
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from softdmp_jax.envs import sensors
from softdmp_jax.envs.layout import (COLORS, GOAL_HEIGHT, GOAL_RADIUS, ROBOT, MazeLayout,
                                     load_layout, scene_mjcf)

OBS_KEYS = ("lidar", "image", "pose", "goal")


@dataclasses.dataclass(frozen=True)
class MazeOptions:
  """Every number of the task, with its default (project choices are marked in docs/envs.md).

  linear_velocity, angular_velocities: the ROBOTIS action table (m/s, rad/s).
  control_period: seconds per action; timestep: physics step (substeps = period / timestep).
  ls_iterations: the constraint solver's line-search cap (MuJoCo's default 50 costs time in
  float32 MJX without changing the trajectories: layout.scene_mjcf).
  n_beams: lidar beams over 360 degrees (LDS-01 has 360); lidar_min/max: range (m);
  lidar_noise: Gaussian sigma (m), 0 for none. image_size: (H, W) or None for no camera;
  hfov: horizontal field of view (rad). goal_reach: centre distance (m) counted as reaching
  the goal. goal_reward, collision_reward. max_episode_steps: truncation (control steps).
  start_noise_xy: half-width (m) of the random start box; start_noise_heading (rad).
  obs_keys: which observations to return, any of OBS_KEYS. final_obs: also return the
  observation an action reached when the episode ended there (info['final_obs']; costs a
  second render).
  """

  linear_velocity: float = 0.15
  angular_velocities: tuple = (1.5, 0.75, 0.0, -0.75, -1.5)
  control_period: float = 0.2
  timestep: float = 0.02
  ls_iterations: int = 20
  n_beams: int = 24
  lidar_min: float = 0.12
  lidar_max: float = 3.5
  lidar_noise: float = 0.0
  image_size: tuple | None = (32, 32)
  hfov: float = 1.0856
  goal_reach: float = 0.35
  goal_reward: float = 5.0
  collision_reward: float = -0.5
  max_episode_steps: int = 1000
  start_noise_xy: float = 0.2
  start_noise_heading: float = 0.3
  obs_keys: tuple = ("lidar", "image")
  final_obs: bool = False

  def __post_init__(self):
    def need(ok, msg):
      if not ok:
        raise ValueError(f"maze env option {msg}")
    need(self.control_period > 0 and self.timestep > 0, "control_period and timestep must be > 0")
    ratio = self.control_period / self.timestep
    need(abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1,
         f"control_period ({self.control_period}) must be a multiple of timestep ({self.timestep})")
    need(isinstance(self.ls_iterations, int) and self.ls_iterations >= 1,
         f"ls_iterations must be a positive integer, got {self.ls_iterations!r}")
    need(1 <= self.n_beams <= 3600, f"n_beams must be in [1, 3600], got {self.n_beams}")
    need(0 <= self.lidar_min < self.lidar_max, "needs 0 <= lidar_min < lidar_max")
    need(self.lidar_noise >= 0, "lidar_noise must be >= 0")
    need(abs(self.linear_velocity) <= ROBOT["max_linear"] + 1e-9,
         f"linear_velocity exceeds the Waffle Pi's {ROBOT['max_linear']} m/s")
    need(len(self.angular_velocities) >= 1 and all(
        abs(w) <= ROBOT["max_angular"] + 1e-9 for w in self.angular_velocities),
         f"angular velocities must lie within the Waffle Pi's {ROBOT['max_angular']} rad/s")
    need(self.image_size is None or (len(self.image_size) == 2 and min(self.image_size) >= 1),
         "image_size must be (H, W) or None")
    need(self.max_episode_steps >= 1, "max_episode_steps must be >= 1")
    unknown = sorted(set(self.obs_keys) - set(OBS_KEYS))
    need(not unknown, f"obs_keys: unknown {unknown}; choose from {list(OBS_KEYS)}")
    need("image" not in self.obs_keys or self.image_size is not None,
         "obs_keys has 'image' but image_size is None")

  @property
  def substeps(self) -> int:
    return int(round(self.control_period / self.timestep))


@flax.struct.dataclass
class State:
  """data: the mjx.Data; obs: dict of observations; reward, done (reached the goal: absorbing),
  truncated (hit max_episode_steps) of the last step; metrics: the current episode so far
  (episode_length, collisions, success; zeros after an auto-reset); info: collision (this
  step touched a wall), key, episode_metrics (the episode the last step belonged to,
  so its final values on the step that ends it), final_obs (if enabled)."""

  data: mjx.Data
  obs: dict
  reward: jax.Array
  done: jax.Array
  truncated: jax.Array
  metrics: dict
  info: dict


def _zero_metrics() -> dict:
  return {"episode_length": jnp.asarray(0, jnp.int32), "collisions": jnp.asarray(0, jnp.int32),
          "success": jnp.asarray(False)}


class MazeEnv:
  """A maze with one robot; see `make_env`."""

  def __init__(self, layout: MazeLayout, options: MazeOptions):
    self.layout = layout
    self.options = options
    self.mj_model = mujoco.MjModel.from_xml_string(scene_mjcf(layout, options.timestep,
                                                                options.ls_iterations))
    # this process's device: in a multi-process run jax.devices()[0] may be another's
    self.mjx_model = mjx.put_model(self.mj_model, device=jax.local_devices()[0])
    self.num_actions = len(options.angular_velocities)
    self.lidar_angles = np.linspace(0.0, 2 * np.pi, options.n_beams, endpoint=False,
                                    dtype=np.float32)
    self.scene = sensors.Scene(walls=jnp.asarray(layout.boxes, jnp.float32),
                               wall_height=layout.wall_height,
                               goal=jnp.asarray(layout.goal, jnp.float32),
                               goal_radius=GOAL_RADIUS, goal_height=GOAL_HEIGHT)
    lidar_site = self.mj_model.site("lidar")
    cam_site = self.mj_model.site("camera")
    self._lidar_offset = jnp.asarray(lidar_site.pos, jnp.float32)
    self._camera_offset = jnp.asarray(cam_site.pos, jnp.float32)
    self._actions = jnp.asarray(
        [[options.linear_velocity, w] for w in options.angular_velocities], jnp.float32)
    if options.image_size is not None:
      h, w = options.image_size
      self._camera_rays = jnp.asarray(sensors.camera_rays(h, w, options.hfov))

  # ----------------------------------------------------------------- pieces

  def _sensor_origin(self, qpos, offset):
    c, s = jnp.cos(qpos[2]), jnp.sin(qpos[2])
    return jnp.stack([qpos[0] + c * offset[0] - s * offset[1],
                      qpos[1] + s * offset[0] + c * offset[1], offset[2]])

  def lidar(self, qpos, key=None):
    """Ranges [n_beams] in [lidar_min, lidar_max]; Gaussian noise if configured."""
    o = self.options
    raw = sensors.lidar_scan(self.scene, self._sensor_origin(qpos, self._lidar_offset), qpos[2],
                             jnp.asarray(self.lidar_angles))
    if o.lidar_noise > 0 and key is not None:
      raw = raw + o.lidar_noise * jax.random.normal(key, raw.shape)
    return jnp.clip(raw, o.lidar_min, o.lidar_max)

  def camera(self, qpos):
    """First-person RGB uint8 [H, W, 3] and depth [H, W]."""
    h, w = self.options.image_size
    return sensors.camera_image(self.scene, self._sensor_origin(qpos, self._camera_offset),
                                qpos[2], self._camera_rays, h, w, COLORS)

  def wall_distance(self, qpos) -> jax.Array:
    """Signed distance from the chassis sphere to the nearest wall (< 0: touching)."""
    b = self.scene.walls
    dx = jnp.maximum(jnp.abs(qpos[0] - b[:, 0]) - b[:, 2], 0.0)
    dy = jnp.maximum(jnp.abs(qpos[1] - b[:, 1]) - b[:, 3], 0.0)
    return jnp.min(jnp.sqrt(dx * dx + dy * dy)) - ROBOT["collision_radius"]

  def goal_distance(self, qpos) -> jax.Array:
    return jnp.hypot(qpos[0] - self.scene.goal[0], qpos[1] - self.scene.goal[1])

  def observe(self, data, key=None) -> dict:
    qpos = data.qpos
    out = {}
    for k in self.options.obs_keys:
      if k == "lidar":
        out[k] = self.lidar(qpos, key)
      elif k == "image":
        out[k] = self.camera(qpos)[0]
      elif k == "pose":
        out[k] = jnp.stack([qpos[0], qpos[1], jnp.cos(qpos[2]), jnp.sin(qpos[2])])
      elif k == "goal":
        dx, dy = self.scene.goal[0] - qpos[0], self.scene.goal[1] - qpos[1]
        bearing = jnp.arctan2(dy, dx) - qpos[2]
        out[k] = jnp.stack([jnp.hypot(dx, dy), jnp.cos(bearing), jnp.sin(bearing)])
    return out

  def physics(self, data, action):
    """One control period: substeps of MJX, steering every substep to the action's
    (v, omega). Returns (data, touched): touched if the chassis met a wall at any substep."""
    v, w = self._actions[action, 0], self._actions[action, 1]

    def substep(d, _):
      th = d.qpos[2]
      d = d.replace(ctrl=jnp.stack([v * jnp.cos(th), v * jnp.sin(th), w]))
      d = mjx.step(self.mjx_model, d)
      return d, self.wall_distance(d.qpos) < 0.0

    data, touched = jax.lax.scan(substep, data, None, length=self.options.substeps)
    return data, jnp.any(touched)

  def _start_qpos(self, key):
    o = self.options
    k_xy, k_h = jax.random.split(key)
    xy = jnp.asarray(self.layout.start) + jax.random.uniform(
        k_xy, (2,), minval=-o.start_noise_xy, maxval=o.start_noise_xy)
    heading = self.layout.start_heading + jax.random.uniform(
        k_h, (), minval=-o.start_noise_heading, maxval=o.start_noise_heading)
    return jnp.stack([xy[0], xy[1], heading]).astype(jnp.float32)

  # ----------------------------------------------------------------- API

  def reset(self, key) -> State:
    k_start, k_obs, k_next = jax.random.split(key, 3)
    data = mjx.make_data(self.mjx_model)
    data = mjx.forward(self.mjx_model, data.replace(qpos=self._start_qpos(k_start)))
    obs = self.observe(data, k_obs)
    false = jnp.asarray(False)
    info = {"collision": false, "key": k_next, "episode_metrics": _zero_metrics()}
    if self.options.final_obs:
      info["final_obs"] = obs
    return State(data=data, obs=obs, reward=jnp.asarray(0.0, jnp.float32), done=false,
                 truncated=false, metrics=_zero_metrics(), info=info)

  def step(self, state: State, action) -> State:
    """Apply `action` (an int in [0, num_actions)) for one control period. When the episode
    ends (goal reached, or max_episode_steps), the returned state is already reset to a new
    random start ('auto-reset by where'); `obs` is then the new start's observation and
    `info['final_obs']` the one the action reached."""
    o = self.options
    key, k_obs, k_reset = jax.random.split(state.info["key"], 3)
    reached_data, touched = self.physics(state.data, action)
    reached = self.goal_distance(reached_data.qpos) < o.goal_reach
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
        qpos=jnp.where(ended, self._start_qpos(k_reset), reached_data.qpos),
        qvel=jnp.where(ended, 0.0, reached_data.qvel),
        qacc_warmstart=jnp.where(ended, 0.0, reached_data.qacc_warmstart),
        time=jnp.where(ended, 0.0, reached_data.time))
    obs = self.observe(data, k_obs)
    info = {"collision": touched, "key": key}
    if o.final_obs:
      info["final_obs"] = self.observe(reached_data, k_obs)
    new_metrics = jax.tree.map(lambda m, z: jnp.where(ended, z, m), metrics,
                               _zero_metrics())
    info["episode_metrics"] = metrics  # this episode up to and including this step
    return State(data=data, obs=obs, reward=reward.astype(jnp.float32), done=reached,
                 truncated=truncated, metrics=new_metrics, info=info)


def make_env(maze: str = "umaze", **options) -> MazeEnv:
  """A Turtlebot3 maze environment.

  Args:
    maze: a name in mazes/ ("umaze", "tmaze", "three_room") or a path to a layout file.
    **options: any field of MazeOptions (an unknown name is an error).

  Returns:
    MazeEnv with reset(key) -> State, step(state, action) -> State, mj_model, mjx_model,
    lidar_angles and num_actions.
  """
  fields = {f.name for f in dataclasses.fields(MazeOptions)}
  unknown = sorted(set(options) - fields)
  if unknown:
    raise TypeError(f"make_env: unknown option {unknown[0]!r}; options: {', '.join(sorted(fields))}")
  for k in ("angular_velocities", "image_size", "obs_keys"):
    if isinstance(options.get(k), list):
      options[k] = tuple(options[k])
  return MazeEnv(load_layout(maze), MazeOptions(**options))
