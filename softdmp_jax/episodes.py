"""Finished episodes, filed in order into fixed-capacity records: one code for both learners.

A record is a flax struct with `count` (episodes finished, which may exceed the capacity:
later ones are counted, not stored) and one [capacity] array per metric. The tabular learner
files a chunk of steps at once, the deep learner one step at a time; both call
`file_episodes`.
"""
from __future__ import annotations

import jax.numpy as jnp


def file_episodes(records, done, **values):
  """Records with the episodes that ended (`done`) appended, one scatter per metric.

  Args:
    records: a flax struct dataclass with `count` (int32 scalar) and one [capacity] array
      per name in `values`.
    done: bool, a scalar (one step) or [T] (a chunk of steps, in order).
    **values: each metric's value at those steps, the shape of `done`.

  Returns:
    the records, `count` increased by the episodes that ended; slots past the capacity are
    dropped.
  """
  done = jnp.asarray(done)
  capacity = getattr(records, next(iter(values))).shape[-1]
  order = jnp.cumsum(done.reshape(-1)).reshape(done.shape) - 1  # 0 for the first ended
  slot = jnp.where(done, records.count + order, capacity)
  filed = {k: getattr(records, k).at[slot].set(v, mode="drop") for k, v in values.items()}
  return records.replace(count=records.count + jnp.sum(done, dtype=jnp.int32), **filed)
