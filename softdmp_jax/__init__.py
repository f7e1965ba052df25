"""softdmp-jax: reward-punishment reinforcement learning with maximum entropy (softDMP).

The paper's operators, the tabular MDPs and exact QVI are importable from the top level
(`sd.mellowmax`, `sd.grid_maze`, `sd.chain`, `sd.TabularMDP`, `sd.q_value_iteration`; the
MaxPain modules' fixed points and their behaviour, `sd.maxpain_qvi`, `sd.maxpain_behaviour`,
`sd.policy_outcomes`, `sd.behaviour_outcomes`), and so are the maze environment (`sd.make_env`,
`sd.MazeOptions`), the gymnax adapter (`sd.make_gymnax_env`) and the deep learner
(`sd.make_train`, `sd.DeepConfig`, `sd.hparams_for`, `sd.stack_hparams`) and the sweeps
(`sd.load_spec`, `sd.run_sweep`), imported on first use. The env contract the learner reads is
`softdmp_jax.envs.base`; the tabular learner lives in `softdmp_jax.tabular.learning`, the
command line in `softdmp_jax.cli` (`softdmp`).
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
from softdmp_jax.tabular.qvi import (  # noqa: F401
    behaviour_outcomes,
    maxpain_behaviour,
    maxpain_qvi,
    policy_outcomes,
    q_value_iteration,
)

__version__ = "0.1.0"

# imported on first use: they bring MuJoCo, flax and optax
_LAZY = {"make_env": "softdmp_jax.envs.maze_env", "MazeOptions": "softdmp_jax.envs.maze_env",
         "make_gymnax_env": "softdmp_jax.envs.adapters.gymnax",
         "DeepConfig": "softdmp_jax.deep.agent", "make_train": "softdmp_jax.deep.agent",
         "hparams_for": "softdmp_jax.deep.agent", "stack_hparams": "softdmp_jax.deep.agent",
         "load_spec": "softdmp_jax.config", "run_sweep": "softdmp_jax.sweeps"}


def __getattr__(name):
  if name in _LAZY:
    import importlib

    return getattr(importlib.import_module(_LAZY[name]), name)
  raise AttributeError(f"module 'softdmp_jax' has no attribute {name!r}")


def __dir__():
  return sorted([*globals(), *_LAZY])
