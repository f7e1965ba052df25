"""The notebooks execute top to bottom (small settings), so they never rot."""
import pathlib

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((pathlib.Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs(path, monkeypatch):
  monkeypatch.setenv("SOFTDMP_NOTEBOOK_SMALL", "1")
  monkeypatch.setenv("MPLBACKEND", "Agg")
  nb = nbformat.read(path, as_version=4)
  NotebookClient(nb, timeout=600, kernel_name="python3",
                 resources={"metadata": {"path": str(path.parent)}}).execute()
  errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
            if o.get("output_type") == "error"]
  assert not errors


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_committed_notebooks_carry_their_outputs(path):
  """They read on a web page: every code cell ran (`notebooks/execute.py`), none ended in an
  error, and the figures are there."""
  nb = nbformat.read(path, as_version=4)
  code = [c for c in nb.cells if c.cell_type == "code"]
  assert all(c.get("execution_count") for c in code), "run python notebooks/execute.py"
  outputs = [o for c in code for o in c.get("outputs", [])]
  assert not [o for o in outputs if o.get("output_type") == "error"]
  assert any("image/png" in o.get("data", {}) for o in outputs)


def test_readme_python_example_runs():
  """The README's Python examples (top-level names only) run as printed, in order, in one
  namespace: the operators and QVI, deep agents on gymnax's Catch, then a sweep's spec."""
  readme = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
  blocks = [b.split("```", 1)[0] for b in readme.split("```python\n")[1:]]
  assert len(blocks) == 3
  assert "import softdmp_jax as sd" in blocks[0]
  namespace = {}
  for block in blocks:
    assert "from softdmp_jax." not in block
    exec(compile(block, "README.md", "exec"), namespace)
  assert namespace["state"].episodes.success.shape[0] == 8
  assert namespace["spec"].learner.robots == 8 and namespace["spec"].seeds.count == 2


def test_top_level_api_and_quiet_import():
  import subprocess
  import sys

  code = ("import softdmp_jax as sd; env = sd.make_env('umaze', image_size=None, "
          "obs_keys=('lidar',)); print(sd.MazeOptions().n_beams, sd.grid_maze().num_states)")
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
  assert out.stdout.split() == ["24", "76"]
  assert "Failed to import" not in out.stdout + out.stderr


def test_readme_speed_table_is_the_benchmarks():
  """The README's Speed table is the one rendered from docs/bench/ (bench.speed_table)."""
  from softdmp_jax.bench.speed_table import table

  readme = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
  assert table() in readme
