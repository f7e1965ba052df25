"""softdmp-jax: reward-punishment reinforcement learning with maximum entropy (softDMP).

The paper's operators are importable from the top level; the experiments live in
`softdmp_jax.tabular` and the command line in `softdmp_jax.cli` (`softdmp`).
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

__version__ = "0.1.0"
