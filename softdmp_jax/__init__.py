"""softdmp-jax: reward-punishment reinforcement learning with maximum entropy (softDMP).

The paper's operators, the tabular MDPs and exact QVI are importable from the top level
(`sd.mellowmax`, `sd.grid_maze`, `sd.chain`, `sd.TabularMDP`, `sd.q_value_iteration`), and so
is the maze environment (`sd.make_env`, `sd.MazeOptions`; imported on first use, since it
brings MuJoCo). The learners live in `softdmp_jax.tabular.learning` and `softdmp_jax.deep`,
the command line in `softdmp_jax.cli` (`softdmp`).
"""
from softdmp_jax.operators import (  # noqa: F401
    discriminator,
    flipped_policy,
    hard_max_weight,
    log_soft_policy,
    mellowmax,
    mix_policies,
    soft_policy,
    soft_q_target,
    split_reward,
)
from softdmp_jax.tabular.mdp import TabularMDP, chain, grid_maze, layout_grid_maze  # noqa: F401
from softdmp_jax.tabular.qvi import q_value_iteration  # noqa: F401

__version__ = "0.1.0"

_LAZY = {"make_env": "softdmp_jax.envs.maze_env", "MazeOptions": "softdmp_jax.envs.maze_env"}


def __getattr__(name):
  if name in _LAZY:
    import importlib

    return getattr(importlib.import_module(_LAZY[name]), name)
  raise AttributeError(f"module 'softdmp_jax' has no attribute {name!r}")


def __dir__():
  return sorted([*globals(), *_LAZY])
