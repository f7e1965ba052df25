"""Checkpoints of a running sweep with orbax: save every N chunks, resume after a crash.

A checkpoint holds the whole training state (network parameters, optimizer states, replay
buffers, environment states, PRNG keys, episodes so far) and the number of chunks done.
Orbax writes each one to a temporary folder and renames it into place, so a `kill -9` at any
moment leaves the previous checkpoint intact. The sweep's resolved config is stored beside
it; resuming with a different config is refused.
"""
from __future__ import annotations

import dataclasses
import json
import pathlib
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from softdmp_jax import results
from softdmp_jax.spec import ABSENT_MEANS


class CheckpointError(RuntimeError):
  """A checkpoint that cannot be resumed (another config, or unreadable)."""


def _is_key(x) -> bool:
  return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _to_storable(state) -> dict:
  """The state's leaves by position, typed PRNG keys as their raw uint32 data; empty arrays
  (mjx.Data has several) are left out, as orbax cannot store them."""
  leaves = jax.tree.leaves(state)
  raw = [jax.random.key_data(x) if _is_key(x) else x for x in leaves]
  return {f"{i:05d}": x for i, x in enumerate(raw) if x.size > 0}


@dataclasses.dataclass(frozen=True)
class _Restored:
  """Where a stored array goes back into the state: typed PRNG keys are rewrapped with
  their implementation."""
  key_impl: object = None


def _template(like, donate: bool):
  """`like`'s tree with its stored leaves marked _Restored (empty arrays kept as they are);
  donate: delete those leaves' buffers."""
  leaves, treedef = jax.tree.flatten(like)
  marked = [x if x.size == 0 else _Restored(jax.random.key_impl(x) if _is_key(x) else None)
            for x in leaves]
  if donate:
    for x in leaves:
      if x.size > 0 and isinstance(x, jax.Array):
        x.delete()
  return jax.tree.unflatten(treedef, marked)


def _from_storable(stored: dict, template):
  """The state from the stored arrays by position, into `_template`'s tree."""
  leaves, treedef = jax.tree.flatten(template)
  out = []
  for i, x in enumerate(leaves):
    if not isinstance(x, _Restored):
      out.append(x)  # an empty array
    elif x.key_impl is not None:
      out.append(jax.random.wrap_key_data(stored[f"{i:05d}"], impl=x.key_impl))
    else:
      out.append(stored[f"{i:05d}"])
  return jax.tree.unflatten(treedef, out)


def _layout_difference(saved: dict, like_stored: dict) -> str | None:
  """The first way the saved arrays ({key: (shape, dtype)}) differ from `like_stored`'s."""
  if set(saved) != set(like_stored):
    return f"{len(saved)} arrays saved, {len(like_stored)} expected"
  for k in sorted(saved):
    shape, dtype = tuple(saved[k][0]), np.dtype(saved[k][1])
    want_shape, want_dtype = tuple(like_stored[k].shape), np.dtype(like_stored[k].dtype)
    if (shape, dtype) != (want_shape, want_dtype):
      return f"array {k} saved as {dtype}{list(shape)}, expected {want_dtype}{list(want_shape)}"
  return None


def _check_layout(folder, saved: dict, like_stored: dict) -> None:
  """Refuse a checkpoint whose arrays are not the ones this program would save. The config
  can match while the state does not: a checkpoint from an older version of the code (two
  replay buffers per agent where a batch without softDMP-sep now allocates one, for one)."""
  why = _layout_difference(saved, like_stored)
  if why:
    raise CheckpointError(f"{folder}: the checkpoint does not fit this program's state ({why}; "
                          "saved by another version of softdmp-jax?); rerun without --resume "
                          "to start over")


def _npz_layout(path: pathlib.Path) -> dict:
  """{name: (shape, dtype)} of an .npz's arrays from their .npy headers, without reading
  the data (a grid's checkpoint is tens of GB)."""
  layout = {}
  with zipfile.ZipFile(path) as z:
    for name in z.namelist():
      if not name.endswith(".npy"):
        continue
      with z.open(name) as fp:
        version = np.lib.format.read_magic(fp)
        read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                else np.lib.format.read_array_header_2_0)
        shape, _, dtype = read(fp)
      layout[name[:-4]] = (shape, dtype)
  return layout


# [learning] keys a chunk does not depend on: a run's length (so that a larger n_steps
# extends a kept checkpoint) and when it checkpoints
NOT_IN_STATE = ("n_steps", "checkpoint_every", "keep_checkpoint")


def resumable(cfg: dict) -> dict:
  """What a checkpoint's config must share with the run resuming it: all but NOT_IN_STATE
  (a joint run's {"joint": [cfg, ...]} each)."""
  if "joint" in cfg:
    return {"joint": [resumable(c) for c in cfg["joint"]]}
  if not isinstance(cfg.get("learning"), dict):
    return cfg
  return {**cfg, "learning": {k: v for k, v in cfg["learning"].items()
                              if k not in NOT_IN_STATE}}


