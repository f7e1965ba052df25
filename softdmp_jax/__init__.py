"""softdmp-jax: reward-punishment reinforcement learning with maximum entropy."""
__version__ = "0.1.0"
