"""The package's layers: a module imports only from its own layer or the ones below it, at the
top of the file or inside a function alike. Data flows one way: a sweep config is parsed and
checked once (config, layer 3) into a typed `spec.Spec` (layer 0) that the trainers (layer 2)
read; analysis reads results folders through `results` and never the trainers' modules."""
import ast
import pathlib

import softdmp_jax

ROOT = pathlib.Path(softdmp_jax.__file__).parent

# lowest first; a module's layer is that of the longest prefix listed
LAYERS = [
    # 0: facts, types and tools with no model in them
    ["options", "spec", "random", "interrupts", "operators", "results", "episodes",
     "parallel", "distributed", "policies", "envs.layout", "envs.base", "envs.sensors",
     "envs.solvers", "envs.solver_patches", "deep.networks", "deep.replay", "bench.profiling",
     "bench.speed_table", "analysis.stats"],
    # 1: the environments and learners
    ["envs", "tabular", "deep.agent", "checkpoint", "plots"],
    # 2: what trains a batch of agents, and what reads results folders
    ["deep.sweep", "deep.inspect", "deep.rollout", "analysis"],
    # 3: parsing and checking configs into specs
    ["config"],
    # 4: the stages of a sweep, and joining results folders
    ["sweeps", "merge"],
    # 5: benchmarks, through the same API a user has
    ["bench"],
    # 6: the command line
    ["cli"],
]


def _layer(module: str) -> int:
  best, layer = -1, None
  for i, names in enumerate(LAYERS):
    for name in names:
      if (module == name or module.startswith(name + ".")) and len(name) > best:
        best, layer = len(name), i
  assert layer is not None, f"softdmp_jax.{module} is in no layer of tests/test_layers.py"
  return layer


def _modules() -> dict[str, pathlib.Path]:
  out = {}
  for path in sorted(ROOT.rglob("*.py")):
    parts = path.relative_to(ROOT).with_suffix("").parts
    if parts[-1] == "__init__":
      parts = parts[:-1]
    if parts:  # the package's own __init__ is its facade, above every layer
      out[".".join(parts)] = path
  return out


def _imports(path: pathlib.Path, known: set[str]) -> set[str]:
  """The package modules a file imports anywhere in it (`from softdmp_jax.x import y` names
  module x.y where that is a module, else x)."""
  found = set()
  for node in ast.walk(ast.parse(path.read_text())):
    if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
        and node.module.split(".")[0] == "softdmp_jax":
      base = node.module.removeprefix("softdmp_jax").lstrip(".")
      for alias in node.names:
        sub = f"{base}.{alias.name}" if base else alias.name
        found.add(sub if sub in known else base)
    elif isinstance(node, ast.Import):
      for alias in node.names:
        if alias.name.startswith("softdmp_jax."):
          found.add(alias.name.removeprefix("softdmp_jax."))
  return {m for m in found if m}


def test_no_module_imports_from_a_higher_layer():
  modules = _modules()
  known = set(modules)
  upward = []
  for name, path in modules.items():
    for dep in sorted(_imports(path, known)):
      if _layer(dep) > _layer(name):
        upward.append(f"{name} (layer {_layer(name)}) imports {dep} (layer {_layer(dep)})")
  assert not upward, "\n".join(upward)


def test_the_layer_check_sees_imports_inside_functions(tmp_path):
  """A function-level import is caught (the check can fail)."""
  src = tmp_path / "m.py"
  src.write_text("def f():\n  from softdmp_jax.config import load_spec\n  return load_spec\n")
  assert _imports(src, set(_modules())) == {"config"}
  assert _layer("config") > _layer("deep.sweep")
