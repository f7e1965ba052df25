"""Results folders: resolved config, raw arrays (.npz), summary CSV, figures and a manifest.

Every file is written atomically (a temporary file renamed into place), so an interrupted
sweep never leaves a half-written result, and finished parts stay on disk.
"""
from __future__ import annotations

import contextlib
import csv
import datetime as dt
import importlib.metadata
import io
import json
import os
import pathlib
import platform
import shutil
import subprocess
import sys
import tempfile

import numpy as np

# agents.npz, what a deep sweep records per agent ([N, ...], run after run, seed after seed
# within a run): every episode (EPISODE_FIELDS, [N, max_episodes] but count [N]), and the
# diagnostics of what each module trained on (DIAG_FIELDS: updates [N, 2] per module,
# acted_plus [N] steps acting from pi+, value_sum [N, 2, 2] V+ and |V-| summed over free and
# wall-contact states, value_n [N, 2] those states' counts; TAIL_FIELDS: the same over the
# run's last quarter of control steps, with tail_added [N, 2] the transitions written to each
# buffer there and tail_from [N] the step it began at, -1 if the run never reached it; folders
# written without them are read without the last-quarter columns)
EPISODE_FIELDS = ("length", "collisions", "ret", "success", "bumps", "count")
TAIL_FIELDS = ("tail_updates", "tail_acted_plus", "tail_value_sum", "tail_value_n",
               "tail_added", "tail_from")
DIAG_FIELDS = ("updates", "acted_plus", "value_sum", "value_n") + TAIL_FIELDS
AGENT_FIELDS = ("labels", "steps", "loss", "replay_added") + EPISODE_FIELDS + DIAG_FIELDS
# each agent's final network parameters, in params.npz beside agents.npz: one array per leaf
# of the parameter tree, named PARAMS_PREFIX + its path ("params/params/Dense_0/kernel"),
# [agents, modules (Q+, Q-; SQL: Q, unused), ...]
PARAMS_PREFIX = "params/"
# a params.npz that keeps only some agents (`keep_params`, for a committed folder) also holds
# PARAMS_AGENTS [k]: their positions in the sweep's batch; without it, row i is agent i
PARAMS_AGENTS = "agents"


def split_params(agents: dict) -> tuple[dict, dict]:
  """A trainer's arrays as (agents.npz's fields, params.npz's leaves)."""
  params = {k: v for k, v in agents.items() if k.startswith(PARAMS_PREFIX)}
  return {k: v for k, v in agents.items() if k not in params}, params


def params_rows(files) -> dict[int, int] | None:
  """{agent position: row} of a params.npz's leaves where it keeps only some agents
  (PARAMS_AGENTS), None where it keeps every agent in batch order."""
  if PARAMS_AGENTS not in files:
    return None
  return {int(a): row for row, a in enumerate(files[PARAMS_AGENTS])}


def keep_params(path: pathlib.Path, agents) -> list[int]:
  """Rewrite params.npz at `path` to keep only the agents at batch positions `agents` (those
  a report shows), recording them in PARAMS_AGENTS; agents it has already dropped cannot be
  kept. Returns the positions kept, sorted."""
  with np.load(path) as f:
    files = {k: f[k] for k in f.files}
  rows = params_rows(files)
  keep = sorted(set(int(a) for a in agents))
  n = len(next(v for k, v in files.items() if k.startswith(PARAMS_PREFIX)))
  have = rows if rows is not None else {i: i for i in range(n)}
  missing = [a for a in keep if a not in have]
  if missing:
    raise ValueError(f"{path} does not hold agents {missing} (it keeps {sorted(have)})")
  take = [have[a] for a in keep]
  leaves = {k: v[take] for k, v in files.items() if k.startswith(PARAMS_PREFIX)}
  save_npz(path, **leaves, **{PARAMS_AGENTS: np.asarray(keep, np.int32)})
  return keep


PACKAGES = ("jax", "jaxlib", "flax", "optax", "chex", "numpy", "mujoco", "mujoco-mjx",
            "matplotlib", "softdmp-jax")


_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_file(path: pathlib.Path, sync: bool = False):
  """A binary file to write `path` through: written under a temporary name and renamed into
  place when the block ends (removed if it raises). sync: flush to disk before the rename."""
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
  try:
    with os.fdopen(fd, "wb") as f:
      yield f
      if sync:
        f.flush()
        os.fsync(f.fileno())
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; results are ordinary files
    os.replace(tmp, path)
  except BaseException:
    if os.path.exists(tmp):
      os.unlink(tmp)
    raise


def atomic_write_bytes(path: pathlib.Path, data: bytes) -> None:
  with atomic_file(path) as f:
    f.write(data)


def save_json(path: pathlib.Path, obj) -> None:
  atomic_write_bytes(path, (json.dumps(obj, indent=2, default=_jsonable) + "\n").encode())


def _jsonable(x):
  if isinstance(x, (np.floating, np.integer)):
    return x.item()
  if isinstance(x, np.ndarray):
    return x.tolist()
  return str(x)


def as_json(obj):
  """`obj` as it reads back from its JSON file (tuples become lists, numpy scalars numbers):
  the form to compare a config with a saved one."""
  return json.loads(json.dumps(obj, default=_jsonable))


def same_config(path: pathlib.Path, cfg: dict) -> bool:
  """Whether the config saved at `path` (a config.json) is `cfg`."""
  return path.is_file() and json.loads(path.read_text()) == as_json(cfg)


MISSING = object()  # config_differences' value where only one config has the key


