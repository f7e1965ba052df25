"""Maze layouts as text (mazes/*.txt) and their MJCF scene with a Turtlebot3 Waffle Pi.

A layout file has `key = value` header lines, then an ASCII grid: '#' wall, '.' free, 'S' start,
'G' goal, ' ' outside the maze; ';' starts a comment line. Cell centres are `cell` metres apart
(column c is x = c cell, row r is y = (rows - 1 - r) cell, so the drawing is a top view with +y
up). Walls run between the centres of adjacent '#' cells and are `wall` metres thick; runs of
'#' are merged into as few boxes as possible (horizontal runs first, then the vertical rest).
"""
from __future__ import annotations

import dataclasses
import math
import os
import pathlib

import numpy as np

MAZE_DIR = pathlib.Path(__file__).resolve().parents[2] / "mazes"
ROBOT_MAZES = ("umaze", "tmaze", "three_room")

HEADER_KEYS = {"cell": float, "wall": float, "wall_height": float, "start_heading_deg": float}

# Turtlebot3 Waffle Pi (ROBOTIS e-Manual specifications and Gazebo model; docs/sources.md).
ROBOT = dict(
    length=0.281, width=0.306, height=0.141, mass=1.8, ground_clearance=0.010,
    collision_radius=0.153,  # a sphere over the half-width; MJX collides spheres with boxes
    lidar_pos=(-0.064, 0.0, 0.121), camera_pos=(0.076, 0.0, 0.093),
    max_linear=0.26, max_angular=1.82)
GOAL_RADIUS = 0.1    # the red goal post (a cylinder)
# Chassis-wall sliding friction (MuJoCo takes the larger of the two geoms'). With rubber-like
# 1.0 a robot pressed against a wall cannot slide or even turn away (a random walk spent 96% of
# its steps in contact); a bumper that slides (0.05) spends 61% and explores the maze.
WALL_FRICTION = 0.05
GOAL_HEIGHT = 0.5

COLORS = {"floor": (0.78, 0.78, 0.74), "wall": (0.55, 0.60, 0.72), "goal": (0.85, 0.10, 0.10),
          "robot": (0.15, 0.15, 0.15), "sky": (0.93, 0.95, 1.0)}


class LayoutError(ValueError):
  """A malformed maze file; the message names the file and line."""


