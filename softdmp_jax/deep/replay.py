"""Fixed-size circular replay buffers held in JAX state ([softDMP] Section IV.C).

A `Replay` stacks K buffers of one agent on a leading axis (K = 1: one shared buffer;
K = 2: the separate positive and negative buffers of softDMP-sep). Each transition is
written to the buffers its mask selects; a buffer whose mask is off keeps its contents and
pointer. Observations keep their dtypes (camera images stay uint8).
"""
from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class Replay:
  """data: transition pytree, leaves [K, capacity, ...]; ptr, size, added: [K] int32
  (added counts every write, including those that overwrote older transitions)."""

  data: dict
  ptr: jax.Array
  size: jax.Array
  added: jax.Array

  @property
  def capacity(self) -> int:
    return jax.tree.leaves(self.data)[0].shape[1]


def init_replay(example: dict, capacity: int, num_buffers: int = 1) -> Replay:
  """Empty buffers shaped after one example transition (a pytree of arrays)."""
  if capacity < 1 or num_buffers < 1:
    raise ValueError(f"need capacity >= 1 and num_buffers >= 1, got {capacity}, {num_buffers}")
  data = jax.tree.map(
      lambda x: jnp.zeros((num_buffers, capacity) + jnp.shape(x), jnp.asarray(x).dtype), example)
  zeros = jnp.zeros(num_buffers, jnp.int32)
  return Replay(data=data, ptr=zeros, size=zeros, added=zeros)


def add(replay: Replay, transition: dict, mask: jax.Array, hinted: bool = False) -> Replay:
  """Write transitions into the buffers their masks select.

  One transition: leaves as in the example, mask [K] bool. Several (an agent's robots, in
  order): leaves with a leading axis [R], mask [R, K]; each buffer takes its selected ones in
  robot order. R must not exceed the capacity.

  hinted: tell XLA that the (buffer, slot) pairs are unique (and, for one transition, sorted),
  which may let it write in place without its fallback for scatters that may collide (uint8
  has no atomics). A candidate for the GPU's slow control step (`softdmp bench agents
  --breakdown`); off, the CPU program is the one the bitwise layout and resume tests were
  established with."""
  mask = jnp.asarray(mask)
  if mask.ndim == 1:  # one transition
    transition, mask = jax.tree.map(lambda x: jnp.asarray(x)[None], transition), mask[None]
  cap = replay.capacity
  robots, k = mask.shape
  if robots > cap:
    raise ValueError(f"{robots} transitions at once exceed the buffers' capacity {cap}")
  step = mask.astype(jnp.int32)
  order = jnp.cumsum(step, axis=0) - step  # earlier selected transitions in each buffer
  # out of range, distinct per robot: dropped, and the pairs stay unique
  slot = jnp.where(mask, (replay.ptr + order) % cap, cap + jnp.arange(robots)[:, None])
  ks = jnp.broadcast_to(jnp.arange(k), (robots, k))

  def put(buf, x):
    x = jnp.broadcast_to(x[:, None], (robots, k) + x.shape[1:])
    return buf.at[ks, slot].set(x, mode="drop", unique_indices=hinted,
                                indices_are_sorted=hinted and robots == 1)

  data = jax.tree.map(put, replay.data, transition)
  added = jnp.sum(step, axis=0)
  return Replay(data=data, ptr=(replay.ptr + added) % cap,
                size=jnp.minimum(replay.size + added, cap), added=replay.added + added)


def sample(replay: Replay, buffer, key: jax.Array, batch_size: int) -> dict:
  """`batch_size` transitions drawn uniformly with replacement from buffer `buffer` (an int
  or a traced int32).
  An empty buffer returns its zero slots; callers mask the update off until it is ready."""
  idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(replay.size[buffer], 1))
  # one gather on (buffer, slot): slicing the buffer out first could copy all of it
  return jax.tree.map(lambda x: x[buffer, idx], replay.data)


def nbytes(replay: Replay) -> int:
  """Bytes held by the buffers' contents."""
  return int(sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(replay.data)))
