"""Three patches to MJX's physics code, each a MazeOptions setting, swapped in by
`patched_solver` while a step is traced: a fixed trip count for the solver loop
(`solver_loop = "fixed"`), an unrolled line search (`ls_unroll`) and Cholesky factorisations
written out on scalars (`cholesky = "unrolled"`).

MJX's `solver.solve` runs its Newton (or CG) iterations in a `lax.while_loop` whose condition
is "below the iteration cap and not converged". Under `vmap` the loop runs until every robot
of the batch has converged, masking the ones that have; on a GPU, XLA copies the loop's
predicate to the host after every iteration to decide whether to launch the next one, so each
physics substep waits on up to `iterations` device-to-host round trips.

`patched_solver(n)` makes that one loop a `lax.scan` of exactly n trips that applies the body
only while the same condition holds. The result is the while loop's, robot by robot (a robot
that has stopped keeps its state, as under `vmap`), but the trip count is known when XLA
compiles, so the loop never returns to the host and can sit inside a CUDA graph. The price is
that the batch always pays n iterations, where the while loop stops when the slowest robot
converges. With n = MazeOptions.iterations the loop's own cap ends it no later than before.

`unrolled_cholesky` replaces MJX's `jax.scipy.linalg.cho_factor` / `cho_solve` of nv x nv
matrices: the Newton step's Hessian (once per solver iteration), the mass matrix (`smooth`) and
the implicit integrator's (`forward`), 11 factorisations per substep of the maze robot. It has
nv = 3, and on a GPU each is a cuSolver potrf and two cuBLAS trsm calls with their
batch-pointer kernels, separate launches that also split the fused kernels around them (38% of
the env benchmark's device time, docs/performance.md). Written out as the
Cholesky-Banachiewicz recurrence on scalars (`cholesky_unrolled`, `cholesky_solve_unrolled`), the
same arithmetic becomes elementwise code that XLA fuses with its neighbours. The replacements
keep jax.scipy's conventions, (factor, lower) with zeros in the other triangle, so a factor
one of them made (MJX keeps the mass matrix's in `Data`) reads the same with either.

Only the name `jax` inside `mujoco.mjx._src.solver` (its `lax.while_loop`, `lax.scan` and
`scipy.linalg.cho_factor` / `cho_solve`) and, for the factorisations, inside `smooth` and
`forward` is swapped while a step is traced: MJX's code runs unchanged. `solve_calls` counts the
while loops and factorisations one solve traces, so a test notices if MJX's solver changes
shape.
"""
from __future__ import annotations

import contextlib
import functools

import jax
from mujoco.mjx._src import forward as _mjx_forward
from mujoco.mjx._src import smooth as _mjx_smooth
from mujoco.mjx._src import solver as _mjx_solver


def masked_scan_loop(cond_fun, body_fun, init_val, trips: int, unroll: int = 1):
  """`lax.while_loop(cond_fun, body_fun, init_val)` for loops known to end within `trips`
  iterations: a scan of `trips` steps, each applying body_fun where cond_fun still holds,
  `unroll` of them per rolled iteration."""

  def trip(val, _):
    go = cond_fun(val)
    new = body_fun(val)
    return jax.tree.map(lambda a, b: jax.numpy.where(go, a, b), new, val), None

  return jax.lax.scan(trip, init_val, None, length=trips, unroll=unroll)[0]


# beyond this size the written-out recurrence (n^3 / 6 scalar products) stops paying for itself
UNROLLED_CHOLESKY_MAX_N = 8


def cholesky_unrolled(a: jax.Array) -> jax.Array:
  """The lower Cholesky factor L of a symmetric positive-definite [..., n, n] matrix, a = L L^T,
  by the Cholesky-Banachiewicz recurrence on scalars, for n <= UNROLLED_CHOLESKY_MAX_N:
  L_jj = sqrt(a_jj - sum_k<j L_jk^2), L_ij = (a_ij - sum_k<j L_ik L_jk) / L_jj (i > j).
  Like LAPACK's potrf it reads the lower triangle; a matrix that is not positive definite gives
  NaN, as jax.scipy's factor does on every backend."""
  n = a.shape[-1]
  if a.shape[-2:] != (n, n) or not 1 <= n <= UNROLLED_CHOLESKY_MAX_N:
    raise ValueError(f"cholesky_unrolled takes [..., n, n] with n <= "
                     f"{UNROLLED_CHOLESKY_MAX_N}, got shape {a.shape}")
  el = [[None] * n for _ in range(n)]
  for j in range(n):
    diag = a[..., j, j] - sum((el[j][k] * el[j][k] for k in range(j)), 0.0)
    el[j][j] = jax.numpy.sqrt(diag)
    for i in range(j + 1, n):
      el[i][j] = (a[..., i, j] - sum((el[i][k] * el[j][k] for k in range(j)), 0.0)) / el[j][j]
  zero = jax.numpy.zeros_like(a[..., 0, 0])
  return jax.numpy.stack([jax.numpy.stack([el[i][j] if j <= i else zero for j in range(n)], -1)
                          for i in range(n)], -2)


def cholesky_solve_unrolled(factor: jax.Array, b: jax.Array) -> jax.Array:
  """x with (L L^T) x = b for a lower factor L [..., n, n] (`cholesky_unrolled`'s) and b
  [..., n]: forward substitution L y = b, then back substitution L^T x = y, on scalars."""
  n = factor.shape[-1]
  if b.shape[-1] != n:
    raise ValueError(f"cholesky_solve_unrolled: factor {factor.shape} and b {b.shape} differ in n")
  y = [None] * n
  for i in range(n):
    y[i] = (b[..., i] - sum((factor[..., i, k] * y[k] for k in range(i)), 0.0)
            ) / factor[..., i, i]
  x = [None] * n
  for i in reversed(range(n)):
    x[i] = (y[i] - sum((factor[..., k, i] * x[k] for k in range(i + 1, n)), 0.0)
            ) / factor[..., i, i]
  return jax.numpy.stack(x, -1)


