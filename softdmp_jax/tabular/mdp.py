"""Tabular MDPs: the 9x9 U-maze grid world (paper Figs 1-3) and the 1x21 chain (Fig 5).

Layouts come from ASCII files in `mazes/` (see `grid_maze`); every number that the paper leaves
open is a project choice, kept configurable here (docs/sources.md lists the facts taken from
the paper's predecessors, docs/tabular.md the choices).
"""
from __future__ import annotations

import os
import pathlib
from typing import Optional

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

MAZE_DIR = pathlib.Path(__file__).resolve().parents[2] / "mazes"

# (d_row, d_col) for the grid actions; row 0 is the top of the drawing.
GRID_ACTIONS = ("up", "down", "left", "right", "stop")
_GRID_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1), (0, 0))
CHAIN_ACTIONS = ("left", "right", "stop")


class MazeFormatError(ValueError):
  """A maze file that cannot be read; the message names the file and line."""


@flax.struct.dataclass
class TabularMDP:
  """A finite MDP as arrays, a pytree so batches of same-shape MDPs vmap.

  Attributes:
    transitions: P(s' | s, a), [S, A, S].
    rewards: R(s, a, s'), [S, A, S].
    absorbing: [S] bool; absorbing states have V = 0 and end episodes.
    start: int32 scalar, the start state.
    next_state: [S, A] int32 when the dynamics are deterministic (then `transitions` is its
      one-hot), else None. QVI and the samplers use it to gather instead of a dense matmul.
      It is derived state: `TabularMDP.from_arrays` derives it, and building an MDP whose
      concrete `next_state` disagrees with its `transitions` (say `mdp.replace(transitions=P)`
      on a grid) is an error, not a silently stale gather.
    name, layout, cells, action_names: static metadata for plots. `layout` is the grid as a
      tuple of strings, `cells[s]` the (row, col) of state s.
  """

  transitions: jax.Array
  rewards: jax.Array
  absorbing: jax.Array
  start: jax.Array
  next_state: Optional[jax.Array] = None
  name: str = flax.struct.field(pytree_node=False, default="mdp")
  layout: tuple = flax.struct.field(pytree_node=False, default=())
  cells: tuple = flax.struct.field(pytree_node=False, default=())
  action_names: tuple = flax.struct.field(pytree_node=False, default=())

  def __post_init__(self):
    _check_next_state(self.transitions, self.next_state)

  @classmethod
  def from_arrays(cls, transitions, rewards, absorbing, start, **meta) -> "TabularMDP":
    """An MDP from its arrays, with `next_state` derived: set when every P(.|s, a) is one-hot
    (deterministic dynamics), else None. meta: name, layout, cells, action_names."""
    p = np.asarray(transitions)
    one_hot = np.all((p == 0) | (p == 1)) and np.all(p.sum(-1) == 1)
    next_state = jnp.asarray(p.argmax(-1), jnp.int32) if one_hot else None
    return cls(transitions=jnp.asarray(transitions), rewards=jnp.asarray(rewards),
               absorbing=jnp.asarray(absorbing), start=jnp.asarray(start, jnp.int32),
               next_state=next_state, **meta)

  @property
  def num_states(self) -> int:
    return self.transitions.shape[-3]

  @property
  def num_actions(self) -> int:
    return self.transitions.shape[-2]

  def expected_reward(self) -> jax.Array:
    """r(s, a) = sum_s' P(s'|s, a) R(s, a, s'), [S, A]."""
    return jnp.sum(self.transitions * self.rewards, axis=-1)


def _concrete(x) -> bool:
  return isinstance(x, np.ndarray) or (isinstance(x, jax.Array)
                                       and not isinstance(x, jax.core.Tracer))


def _check_next_state(transitions, next_state):
  """Raise if a concrete next_state is not the argmax of one-hot transitions. Traced or
  placeholder leaves (inside jit or vmap, tree maps) are not checked: they come from an MDP
  that was checked when it was built."""
  if next_state is None or not (_concrete(transitions) and _concrete(next_state)):
    return
  p, ns = np.asarray(transitions), np.asarray(next_state)
  if p.ndim < 3 or ns.shape != p.shape[:-1]:
    raise ValueError(f"TabularMDP: next_state has shape {ns.shape}, transitions {p.shape}; "
                     "next_state must be [..., S, A] for transitions [..., S, A, S]")
  inside = (ns >= 0) & (ns < p.shape[-1])
  hit = np.take_along_axis(p, np.clip(ns, 0, p.shape[-1] - 1)[..., None], -1)[..., 0]
  bad = ~inside | (hit != 1)
  if bad.any():
    where = tuple(int(i) for i in np.argwhere(bad)[0])
    raise ValueError(
        f"TabularMDP: next_state disagrees with transitions at (state, action) {where[-2:]}: "
        f"P(next_state | s, a) = {float(hit[where]) if inside[where] else 'out of range'}, "
        "not 1. next_state is derived from transitions: after changing them, build the MDP "
        "with TabularMDP.from_arrays(...) or pass next_state=None (general dynamics)")


