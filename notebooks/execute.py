"""Execute the notebooks top to bottom on their small settings and save them with their
outputs, so that they read on a web page: `python notebooks/execute.py [NAME.ipynb ...]`
(`pip install -e '.[test]'` brings nbclient). tests/test_notebooks.py runs the same settings."""
import os
import pathlib
import sys

import nbformat
from nbclient import NotebookClient

HERE = pathlib.Path(__file__).resolve().parent


def execute(path: pathlib.Path) -> None:
  os.environ["SOFTDMP_NOTEBOOK_SMALL"] = "1"
  nb = nbformat.read(path, as_version=4)
  for i, cell in enumerate(nb.cells):  # nbformat 4.5 wants an id per cell; stable across runs
    cell.setdefault("id", f"cell-{i:02d}")
  NotebookClient(nb, timeout=900, kernel_name="python3",
                 resources={"metadata": {"path": str(path.parent)}}).execute()
  errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
            if o.get("output_type") == "error"]
  if errors:
    raise SystemExit(f"{path.name}: {errors[0].get('ename')}: {errors[0].get('evalue')}")
  nbformat.write(nb, path)
  print(f"executed {path.name}")


if __name__ == "__main__":
  names = sys.argv[1:] or sorted(p.name for p in HERE.glob("*.ipynb"))
  for name in names:
    execute(HERE / name)
