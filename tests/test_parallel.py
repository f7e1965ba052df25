"""Device memory is checked before anything compiles (parallel.check_fits)."""
import jax
import jax.numpy as jnp
import pytest

from softdmp_jax import parallel
from softdmp_jax.parallel import (DeviceMemoryError, check_fits, cuda_libraries_out_of_memory,
                                  state_bytes)


def test_a_state_too_large_for_its_devices_is_one_message(monkeypatch):
  abstract = {"replay": jax.ShapeDtypeStruct((1000, 1000), jnp.float32),
              "t": jax.ShapeDtypeStruct((), jnp.int32)}
  assert state_bytes(abstract) == 4_000_004
  monkeypatch.setattr(parallel, "device_bytes_limit", lambda device=None: 8_000_000)
  assert check_fits(abstract, 2, "a grid", "learning.buffer_size") == 2_000_002
  monkeypatch.setattr(parallel, "device_bytes_limit", lambda device=None: 4_000_000)
  with pytest.raises(DeviceMemoryError, match=r"a grid: its state needs 0\.0 GiB per device, "
                     r"more than 75% of the 0\.0 GiB .* lower learning\.buffer_size"):
    check_fits(abstract, 1, "a grid", "learning.buffer_size")
  monkeypatch.setattr(parallel, "device_bytes_limit", lambda device=None: None)  # the CPU
  assert check_fits(abstract, 1, "a grid", "learning.buffer_size") == 4_000_004


def test_a_step_that_cannot_start_cusolver_says_which_setting_to_lower(monkeypatch):
  """XLA's cuSolver failure (seen at 204 agents x 64 robots on an 80 GB H100 with JAX holding
  0.95 of it) becomes one DeviceMemoryError naming a smaller share; other XLA errors pass."""
  monkeypatch.setenv("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.95")
  xla = jax.errors.JaxRuntimeError("INTERNAL: jaxlib/gpu/solver_handle_pool.cc:37: operation "
                                   "gpusolverDnCreate(&handle) failed: cuSolver internal error")
  err = cuda_libraries_out_of_memory(xla, 204)
  assert isinstance(err, DeviceMemoryError)
  assert "204 agents" in str(err) and "holds 0.95" in str(err)
  assert "XLA_PYTHON_CLIENT_MEM_FRACTION=0.90" in str(err)
  monkeypatch.setenv("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.90")  # never the share that failed
  assert "XLA_PYTHON_CLIENT_MEM_FRACTION=0.85" in str(cuda_libraries_out_of_memory(xla, 204))
  assert cuda_libraries_out_of_memory(jax.errors.JaxRuntimeError("INTERNAL: other"), 4) is None
