import jax
import jax.numpy as jnp
import pytest

from softdmp_jax.bench import profiling


def test_trace_returns_the_result_and_a_readable_trace(tmp_path):
  f = jax.jit(lambda x: jnp.sin(x).sum())
  out = profiling.trace(lambda: f(jnp.ones(8)), tmp_path)
  assert float(out) == pytest.approx(8 * float(jnp.sin(1.0)))
  views = profiling.top_kernels(tmp_path)
  # the CPU backend records host events only: no device views, and the table says so
  assert views == {} if jax.default_backend() == "cpu" else "kernels" in views
  assert "no device events" in profiling.format_table({})
  with pytest.raises(FileNotFoundError, match="xplane"):
    profiling.top_kernels(tmp_path / "nothing_here")


def test_format_table_divides_by_the_steps():
  rows = {"kernels": [{"name": "loop_scatter_fusion", "op": "scatter", "calls": 100,
                       "total_ms": 50.0, "share": 0.5}]}
  text = profiling.format_table(rows, per=100)
  assert "0.500" in text and "50.0%" in text and "loop_scatter_fusion" in text