def _deterministic(next_state: np.ndarray, reward: np.ndarray, absorbing: np.ndarray,
                   start: int, **meta) -> TabularMDP:
  s, a = next_state.shape
  p = np.zeros((s, a, s), np.float32)
  r = np.zeros((s, a, s), np.float32)
  rows, cols = np.meshgrid(np.arange(s), np.arange(a), indexing="ij")
  p[rows, cols, next_state] = 1.0
  r[rows, cols, next_state] = reward
  return TabularMDP(
      transitions=jnp.asarray(p), rewards=jnp.asarray(r), absorbing=jnp.asarray(absorbing),
      start=jnp.asarray(start, jnp.int32), next_state=jnp.asarray(next_state, jnp.int32), **meta)


def read_grid(path_or_text: str | os.PathLike) -> tuple[str, list[str]]:
  """Read an ASCII grid from a path, a name in `mazes/`, or the text itself.

  Returns (name, rows). Lines starting with ';' are comments; blank lines are skipped.
  """
  text, name = None, "grid"
  candidate = pathlib.Path(path_or_text)
  if "\n" not in str(path_or_text):
    for p in (candidate, MAZE_DIR / candidate, MAZE_DIR / f"{candidate}.txt"):
      if p.is_file():
        text, name = p.read_text(), p.stem
        break
    else:
      known = sorted(p.stem for p in MAZE_DIR.glob("gridworld_*.txt"))
      raise FileNotFoundError(f"no grid maze {str(path_or_text)!r}; shipped grids: {known}")
  else:
    text = str(path_or_text)
  rows = []
  for lineno, line in enumerate(text.splitlines(), 1):
    stripped = line.strip()
    if not stripped or stripped.startswith(";"):
      continue
    rows.append((lineno, stripped))
  if not rows:
    raise MazeFormatError(f"{name}: the grid is empty")
  width = len(rows[0][1])
  for lineno, row in rows:
    if "=" in row:
      raise MazeFormatError(
          f"{name}: line {lineno} is a header line ({row!r}): this is a robot maze's layout; "
          f"its cell grid as a grid world is layout_grid_maze (mdp.kind = \"layout\")")
    if len(row) != width:
      raise MazeFormatError(
          f"{name}: line {lineno} has {len(row)} cells, expected {width} (the grid must be "
          f"rectangular): {row!r}")
    bad = sorted(set(row) - set("#.SG"))
    if bad:
      raise MazeFormatError(
          f"{name}: line {lineno} has unknown cell characters {bad}; use '#' wall, '.' free, "
          f"'S' start, 'G' goal: {row!r}")
  grid = [row for _, row in rows]
  for ch in "SG":
    count = sum(row.count(ch) for row in grid)
    if count != 1:
      raise MazeFormatError(f"{name}: needs exactly one {ch!r} cell, found {count}")
  return name, grid


