"""Ray-cast sensors for the maze scenes: a 2-D lidar and a pinhole RGB camera.

The scene is known in closed form (axis-aligned wall boxes from the floor up, a floor plane,
one vertical goal cylinder), so rays are intersected analytically: a slab test per box and a
quadratic per cylinder, vectorised over rays x objects. This sees the goal cylinder, which
`mjx.ray` does not, and is validated against MuJoCo's C `mj_ray` in tests/test_maze_env.py.
"""
from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

_BIG = 1e9


@flax.struct.dataclass
class Scene:
  """walls: [B, 4] (cx, cy, hx, hy); wall_height; goal: (x, y); goal_radius, goal_height."""

  walls: jax.Array
  wall_height: float
  goal: jax.Array
  goal_radius: float
  goal_height: float


def _slab(o, d, lo, hi):
  """Entry and exit parameters of rays o + t d through the boxes [lo, hi] (last axis xyz or
  xy), broadcasting rays against boxes. Axis-parallel rays get +-_BIG."""
  safe = jnp.where(jnp.abs(d) < 1e-12, 1e-12, d)
  t0, t1 = (lo - o) / safe, (hi - o) / safe
  inside = (o >= lo) & (o <= hi)
  parallel = jnp.abs(d) < 1e-12
  near = jnp.where(parallel, jnp.where(inside, -_BIG, _BIG), jnp.minimum(t0, t1))
  far = jnp.where(parallel, jnp.where(inside, _BIG, -_BIG), jnp.maximum(t0, t1))
  return jnp.max(near, axis=-1), jnp.min(far, axis=-1)


def _first_hit(t_in, t_out):
  """Distance to the first surface along the ray (inf if none): the entry point, or the exit
  point if the origin is inside (as mj_ray reports)."""
  hit = (t_in <= t_out) & (t_out >= 0)
  return jnp.where(hit, jnp.where(t_in >= 0, t_in, t_out), jnp.inf)


def _cylinder(o, d, centre, radius, z_lo, z_hi):
  """Distance along rays to the side of a vertical cylinder (inf if missed)."""
  ox, oy = o[..., 0] - centre[0], o[..., 1] - centre[1]
  a = d[..., 0] ** 2 + d[..., 1] ** 2
  b = ox * d[..., 0] + oy * d[..., 1]
  c = ox ** 2 + oy ** 2 - radius ** 2
  disc = b * b - a * c
  a_safe = jnp.where(a < 1e-12, 1.0, a)
  sq = jnp.sqrt(jnp.maximum(disc, 0.0))
  t_near, t_far = (-b - sq) / a_safe, (-b + sq) / a_safe
  t = jnp.where(t_near >= 0, t_near, t_far)
  z = o[..., 2] + t * d[..., 2]
  ok = (disc >= 0) & (a >= 1e-12) & (t >= 0) & (z >= z_lo) & (z <= z_hi)
  return jnp.where(ok, t, jnp.inf)


def ray_distances(scene: Scene, origin: jax.Array, dirs: jax.Array):
  """Distances along rays to each kind of surface.

  origin: [3]; dirs: [R, 3] (unit). Returns (t_walls [R], t_floor [R], t_goal [R]), each inf
  where missed.
  """
  w = scene.walls
  lo = jnp.stack([w[:, 0] - w[:, 2], w[:, 1] - w[:, 3], jnp.zeros_like(w[:, 0])], -1)
  hi = jnp.stack([w[:, 0] + w[:, 2], w[:, 1] + w[:, 3],
                  jnp.full_like(w[:, 0], scene.wall_height)], -1)
  t_in, t_out = _slab(origin[None, None, :], dirs[:, None, :], lo[None], hi[None])
  t_walls = jnp.min(_first_hit(t_in, t_out), axis=-1)
  dz = dirs[:, 2]
  t_floor = jnp.where(dz < -1e-12, -origin[2] / jnp.where(dz < -1e-12, dz, -1.0), jnp.inf)
  t_goal = _cylinder(origin[None, :], dirs, scene.goal, scene.goal_radius, 0.0,
                     scene.goal_height)
  return t_walls, t_floor, t_goal


def lidar_directions(angles: jax.Array, heading) -> jax.Array:
  """Unit horizontal beam directions [N, 3] for beam angles (robot frame) and a heading."""
  a = angles + heading
  return jnp.stack([jnp.cos(a), jnp.sin(a), jnp.zeros_like(a)], -1)


def lidar_scan(scene: Scene, origin: jax.Array, heading, angles: jax.Array) -> jax.Array:
  """Raw distances of horizontal beams to walls and goal post (inf where nothing is hit)."""
  t_walls, _, t_goal = ray_distances(scene, origin, lidar_directions(angles, heading))
  return jnp.minimum(t_walls, t_goal)


def camera_rays(height: int, width: int, hfov: float) -> np.ndarray:
  """Pinhole ray directions in the camera frame (x forward, y left, z up), [H*W, 3] unit,
  row-major from the top-left pixel."""
  f = (width / 2) / np.tan(hfov / 2)
  u = (np.arange(width) + 0.5 - width / 2) / f   # to the right
  v = (np.arange(height) + 0.5 - height / 2) / f  # downwards
  vv, uu = np.meshgrid(v, u, indexing="ij")
  d = np.stack([np.ones_like(uu), -uu, -vv], -1).reshape(-1, 3)
  return (d / np.linalg.norm(d, axis=-1, keepdims=True)).astype(np.float32)


def camera_image(scene: Scene, origin: jax.Array, heading, rays_cam: jax.Array,
                 height: int, width: int, colors: dict, max_depth: float = 8.0):
  """RGB uint8 [H, W, 3] and depth [H, W] by casting one ray per pixel.

  Colour is the hit surface's material colour, darkened with distance; pixels that hit
  nothing within `max_depth` show the sky colour.
  """
  c, s = jnp.cos(heading), jnp.sin(heading)
  rot = jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
  dirs = rays_cam @ rot.T
  t_walls, t_floor, t_goal = ray_distances(scene, origin, dirs)
  t = jnp.stack([t_walls, t_floor, t_goal], -1)
  which = jnp.argmin(t, axis=-1)
  depth = jnp.min(t, axis=-1)
  palette = jnp.asarray([colors["wall"], colors["floor"], colors["goal"]], jnp.float32)
  rgb = palette[which] * jnp.clip(1.15 - 0.12 * depth, 0.35, 1.0)[:, None]
  rgb = jnp.where((depth < max_depth)[:, None], rgb, jnp.asarray(colors["sky"], jnp.float32))
  img = jnp.round(jnp.clip(rgb, 0.0, 1.0) * 255).astype(jnp.uint8)
  return img.reshape(height, width, 3), depth.reshape(height, width)