def cho_factor(a, lower=False, overwrite_a=False, check_finite=True):
  """A drop-in jax.scipy.linalg.cho_factor through `cholesky_unrolled`: (L, True) or
  (U = L^T, False), zeros in the other triangle, from the triangle it names."""
  if a.ndim != 2 or a.shape[-1] > UNROLLED_CHOLESKY_MAX_N:
    return jax.scipy.linalg.cho_factor(a, lower, overwrite_a, check_finite)
  factor = cholesky_unrolled(a if lower else a.T)
  return (factor, True) if lower else (factor.T, False)


def cho_solve(c_and_lower, b, overwrite_b=False, check_finite=True):
  """A drop-in jax.scipy.linalg.cho_solve through `cholesky_solve_unrolled`, for b [n] or
  [n, k] and a factor of either (this module's `cho_factor` or the library's)."""
  c, lower = c_and_lower
  if c.ndim != 2 or c.shape[-1] > UNROLLED_CHOLESKY_MAX_N or b.ndim not in (1, 2):
    return jax.scipy.linalg.cho_solve(c_and_lower, b, overwrite_b, check_finite)
  factor = c if lower else c.T
  if b.ndim == 1:
    return cholesky_solve_unrolled(factor, b)
  return cholesky_solve_unrolled(factor, b.T).T


class _Overlay:
  """A module's namespace with some names replaced: `names` first, every other one `base`'s."""

  def __init__(self, base, **names):
    self._base = base
    self.__dict__.update(names)

  def __getattr__(self, name):  # called only for the names not replaced
    if name == "_base":
      raise AttributeError(name)
    return getattr(self._base, name)


def _jax_with(lax: dict | None = None, linalg: dict | None = None) -> _Overlay:
  """`jax` with the given names of `jax.lax` and `jax.scipy.linalg` replaced."""
  names = {}
  if lax:
    names["lax"] = _Overlay(jax.lax, **lax)
  if linalg:
    names["scipy"] = _Overlay(jax.scipy, linalg=_Overlay(jax.scipy.linalg, **linalg))
  return _Overlay(jax, **names)


@contextlib.contextmanager
def _swapped(jax_of: dict):
  """Inside the block, each MJX module's name `jax` is the namespace `jax_of` gives it."""
  saved = {module: module.jax for module in jax_of}
  for module, namespace in jax_of.items():
    module.jax = namespace
  try:
    yield
  finally:
    for module, namespace in saved.items():
      module.jax = namespace


@contextlib.contextmanager
def patched_solver(trips: int | None, ls_unroll: int = 1, unrolled_cholesky: bool = False,
                   newton_unroll: int = 1):
  """While tracing inside this block, MJX's solver loop runs exactly `trips` masked trips
  (None: its own while loop), `newton_unroll` of them per rolled iteration (all `trips`: the
  whole solve is one straight run of code, which XLA may fuse across trips and which copies
  no loop carry between them), and its line search, a `lax.scan` over `lax.cond` of
  ls_iterations trips, is unrolled `ls_unroll` trips per rolled iteration. On a GPU each trip
  of a rolled scan is a few small kernels plus copies of its carry, once per Newton
  iteration and substep (docs/performance.md); unrolled trips are one straight run of code.
  unrolled_cholesky: MJX's solver, mass matrix and implicit integrator factor and solve with
  `cholesky_unrolled` and `cholesky_solve_unrolled` instead of jax.scipy's library calls."""
  if trips is not None and trips < 1:
    raise ValueError(f"trips must be >= 1, got {trips}")
  if ls_unroll < 1:
    raise ValueError(f"ls_unroll must be >= 1, got {ls_unroll}")
  if newton_unroll < 1 or (newton_unroll > 1 and trips is None):
    raise ValueError(f"newton_unroll must be >= 1, and 1 for the while loop (trips None); got "
                     f"{newton_unroll} with trips {trips}")
  lax = dict(while_loop=(jax.lax.while_loop if trips is None else
                         lambda c, b, x: masked_scan_loop(c, b, x, trips, newton_unroll)),
             scan=functools.partial(jax.lax.scan, unroll=ls_unroll))
  linalg = dict(cho_factor=cho_factor, cho_solve=cho_solve) if unrolled_cholesky else None
  jax_of = {_mjx_solver: _jax_with(lax, linalg)}
  if linalg:
    jax_of.update({module: _jax_with(linalg=linalg) for module in (_mjx_smooth, _mjx_forward)})
  with _swapped(jax_of):
    yield


def solve_calls(model, data) -> dict:
  """How many `lax.while_loop`s and `scipy.linalg.cho_factor` / `cho_solve` calls one trace of
  MJX's `solver.solve` makes (abstractly; nothing runs). `patched_solver` assumes exactly one
  while loop, the iteration loop, and that the Newton step factors its Hessian through those
  two names."""
  calls = {"while_loop": 0, "cho_factor": 0, "cho_solve": 0}

  def counting(name, fn):
    def counted(*args, **kwargs):
      calls[name] += 1
      return fn(*args, **kwargs)
    return counted

  counted = _jax_with(
      lax=dict(while_loop=counting("while_loop", jax.lax.while_loop)),
      linalg=dict(cho_factor=counting("cho_factor", jax.scipy.linalg.cho_factor),
                  cho_solve=counting("cho_solve", jax.scipy.linalg.cho_solve)))
  with _swapped({_mjx_solver: counted}):
    jax.eval_shape(lambda d: _mjx_solver.solve(model, d), data)
  return calls