def grid_maze(path_or_text: str | os.PathLike = "gridworld_umaze_9x9", bump_reward: float = -0.1,
              goal_reward: float = 0.0) -> TabularMDP:
  """A deterministic grid world from an ASCII layout ([softDMP] Section V.A, Figs 1-3).

  Moves up/down/left/right/stop. Moving into a wall cell or off the grid is a bump: the agent
  stays and gets `bump_reward`. Entering the goal gives `goal_reward`; the goal is absorbing.
  Every other step gives 0. States are the non-wall cells in reading order.

  Args:
    path_or_text: a file path, the name of a file in `mazes/`, or the grid text itself.
    bump_reward: reward for a bump (the paper's -0.1).
    goal_reward: reward for entering the goal (the paper's 0).

  Returns:
    a TabularMDP with `next_state` set.
  """
  name, grid = read_grid(path_or_text)
  n_rows, n_cols = len(grid), len(grid[0])
  cells = [(r, c) for r in range(n_rows) for c in range(n_cols) if grid[r][c] != "#"]
  index = {cell: i for i, cell in enumerate(cells)}
  n_s, n_a = len(cells), len(GRID_ACTIONS)
  next_state = np.zeros((n_s, n_a), np.int64)
  reward = np.zeros((n_s, n_a), np.float32)
  absorbing = np.zeros(n_s, bool)
  for s, (r, c) in enumerate(cells):
    if grid[r][c] == "G":
      absorbing[s] = True
      next_state[s] = s
      continue
    for a, (dr, dc) in enumerate(_GRID_MOVES):
      target = (r + dr, c + dc)
      if a == GRID_ACTIONS.index("stop"):
        next_state[s, a] = s
      elif target in index:
        next_state[s, a] = index[target]
        if grid[target[0]][target[1]] == "G":
          reward[s, a] = goal_reward
      else:
        next_state[s, a] = s
        reward[s, a] = bump_reward
  start = next(i for i, (r, c) in enumerate(cells) if grid[r][c] == "S")
  return _deterministic(next_state, reward, absorbing, start, name=name, layout=tuple(grid),
                        cells=tuple(cells), action_names=GRID_ACTIONS)


def layout_grid_maze(name_or_path: str | os.PathLike, bump_reward: float = -0.1,
                     goal_reward: float = 0.0) -> TabularMDP:
  """The grid world of a robot maze's own cell grid (mazes/umaze.txt, tmaze.txt,
  three_room.txt; envs.layout): one state per free cell `cell` metres across, the cells
  outside the maze (' ') counted as wall. Exact QVI on it asks what a backup's fixed point
  does on the maze the deep agents learn, without sensing, function approximation or
  physics (docs/tabular.md, "Exact QVI on the robot mazes' cell grids").

  Args:
    name_or_path: a robot maze's name in mazes/ or a layout file (envs.layout.load_layout).
    bump_reward: reward for a bump.
    goal_reward: reward for entering the goal.

  Returns:
    a TabularMDP named after the maze, with `next_state` set.
  """
  from softdmp_jax.envs.layout import load_layout

  layout = load_layout(name_or_path)
  width = max(len(row) for row in layout.grid)
  text = "\n".join(row.ljust(width).replace(" ", "#") for row in layout.grid)
  mdp = grid_maze(text, bump_reward, goal_reward)
  return mdp.replace(name=layout.name)


def scaled_umaze_text(scale: int) -> str:
  """The 9x9 U-maze grid world's layout (mazes/gridworld_umaze_9x9.txt) with every length
  times `scale`: a divider `scale` cells wide from row `scale` to row 6 scale - 1 (gaps of
  `scale` rows above it and 3 scale below), start and goal on either side of it in row
  4 scale. For `grid_maze`: a family of the same maze whose
  shortest path grows with `scale` (6, 11, 16, ... moves), to see how an operator's greedy
  policy scales with the distance to the goal (docs/reproduction.md)."""
  if not isinstance(scale, int) or isinstance(scale, bool) or scale < 1:
    raise ValueError(f"scale must be a positive int, got {scale!r}")
  n = 9 * scale
  rows = [["#" if 4 * scale <= c < 5 * scale and scale <= r < 6 * scale else "." for c in range(n)]
          for r in range(n)]
  rows[4 * scale][4 * scale - 1], rows[4 * scale][5 * scale] = "S", "G"
  return "\n".join("".join(r) for r in rows)


def chain(n_states: int = 21, edge_reward: float = -0.1) -> TabularMDP:
  """The 1 x n chain of Fig 5: actions left, right, stop; a move past an end stays.

  Every action taken from either edge state gives `edge_reward`; there is no absorbing state.
  The start is the middle state.
  """
  if int(n_states) != n_states or n_states < 2:
    raise ValueError(f"chain needs an integer n_states >= 2, got {n_states!r}")
  n_states = int(n_states)
  s = np.arange(n_states)
  next_state = np.stack([np.maximum(s - 1, 0), np.minimum(s + 1, n_states - 1), s], axis=1)
  reward = np.zeros((n_states, 3), np.float32)
  reward[[0, -1]] = edge_reward
  layout = ("." * n_states,)
  return _deterministic(next_state, reward, np.zeros(n_states, bool), n_states // 2,
                        name=f"chain{n_states}", layout=layout,
                        cells=tuple((0, i) for i in range(n_states)), action_names=CHAIN_ACTIONS)
