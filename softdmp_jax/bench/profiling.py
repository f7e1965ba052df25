"""Where a compiled program's time goes: a device trace summed per kernel.

`jax.profiler.trace` writes an XSpace protobuf; `top_kernels` reads it back with
`jax.profiler.ProfileData` (no TensorBoard needed) and sums the duration of every device
event by name, so the slowest kernels of a GPU run come back as a short table that a device
call can print. Each row also names the first `tf_op`, `long_name` or `hlo_op` stat its
events carry; on an H200 with jax 0.11 the kernels carried only their module ("XlaModule:")
and the trace had no "XLA Ops" line, so the kernels are known by XLA's fusion names
(loop_add_fusion, MemcpyD2D, ...). The full trace stays in log_dir for TensorBoard.
"""
from __future__ import annotations

import collections
import pathlib

import jax


def trace(fn, log_dir: str | pathlib.Path):
  """Run fn() under the profiler, blocking on its result; returns that result."""
  with jax.profiler.trace(str(log_dir)):
    out = jax.block_until_ready(fn())
  return out


def _stat(event, names) -> str:
  """The first of the event's stats named in `names` ("" if none)."""
  found = {}
  for item in event.stats:
    try:
      name, value = item
    except (TypeError, ValueError):  # a stat that is not a (name, value) pair
      continue
    found.setdefault(name, value)
  return next((str(found[n]) for n in names if n in found), "")


def top_kernels(log_dir: str | pathlib.Path, n: int = 25) -> dict[str, list[dict]]:
  """The n device events with the most total time in the newest trace under log_dir, per
  view: "ops" (the device's "XLA Ops" line: HLO instructions, e.g. a fusion) and "kernels"
  (its stream lines: CUDA kernels and memcpys). Each row: {"name", "op", "calls",
  "total_ms", "share"}, share of that view's busy time. Views without events are absent
  (a CPU trace has no device plane: {})."""
  from jax.profiler import ProfileData

  files = sorted(pathlib.Path(log_dir).rglob("*.xplane.pb"), key=lambda p: p.stat().st_mtime)
  if not files:
    raise FileNotFoundError(f"no *.xplane.pb under {log_dir}")
  data = ProfileData.from_file(str(files[-1]))
  total = collections.defaultdict(collections.Counter)
  calls = collections.defaultdict(collections.Counter)
  op = {}
  for plane in data.planes:
    if not plane.name.startswith("/device:"):
      continue
    for line in plane.lines:
      view = ("ops" if line.name == "XLA Ops" else
              "kernels" if "stream" in line.name.lower() else None)
      if view is None:  # module and step lines repeat the same time at coarser grain
        continue
      for ev in line.events:
        total[view][ev.name] += ev.duration_ns
        calls[view][ev.name] += 1
        op.setdefault((view, ev.name), _stat(ev, ("tf_op", "long_name", "hlo_op")))
  out = {}
  for view, counter in total.items():
    busy = sum(counter.values()) or 1.0
    out[view] = [{"name": k, "op": op[(view, k)], "calls": calls[view][k],
                  "total_ms": v / 1e6, "share": v / busy} for k, v in counter.most_common(n)]
  return out


def format_table(views: dict[str, list[dict]], per: int = 1) -> str:
  """top_kernels' views as text; per: divide times by this (e.g. the steps traced)."""
  if not views:
    return "  (no device events in the trace: the CPU backend records none)"
  lines = []
  for view, rows in views.items():
    lines.append(f"  {view}: {'ms':>8} {'share':>6} {'calls':>6}  name  [op]")
    for r in rows:
      lines.append(f"  {r['total_ms'] / per:14.3f} {100 * r['share']:5.1f}% {r['calls']:6d}  "
                   f"{r['name'][:60]}  [{r['op'][-100:]}]")
  return "\n".join(lines)
