"""Lay a batch of independent runs (agents, eta lanes) over the local devices.

Every run in a batch is independent, so `shard_map` over a 1-D device mesh needs no
communication: each device runs the same program on its slice of the batch. On a CPU, XLA
gives a single program about one core; exposing each core as a host device
(`use_all_cpu_cores`, called by the CLI before JAX starts its backend) runs one slice per
core, which measured 1.8-3x faster on the 2-core development machine (docs/performance.md).
"""
from __future__ import annotations

import functools
import os
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec as P

BATCH_AXIS = "batch"


def use_all_cpu_cores(n: int | None = None) -> None:
  """Expose the CPU cores as host devices; a no-op if XLA_FLAGS already sets a count.

  Must run before JAX initialises its backends (before the first computation).
  """
  flags = os.environ.get("XLA_FLAGS", "")
  if "xla_force_host_platform_device_count" in flags:
    return
  if n is None:
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
  os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={max(1, n)}".strip()


# A GPU's share JAX may take (its own default is 0.75). The many-agent programs hold most
# of their memory in replay buffers and camera frames that live for the whole run, so the
# default leaves a quarter of an 80 GB card idle while a 255-agent step needs more than
# 60 GB. 0.90 leaves room for the CUDA libraries' workspaces (cuBLAS, cuDNN, cuSolver) at
# every size measured, to 204 agents x 64 robots, where 0.95 leaves cuSolver too little
# (cuda_libraries_out_of_memory), and still serves the 255-agent step (docs/performance.md).
GPU_MEMORY_FRACTION = "0.90"
JAX_MEMORY_FRACTION = "0.75"  # JAX's own default, where neither variable is set


def claim_gpu_memory() -> None:
  """Let JAX take GPU_MEMORY_FRACTION of each GPU, unless XLA_PYTHON_CLIENT_MEM_FRACTION or
  XLA_PYTHON_CLIENT_PREALLOCATE is set (the user's choice wins). Must run before JAX
  initialises its backends; it has no effect on a CPU."""
  if not {"XLA_PYTHON_CLIENT_MEM_FRACTION", "XLA_PYTHON_CLIENT_PREALLOCATE"} & set(os.environ):
    os.environ["XLA_PYTHON_CLIENT_MEM_FRACTION"] = GPU_MEMORY_FRACTION


class DeviceMemoryError(MemoryError):
  """A run whose state cannot fit its devices; the message names the size and the settings
  that set it."""


def cuda_libraries_out_of_memory(error: Exception, agents: int) -> DeviceMemoryError | None:
  """The error to raise instead of XLA's when a step could not start cuSolver (whose handle
  lives outside JAX's share of the GPU, so `check_fits` passes), naming a share 0.05 below
  the one JAX holds; else None."""
  if "gpusolverDnCreate" not in str(error):
    return None
  share = os.environ.get("XLA_PYTHON_CLIENT_MEM_FRACTION", JAX_MEMORY_FRACTION)
  return DeviceMemoryError(
      f"cuSolver could not start beside {agents} agents' state: JAX holds {share} of the GPU "
      "and the CUDA libraries need more of the rest; run again with "
      f"XLA_PYTHON_CLIENT_MEM_FRACTION={float(share) - 0.05:.2f} (--resume continues from the "
      "newest checkpoint)")


def state_bytes(abstract_state) -> int:
  """Bytes of a pytree of arrays or ShapeDtypeStructs (`jax.eval_shape`: nothing compiles)."""
  return int(sum(np.prod(x.shape, dtype=np.int64) * x.dtype.itemsize  # PRNG keys too
                 for x in jax.tree.leaves(abstract_state)))


def device_bytes_limit(device=None) -> int | None:
  """The memory JAX may use on `device` (default: the first local one), or None where the
  backend does not say (the CPU)."""
  device = device or jax.local_devices()[0]
  try:
    stats = device.memory_stats()
  except Exception:  # backends without memory statistics
    return None
  return int(stats["bytes_limit"]) if stats and "bytes_limit" in stats else None


# The state is updated in place (donated), so a run needs it once plus the step's own
# intermediates (the minibatch's frames, the networks' activations and gradients), which
# grow with the agents but not with the buffers: the 255-agent paper grid's step asks for a
# further 14.6 GiB in one allocation on an H100. A quarter of the device is kept for them.
STATE_SHARE = 0.75
# an 80 GB H100's memory as nvidia-smi reports it (81,559 MiB): what a grid must fit where no
# GPU is at hand to ask (`softdmp sweep --dry-run`)
H100_BYTES = 81_559 * 2**20


