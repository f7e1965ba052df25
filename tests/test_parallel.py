"""Device memory is checked before anything compiles (parallel.check_fits)."""
import jax
import jax.numpy as jnp
import pytest

from softdmp_jax import parallel
from softdmp_jax.parallel import DeviceMemoryError, check_fits, state_bytes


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
