"""Cheap counter-based uniforms for the inner loops of tabular learning.

`jax.random` (threefry) costs about 12 ns per number on a 2-core CPU, two thirds of a
tabular agent-step with it. Here each agent gets one threefry word per chunk of steps, and the
chunk's uniforms are an integer hash of (that word, a counter): Wellons' `triple32`
(github.com/skeeto/hash-prospector, bias ~0.021, a full-avalanche 32-bit permutation)
applied twice, about 1 ns per number. Streams stay per agent, so an agent's run does not
depend on the batch it is in. Statistical checks are in tests/test_tabular_learning.py.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def triple32(x: jax.Array) -> jax.Array:
  """A 32-bit integer permutation with near-ideal avalanche (uint32 -> uint32)."""
  x = x ^ (x >> 17)
  x = x * jnp.uint32(0xED5AD4BB)
  x = x ^ (x >> 11)
  x = x * jnp.uint32(0xAC4C1B51)
  x = x ^ (x >> 15)
  x = x * jnp.uint32(0x31848BAB)
  return x ^ (x >> 14)


def counter_uniforms(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
  """Uniforms in [0, 1) of `shape` from one key: 24-bit floats hash(hash(counter) ^ seed)."""
  seed = jax.random.bits(key, (), jnp.uint32)
  n = 1
  for d in shape:
    n *= d
  counter = jnp.arange(n, dtype=jnp.uint32).reshape(shape)
  bits = triple32(triple32(counter) ^ seed)
  return (bits >> 8).astype(jnp.float32) * jnp.float32(2.0 ** -24)


def sweep_seed_keys(seeds) -> jax.Array:
  """The PRNG keys of a sweep's seeds (a spec.Seeds: first .. first + count - 1 from root
  seed `root`). Seed j's key is fold_in(key(root), j) whatever the sweep's size, so seeds
  5..9 run later are the seeds 5..9 of a 10-seed grid (softdmp merge)."""
  root = jax.random.key(seeds.root)
  return jax.vmap(lambda j: jax.random.fold_in(root, j))(
      jnp.arange(seeds.first, seeds.first + seeds.count))