def fits(state: int, limit: float) -> bool:
  """Whether a run's state of `state` bytes per device leaves the step its working memory
  on a device where JAX may use `limit` bytes."""
  return state <= STATE_SHARE * limit


def fits_h100(state: int) -> bool:
  """Whether a run's state of `state` bytes on one device passes check_fits on an 80 GB
  H100 at the CLI's memory fraction."""
  return fits(state, float(GPU_MEMORY_FRACTION) * H100_BYTES)


def check_fits(abstract_state, n_devices: int, what: str, settings: str) -> int:
  """Stop with one message, before anything compiles, if a run's state cannot fit its
  devices. abstract_state: the batch's state (`jax.eval_shape`), laid over n_devices;
  what / settings: names the run and the settings that size it in the message. Returns the
  bytes per device."""
  per_device = -(-state_bytes(abstract_state) // max(1, n_devices))
  limit = device_bytes_limit()
  if limit is not None and not fits(per_device, limit):
    raise DeviceMemoryError(
        f"{what}: its state needs {per_device / 2**30:.1f} GiB per device, more than "
        f"{STATE_SHARE:.0%} of the {limit / 2**30:.1f} GiB JAX may use there (the rest is the "
        f"step's own working memory); lower {settings}, split the grid into seed ranges "
        "(learning.first_seed, then softdmp merge), or run on more devices")
  return per_device


def batch_mesh(devices=None) -> Mesh:
  """A 1-D mesh named 'batch' over `devices` (default: every local device)."""
  devices = jax.local_devices() if devices is None else devices
  return Mesh(np.asarray(devices), (BATCH_AXIS,))


def pad_batch(tree, multiple: int):
  """Pad every leaf's leading axis to a multiple of `multiple` by repeating its last entry
  (a valid run, so padding never produces NaNs). Returns (padded, original size)."""
  sizes = {x.shape[0] for x in jax.tree.leaves(tree)}
  if len(sizes) != 1:
    raise ValueError(f"all batched inputs need one leading size, got {sorted(sizes)}")
  (n,) = sizes
  pad = -n % multiple
  if pad == 0:
    return tree, n
  grow = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)], axis=0)
  return jax.tree.map(grow, tree), n


def sharded(fn: Callable, mesh: Mesh | None = None, donate: tuple[int, ...] = ()) -> Callable:
  """Jit `fn(*batched)` with every input and output leaf split on its leading axis over
  `mesh`. Inputs of any leading size N are padded to the device count and outputs cut
  back to N; results equal the single-device run. donate: positions of inputs whose buffers
  the outputs may reuse (a training state updated in place: half the memory); the caller
  must not read a donated input again."""
  mesh = batch_mesh() if mesh is None else mesh
  spec = P(BATCH_AXIS)
  mapped = jax.jit(jax.shard_map(fn, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False),
                   donate_argnums=donate)

  @functools.wraps(fn)
  def run(*batched):
    padded, n = pad_batch(batched, mesh.size)
    out = mapped(*padded)
    return jax.tree.map(lambda x: x[:n], out)

  run.mapped = mapped  # for ahead-of-time compilation (`compile_sharded`)
  return run


def compile_sharded(run: Callable, *padded_examples) -> Callable:
  """Compile a `sharded` function ahead of time for inputs shaped like `padded_examples`
  (arrays or ShapeDtypeStructs whose leading size is already a multiple of the device
  count). Returns the compiled executable; it takes and returns padded batches. Compiling
  several programs this way in threads overlaps their XLA compilations."""
  return run.mapped.lower(*padded_examples).compile()


def lower_as_a_fresh_process() -> None:
  """Clear JAX's in-memory tracing and lowering caches, so that the programs lowered next get
  the text a fresh process gives them. JAX numbers a program's private functions
  (`_take_13`) in the order its caches first met them, so the same program lowered after
  other work in one process can come out as other text; the persistent compilation cache
  (JAX_COMPILATION_CACHE_DIR), keyed on that text, then misses, and a notebook's second
  sweep, or a resumed one, compiles again for the better part of a minute."""
  jax.clear_caches()