def config_differences(a, b, where: str = "") -> list[tuple[str, object, object]]:
  """Every place two resolved configs (JSON-like) differ, in key order: (dotted path, a's
  value, b's value), a value MISSING where only one of them has the key; [] if equal. Lists
  of one length are compared item by item."""
  if isinstance(a, dict) and isinstance(b, dict):
    return [d for k in sorted(set(a) | set(b))
            for d in config_differences(a.get(k, MISSING), b.get(k, MISSING), f"{where}{k}.")]
  if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
    return [d for i, (x, y) in enumerate(zip(a, b))
            for d in config_differences(x, y, f"{where}{i}.")]
  return [] if a == b else [(where[:-1], a, b)]


def first_difference(a, b, where: str = "") -> str | None:
  """Where two resolved configs (JSON-like) first differ, as "learning.alpha differs (0.025
  against 0.03)", or None if they are equal. Used wherever a saved config must match."""
  differences = config_differences(a, b, where)
  if not differences:
    return None
  path, x, y = differences[0]
  if x is MISSING or y is MISSING:
    return f"{path} is in only one of them"
  return f"{path} differs ({x!r} against {y!r})"


def save_npz(path: pathlib.Path, **arrays) -> None:
  buf = io.BytesIO()
  np.savez_compressed(buf, **{k: np.asarray(v) for k, v in arrays.items()})
  atomic_write_bytes(path, buf.getvalue())


def save_csv(path: pathlib.Path, rows: list[dict]) -> None:
  buf = io.StringIO()
  writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
  writer.writeheader()
  writer.writerows(rows)
  atomic_write_bytes(path, buf.getvalue().encode())


def save_figure(path: pathlib.Path, fig) -> None:
  buf = io.BytesIO()
  fig.savefig(buf, format="png", dpi=130, bbox_inches="tight")
  atomic_write_bytes(path, buf.getvalue())


def _git_commit() -> dict:
  root = pathlib.Path(__file__).resolve().parents[1]
  try:
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                            text=True, timeout=5).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                           capture_output=True, text=True, timeout=5).stdout.strip() != ""
  except (OSError, subprocess.SubprocessError):
    return {"commit": None, "dirty": None}
  return {"commit": commit or None, "dirty": dirty if commit else None}


def _versions() -> dict:
  out = {"python": platform.python_version()}
  for name in PACKAGES:
    try:
      out[name] = importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
      out[name] = None
  return out


def device_info() -> dict:
  import jax

  devices = jax.devices()
  return {"platform": devices[0].platform, "kind": devices[0].device_kind,
          "count": len(devices), "host": platform.node(), "cpu_count": os.cpu_count()}


def manifest(started: dt.datetime, wall_s: float, extra: dict | None = None) -> dict:
  return {
      "command": sys.argv,
      "started": started.isoformat(timespec="seconds"),
      "finished": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
      "wall_time_s": round(wall_s, 3),
      "git": _git_commit(),
      "versions": _versions(),
      "device": device_info(),
      **(extra or {}),
  }


class ResultsFolder:
  """One sweep's results folder (results/NAME/) and every file in it.

  A run goes: `begin(cfg)` writes config.json and removes an older manifest (a manifest
  exists only once a run finished); training keeps its checkpoints in `checkpoint/` and, in
  a multi-process run, each process's share in `shards/processNNN/`; the report writes
  agents.npz / summary.csv / figures (their `.partial` versions if interrupted); `finish`
  writes manifest.json and clears the checkpoints, shards and partial files.
  """

  def __init__(self, path):
    self.path = pathlib.Path(path)

  def __truediv__(self, name) -> pathlib.Path:
    return self.path / name

  def __repr__(self) -> str:
    return f"ResultsFolder({str(self.path)!r})"

  @property
  def name(self) -> str:
    return self.path.name

  @property
  def checkpoints(self) -> pathlib.Path:
    return self.path / "checkpoint"

  def shard(self, process: int) -> "ResultsFolder":
    """Where process `process` of a multi-process sweep keeps its share."""
    return ResultsFolder(self.path / "shards" / f"process{process:03d}")

  def finished_with(self, cfg: dict) -> bool:
    """Whether a run of `cfg` already finished here (its manifest and the same config)."""
    return (self.path / "manifest.json").is_file() and same_config(self.path / "config.json",
                                                                    cfg)

  def begin(self, cfg: dict) -> None:
    save_json(self.path / "config.json", cfg)
    (self.path / "manifest.json").unlink(missing_ok=True)

  def stem(self, interrupted: bool) -> str:
    """The suffix of the files an interrupted run writes (agents.partial.npz, ...)."""
    return ".partial" if interrupted else ""

  def save_partial_manifest(self, extra: dict) -> None:
    save_json(self.path / "manifest.partial.json", extra)

  def finish(self, started: dt.datetime, wall_s: float, extra: dict | None,
             keep_checkpoint: bool = False) -> None:
    """The run is complete: its manifest, and no checkpoints (unless kept, to extend the run
    later), shards or partial files."""
    self.clear_work(keep_checkpoint)
    for name in ("agents.partial.npz", "params.partial.npz", "manifest.partial.json"):
      (self.path / name).unlink(missing_ok=True)
    save_json(self.path / "manifest.json", manifest(started, wall_s, extra))

  def clear_work(self, keep_checkpoint: bool = False) -> None:
    """Remove the checkpoints (unless kept) and shards."""
    if not keep_checkpoint:
      shutil.rmtree(self.checkpoints, ignore_errors=True)
    shutil.rmtree(self.path / "shards", ignore_errors=True)

