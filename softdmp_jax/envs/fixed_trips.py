"""MJX's constraint solver with a fixed trip count (MazeOptions.solver_loop = "fixed").

MJX's `solver.solve` runs its Newton (or CG) iterations in a `lax.while_loop` whose condition
is "below the iteration cap and not converged". Under `vmap` the loop runs until every robot
of the batch has converged, masking the ones that have; on a GPU, XLA copies the loop's
predicate to the host after every iteration to decide whether to launch the next one, so each
physics substep waits on up to `iterations` device-to-host round trips.

`fixed_trips(n)` makes that one loop a `lax.scan` of exactly n trips that applies the body
only while the same condition holds. The result is the while loop's, robot by robot (a robot
that has stopped keeps its state, as under `vmap`), but the trip count is known when XLA
compiles, so the loop never returns to the host and can sit inside a CUDA graph. The price is
that the batch always pays n iterations, where the while loop stops when the slowest robot
converges. With n = MazeOptions.iterations the loop's own cap ends it no later than before.

Only the name `jax` inside `mujoco.mjx._src.solver` is swapped while a step is traced, and
only its `lax.while_loop`: MJX's solver code runs unchanged. `solve_while_loops` counts how
many while loops one solve traces, so a test notices if MJX's solver changes shape.
"""
from __future__ import annotations

import contextlib
import functools
import types

import jax
from mujoco.mjx._src import solver as _mjx_solver


def masked_scan_loop(cond_fun, body_fun, init_val, trips: int):
  """`lax.while_loop(cond_fun, body_fun, init_val)` for loops known to end within `trips`
  iterations: a scan of `trips` steps, each applying body_fun where cond_fun still holds."""

  def trip(val, _):
    go = cond_fun(val)
    new = body_fun(val)
    return jax.tree.map(lambda a, b: jax.numpy.where(go, a, b), new, val), None

  return jax.lax.scan(trip, init_val, None, length=trips)[0]


class _Lax(types.SimpleNamespace):
  def __getattr__(self, name):  # everything but the names given is jax.lax's own
    return getattr(jax.lax, name)


class _Jax(types.SimpleNamespace):
  def __getattr__(self, name):
    return getattr(jax, name)


@contextlib.contextmanager
def fixed_trips(trips: int | None, ls_unroll: int = 1):
  """While tracing inside this block, MJX's solver loop runs exactly `trips` masked trips
  (None: its own while loop), and its line search, a `lax.scan` over `lax.cond` of
  ls_iterations trips, is unrolled `ls_unroll` trips per rolled iteration. On a GPU each trip
  of a rolled scan is a few small kernels plus copies of its carry, once per Newton
  iteration and substep (docs/performance.md); unrolled trips are one straight run of code."""
  if trips is not None and trips < 1:
    raise ValueError(f"trips must be >= 1, got {trips}")
  if ls_unroll < 1:
    raise ValueError(f"ls_unroll must be >= 1, got {ls_unroll}")
  lax = _Lax(
      while_loop=(jax.lax.while_loop if trips is None else
                  lambda c, b, x: masked_scan_loop(c, b, x, trips)),
      scan=functools.partial(jax.lax.scan, unroll=ls_unroll))
  saved = _mjx_solver.jax
  _mjx_solver.jax = _Jax(lax=lax)
  try:
    yield
  finally:
    _mjx_solver.jax = saved


def solve_while_loops(model, data) -> int:
  """How many `lax.while_loop`s one trace of MJX's `solver.solve` makes (abstractly; nothing
  runs). `fixed_trips` assumes exactly one: the iteration loop."""
  calls = []

  def counting(c, b, x):
    calls.append(1)
    return jax.lax.while_loop(c, b, x)

  saved = _mjx_solver.jax
  _mjx_solver.jax = _Jax(lax=_Lax(while_loop=counting))
  try:
    jax.eval_shape(lambda d: _mjx_solver.solve(model, d), data)
  finally:
    _mjx_solver.jax = saved
  return len(calls)