@dataclasses.dataclass(frozen=True)
class MazeLayout:
  name: str
  grid: tuple[str, ...]
  cell: float
  wall: float
  wall_height: float
  start: tuple[float, float]
  start_heading: float
  goal: tuple[float, float]
  boxes: np.ndarray  # [B, 4]: centre x, centre y, half-size x, half-size y (axis-aligned walls)

  @property
  def extent(self) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) of the walls."""
    b = self.boxes
    return (float((b[:, 0] - b[:, 2]).min()), float((b[:, 0] + b[:, 2]).max()),
            float((b[:, 1] - b[:, 3]).min()), float((b[:, 1] + b[:, 3]).max()))


def _find(name_or_path) -> tuple[str, str]:
  p = pathlib.Path(name_or_path)
  for cand in (p, MAZE_DIR / p, MAZE_DIR / f"{p}.txt"):
    if cand.is_file():
      return cand.stem, cand.read_text()
  raise FileNotFoundError(f"no maze {str(name_or_path)!r}; shipped robot mazes: {list(ROBOT_MAZES)}")


def load_layout(name_or_path: str | os.PathLike) -> MazeLayout:
  """Parse a maze file (a path, or a name in mazes/) into a MazeLayout."""
  name, text = _find(name_or_path)
  header, grid, lines = {}, [], []
  for lineno, raw in enumerate(text.splitlines(), 1):
    line = raw.rstrip()
    if not line.strip() or line.lstrip().startswith(";"):
      continue
    if "=" in line and not grid:
      key, _, value = (s.strip() for s in line.partition("="))
      if key not in HEADER_KEYS:
        raise LayoutError(f"{name}: line {lineno}: unknown header key {key!r} (known: "
                          f"{', '.join(HEADER_KEYS)})")
      try:
        header[key] = HEADER_KEYS[key](value)
      except ValueError:
        raise LayoutError(f"{name}: line {lineno}: {key} needs a number, got {value!r}") from None
      continue
    bad = sorted(set(line) - set("#.SG "))
    if bad:
      raise LayoutError(f"{name}: line {lineno}: unknown cell characters {bad}; use '#' wall, "
                        f"'.' free, 'S' start, 'G' goal, ' ' outside")
    grid.append(line)
    lines.append(lineno)
  missing = sorted(set(HEADER_KEYS) - set(header) - {"start_heading_deg"})
  if missing:
    hint = "" if header else (" (a plain grid world file? grid_maze reads those: mdp.kind = "
                              "\"grid\")")  # no header at all: a tabular grid, not a layout
    raise LayoutError(f"{name}: missing header line {missing[0]} = ...{hint}")
  if not grid:
    raise LayoutError(f"{name}: no grid")
  for key in ("cell", "wall", "wall_height"):
    if not header[key] > 0:
      raise LayoutError(f"{name}: {key} must be > 0")
  width = max(len(r) for r in grid)
  grid = [r.ljust(width) for r in grid]
  found = {}
  for ch in "SG":
    at = [(r, c) for r, row in enumerate(grid) for c, x in enumerate(row) if x == ch]
    if len(at) != 1:
      raise LayoutError(f"{name}: needs exactly one {ch!r} cell, found {len(at)}")
    found[ch] = at[0]
  n_rows, cell = len(grid), header["cell"]
  to_xy = lambda r, c: (c * cell, (n_rows - 1 - r) * cell)
  boxes = merge_walls(grid, cell, header["wall"])
  if len(boxes) == 0:
    raise LayoutError(f"{name}: no walls")
  return MazeLayout(name=name, grid=tuple(grid), cell=cell, wall=header["wall"],
                    wall_height=header["wall_height"], start=to_xy(*found["S"]),
                    start_heading=math.radians(header.get("start_heading_deg", 0.0)),
                    goal=to_xy(*found["G"]), boxes=boxes)


def merge_walls(grid, cell: float, wall: float) -> np.ndarray:
  """Axis-aligned wall boxes [B, 4] (cx, cy, hx, hy) covering every '#' cell.

  Horizontal runs of two or more cells become one box each; the cells left over form vertical
  runs. A run's box ends at the centre of a neighbouring wall cell it meets (closing corners)
  and otherwise overhangs its last centre by half the wall thickness.
  """
  n_rows, n_cols = len(grid), len(grid[0])
  is_wall = np.array([[ch == "#" for ch in row] for row in grid])
  covered = np.zeros_like(is_wall)
  boxes = []
  y_of = lambda r: (n_rows - 1 - r) * cell

  for r in range(n_rows):
    c = 0
    while c < n_cols:
      if is_wall[r, c]:
        c1 = c
        while c1 + 1 < n_cols and is_wall[r, c1 + 1]:
          c1 += 1
        if c1 > c:
          covered[r, c:c1 + 1] = True
          x0, x1 = c * cell - wall / 2, c1 * cell + wall / 2
          boxes.append(((x0 + x1) / 2, y_of(r), (x1 - x0) / 2, wall / 2))
        c = c1 + 1
      else:
        c += 1
  for c in range(n_cols):
    r = 0
    while r < n_rows:
      if is_wall[r, c] and not covered[r, c]:
        r1 = r
        while r1 + 1 < n_rows and is_wall[r1 + 1, c] and not covered[r1 + 1, c]:
          r1 += 1
        covered[r:r1 + 1, c] = True
        top = r - 1 if r > 0 and is_wall[r - 1, c] else None      # meets a wall above
        bottom = r1 + 1 if r1 + 1 < n_rows and is_wall[r1 + 1, c] else None
        y_hi = y_of(top) if top is not None else y_of(r) + wall / 2
        y_lo = y_of(bottom) if bottom is not None else y_of(r1) - wall / 2
        boxes.append((c * cell, (y_hi + y_lo) / 2, wall / 2, (y_hi - y_lo) / 2))
        r = r1 + 1
      else:
        r += 1
  return np.asarray(boxes, np.float64).reshape(-1, 4)


def free_centres(layout: MazeLayout, clearance: float, resolution: float = 0.025):
  """The grid of chassis-centre positions (xs, ys, free[x, y]) over the maze's extent, free
  where the centre keeps more than `clearance` from every wall."""
  x0, x1, y0, y1 = layout.extent
  xs, ys = np.arange(x0, x1, resolution), np.arange(y0, y1, resolution)
  gx, gy = np.meshgrid(xs, ys, indexing="ij")
  b = layout.boxes
  dx = np.maximum(np.abs(gx[..., None] - b[:, 0]) - b[:, 2], 0)
  dy = np.maximum(np.abs(gy[..., None] - b[:, 1]) - b[:, 3], 0)
  return xs, ys, np.hypot(dx, dy).min(-1) > clearance


def _nearest(xs, ys, point) -> tuple[int, int]:
  return int(np.argmin(np.abs(xs - point[0]))), int(np.argmin(np.abs(ys - point[1])))


def shortest_path(layout: MazeLayout, clearance: float, goal_reach: float,
                  resolution: float = 0.025) -> float:
  """Length (m) of the shortest path of the chassis centre from the start to within goal_reach
  of the goal, keeping `clearance` from every wall (Dijkstra on a grid of `resolution` m,
  8-connected): a lower bound for any driven path, turns not counted; inf if there is none."""
  import heapq

  xs, ys, free = free_centres(layout, clearance, resolution)
  gx, gy = np.meshgrid(xs, ys, indexing="ij")
  goal = np.hypot(gx - layout.goal[0], gy - layout.goal[1]) < goal_reach
  start = _nearest(xs, ys, layout.start)
  dist = np.full(free.shape, np.inf)
  dist[start] = 0.0
  heap = [(0.0, start)]
  moves = [(i, j, resolution * np.hypot(i, j)) for i in (-1, 0, 1) for j in (-1, 0, 1) if i or j]
  while heap:
    d, (i, j) = heapq.heappop(heap)
    if goal[i, j]:
      return float(d)
    if d > dist[i, j]:
      continue
    for di, dj, c in moves:
      a, bb = i + di, j + dj
      if 0 <= a < free.shape[0] and 0 <= bb < free.shape[1] and free[a, bb] and d + c < dist[a, bb]:
        dist[a, bb] = d + c
        heapq.heappush(heap, (d + c, (a, bb)))
  return math.inf


def check_reachable(layout: MazeLayout, goal_reach: float,
                    clearance: float = ROBOT["collision_radius"], resolution: float = 0.025):
  """Raise LayoutError unless the chassis centre can drive from the start to within goal_reach
  of the goal keeping `clearance` (the chassis radius) off every wall: a flood fill of the
  free centres (`free_centres`, 8-connected). A start inside a wall fails too."""
  xs, ys, free = free_centres(layout, clearance, resolution)
  gx, gy = np.meshgrid(xs, ys, indexing="ij")
  goal = np.hypot(gx - layout.goal[0], gy - layout.goal[1]) < goal_reach
  reached = np.zeros_like(free)
  reached[_nearest(xs, ys, layout.start)] = True
  reached &= free
  while reached.any() and not (reached & goal).any():
    grown = reached.copy()
    grown[1:] |= reached[:-1]
    grown[:-1] |= reached[1:]
    grown[:, 1:] |= grown[:, :-1].copy()
    grown[:, :-1] |= grown[:, 1:].copy()
    grown &= free
    if (grown == reached).all():
      break
    reached = grown
  if not (reached & goal).any():
    raise LayoutError(
        f"{layout.name}: the goal at ({layout.goal[0]:g}, {layout.goal[1]:g}) cannot be reached "
        f"from the start at ({layout.start[0]:g}, {layout.start[1]:g}): no path keeps the "
        f"chassis ({clearance:g} m radius) off the walls to within goal_reach = {goal_reach:g} m")


_SOLVER_NAMES = {"newton": "Newton", "cg": "CG"}  # MJCF's <option solver=...>


def scene_mjcf(layout: MazeLayout, timestep: float | None = None,
               ls_iterations: int | None = None, n_walls: int | None = None,
               model_name: str | None = None, *, iterations: int | None = None,
               tolerance: float | None = None, max_contacts: int = 0,
               solver: str = "newton", contact_timeconst: float = 0.0) -> str:
  """MJCF of the maze (floor, merged walls, red goal post) and the robot.

  The robot is a planar base (slide x, slide y, hinge yaw) driven by velocity actuators; its
  collision geometry is one sphere, which collides with the wall boxes only (the floor and
  the goal post do not collide, so the base glides and the goal can be reached), with low
  sliding friction against them (WALL_FRICTION).

  timestep, iterations, ls_iterations, tolerance: the physics step and solver; None leaves
  MuJoCo's own default. The project's values live in `maze_env.MazeOptions`, which passes
  them all. ls_iterations caps the constraint solver's line search (MuJoCo's default is 50).
  In float32 MJX the line search can run to the cap without meeting its tolerance, and
  under `vmap` every robot waits for the slowest. At 20, MJX's trajectories equal those at 50 to float32
  rounding (3e-6 over 320 wall-pressing steps; tests/test_maze_env.py); at 10 they drift to
  twice the distance from MuJoCo's float64 C engine (5.6e-3 rad against 2.9e-3). The C
  engine converges within 10 either way.

  iterations and tolerance are the Newton solver's (MuJoCo's defaults 100 and 1e-8); MJX's
  solver loop runs until every robot of a vmapped batch meets the tolerance, so a float32
  batch can run to the cap. max_contacts > 0 keeps only the that many deepest chassis-wall
  contacts (MJX's `max_contact_points`; exact while the chassis touches at most that many
  walls at once), so the solver sees max_contacts contacts instead of one per wall. solver
  names MuJoCo's constraint solver: newton (its default) or cg.

  contact_timeconst > 0 gives every contact that time constant (solref, damping ratio 1) and
  turns MuJoCo's refsafe off, which would otherwise raise it to two timesteps: a coarser
  timestep then keeps the walls as stiff as the default's 0.02 s step makes them (MuJoCo's
  solref 0.02 raised to 0.04 s). 0 leaves MuJoCo's solref and refsafe.

  n_walls pads the walls to that many boxes with small ones 100 m outside the maze, which the
  robot never reaches, so that the scenes of several mazes have one model structure and one
  MJX program steps them all (`maze_env.MazeEnv` with several layouts); model_name then
  gives them one name too (MuJoCo's name tables are part of the structure).
  """
  r = ROBOT
  x0, x1, y0, y1 = layout.extent
  cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
  size = max(x1 - x0, y1 - y0) / 2 + 1.0
  boxes = [tuple(b) for b in layout.boxes]
  if n_walls is not None:
    if n_walls < len(boxes):
      raise ValueError(f"{layout.name} has {len(boxes)} walls, more than n_walls={n_walls}")
    boxes += [(x1 + 100.0 + 2.0 * i, y1 + 100.0, 0.1, 0.1) for i in range(n_walls - len(boxes))]
  walls = "\n".join(
      f'    <geom name="wall{i}" type="box" pos="{b[0]:.6g} {b[1]:.6g} {layout.wall_height / 2:.6g}" '
      f'size="{b[2]:.6g} {b[3]:.6g} {layout.wall_height / 2:.6g}" material="wall" '
      f'contype="1" conaffinity="2" friction="{WALL_FRICTION} 0.005 0.0001" group="1"/>'
      for i, b in enumerate(boxes))
  zc = r["ground_clearance"] + r["height"] / 2
  inertia_z = r["mass"] * (r["length"] ** 2 + r["width"] ** 2) / 12
  rgba = lambda k: " ".join(f"{v:.3g}" for v in COLORS[k]) + " 1"
  lx, ly, lz = r["lidar_pos"]
  camx, camy, camz = r["camera_pos"]
  custom = (f'\n  <custom><numeric name="max_contact_points" data="{max_contacts}"/></custom>'
            if max_contacts > 0 else "")
  if solver not in _SOLVER_NAMES:
    raise ValueError(f"solver must be one of {sorted(_SOLVER_NAMES)}, got {solver!r}")
  solver = f' solver="{_SOLVER_NAMES[solver]}"' + "".join(f' {k}="{v:g}"' for k, v in (
      ("timestep", timestep), ("iterations", iterations), ("ls_iterations", ls_iterations),
      ("tolerance", tolerance)) if v is not None)
  if contact_timeconst < 0:
    raise ValueError(f"contact_timeconst must be >= 0, got {contact_timeconst}")
  option = f'<option integrator="implicitfast"{solver}/>'
  if contact_timeconst > 0:
    option = (f'<option integrator="implicitfast"{solver}><flag refsafe="disable"/></option>\n'
              f'  <default><geom solref="{contact_timeconst:g} 1"/></default>')
  return f"""<mujoco model="{model_name or 'turtlebot3_' + layout.name}">
  <compiler angle="radian"/>
  {option}{custom}
  <asset>
    <material name="floor" rgba="{rgba('floor')}"/>
    <material name="wall" rgba="{rgba('wall')}"/>
    <material name="goal" rgba="{rgba('goal')}"/>
    <material name="robot" rgba="{rgba('robot')}"/>
  </asset>
  <worldbody>
    <light pos="{cx} {cy} 4" dir="0 0 -1"/>
    <geom name="floor" type="plane" pos="{cx} {cy} 0" size="{size} {size} 0.1" material="floor" contype="0" conaffinity="0" group="0"/>
{walls}
    <geom name="goal" type="cylinder" pos="{layout.goal[0]} {layout.goal[1]} {GOAL_HEIGHT / 2}" size="{GOAL_RADIUS} {GOAL_HEIGHT / 2}" material="goal" contype="0" conaffinity="0" group="2"/>
    <body name="base" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0"/>
      <joint name="yaw" type="hinge" axis="0 0 1" damping="0"/>
      <inertial pos="0 0 {zc:.4g}" mass="{r['mass']}" diaginertia="{inertia_z:.4g} {inertia_z:.4g} {inertia_z:.4g}"/>
      <geom name="chassis" type="sphere" pos="0 0 {zc:.4g}" size="{r['collision_radius']}" material="robot" contype="2" conaffinity="1" friction="{WALL_FRICTION} 0.005 0.0001" group="3"/>
      <site name="lidar" pos="{lx} {ly} {lz + r['ground_clearance']:.4g}" size="0.02"/>
      <site name="camera" pos="{camx} {camy} {camz + r['ground_clearance']:.4g}" size="0.01"/>
    </body>
  </worldbody>
  <actuator>
    <velocity name="vx" joint="x" kv="60" ctrlrange="-1 1"/>
    <velocity name="vy" joint="y" kv="60" ctrlrange="-1 1"/>
    <velocity name="wz" joint="yaw" kv="1.5" ctrlrange="-3 3"/>
  </actuator>
</mujoco>
"""