def _with_absent_keys(saved: dict, cfg: dict) -> dict:
  """A checkpoint's saved config with each key of spec.ABSENT_MEANS that it lacks and `cfg`
  states filled in with the value every run without the key had: a checkpoint written before
  the key existed resumes under a config stating that value, and is refused by name under
  any other."""
  if "joint" in saved and "joint" in cfg and len(saved["joint"]) == len(cfg["joint"]):
    return {**saved, "joint": [_with_absent_keys(s, c)
                               for s, c in zip(saved["joint"], cfg["joint"])]}
  out = dict(saved)
  for section, keys in ABSENT_MEANS.items():
    have, want = saved.get(section), cfg.get(section)
    if isinstance(have, dict) and isinstance(want, dict):
      out[section] = {**{k: v for k, v in keys.items() if k in want and k not in have},
                      **have}
  return out


class SweepCheckpoints:
  """Checkpoints of one sweep in `folder` (results/NAME/checkpoint/)."""

  def __init__(self, folder: pathlib.Path, cfg: dict):
    self.folder = pathlib.Path(folder).resolve()
    self.cfg = results.as_json(cfg)
    self._manager = None

  @property
  def manager(self) -> ocp.CheckpointManager:
    if self._manager is None:
      self._manager = ocp.CheckpointManager(
          self.folder, options=ocp.CheckpointManagerOptions(max_to_keep=1, create=True),
          item_handlers=ocp.StandardCheckpointHandler())  # lets item_metadata read a layout
    return self._manager

  @property
  def _own_files(self) -> bool:
    """In a multi-process run each process checkpoints its own share of the grid, alone.
    Orbax checkpoints one global state with every process taking part (it refuses
    process-local arrays and writes numpy arrays from process 0 only), so there each process
    writes a plain .npz, to a temporary name renamed into place."""
    return jax.process_count() > 1

  def _npz(self, step: int) -> pathlib.Path:
    return self.folder / f"chunk{step:06d}.npz"

  def latest(self) -> int | None:
    """Chunks done in the newest complete checkpoint, or None."""
    if not self.folder.is_dir():
      return None
    if self._own_files:
      steps = [int(p.stem[5:]) for p in self.folder.glob("chunk*.npz")]
      return max(steps) if steps else None
    return self.manager.latest_step()

  def check_within(self, learner) -> int | None:
    """The newest checkpoint's chunk (None if there is none), checked: CheckpointError if
    it is past the end of a run of `learner` (a DeepConfig: a kept checkpoint resumed with a
    smaller n_steps)."""
    saved, steps = self.latest(), learner.chunk_steps
    if saved is not None and saved * steps > learner.n_steps:
      raise CheckpointError(
          f"{self.folder}: the checkpoint is after chunk {saved} ({saved * steps} steps), "
          f"past this run's {learner.n_steps}; resume with learning.n_steps of at least "
          f"{saved * steps}, or rerun without --resume")
    return saved

  def save(self, chunks_done: int, state) -> None:
    cfg_path = self.folder / "config.json"
    if not cfg_path.is_file():
      results.save_json(cfg_path, self.cfg)
    if self._own_files:
      old = self.latest()
      with results.atomic_file(self._npz(chunks_done), sync=True) as f:
        np.savez(f, **jax.device_get(_to_storable(state)))
      if old is not None and old != chunks_done:
        self._npz(old).unlink(missing_ok=True)
      return
    self.manager.save(chunks_done, args=ocp.args.StandardSave(_to_storable(state)))
    self.manager.wait_until_finished()

  def restore(self, like, *, donate: bool = False):
    """(chunks_done, state) from the newest checkpoint, shaped and sharded like `like`.
    donate: free `like`'s buffers once the checkpoint is found to match it, before the stored
    state loads, so that a resume holds one state at its peak, not two (a grid sized to fill
    its device holds only one); `like` is then unusable."""
    step = self.latest()
    if step is None:
      raise CheckpointError(f"{self.folder}: no checkpoint to resume from")
    saved = _with_absent_keys(json.loads((self.folder / "config.json").read_text()), self.cfg)
    why = results.first_difference(resumable(saved), resumable(self.cfg))
    if why:
      raise CheckpointError(f"{self.folder}: saved with another config ({why}); rerun "
                            "without --resume to start over")
    like_stored = {k: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding)
                   for k, x in _to_storable(like).items()}
    if self._own_files:
      _check_layout(self.folder, _npz_layout(self._npz(step)), like_stored)
      template = _template(like, donate)
      with np.load(self._npz(step)) as f:
        stored = {k: jax.device_put(f[k], like_stored[k].sharding) for k in f.files}
    else:
      meta = self.manager.item_metadata(step)
      _check_layout(self.folder, {k: (m.shape, m.dtype) for k, m in meta.items()}, like_stored)
      template = _template(like, donate)
      stored = self.manager.restore(step, args=ocp.args.StandardRestore(like_stored))
    return step, _from_storable(stored, template)

  def close(self) -> None:
    if self._manager is not None:
      self._manager.close()
      self._manager = None
