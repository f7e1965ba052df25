"""Named physics-solver presets of the mazes, importable without JAX or MuJoCo (the CLI
builds its choices from them)."""

# Named physics-solver settings for benchmarks and comparisons (`softdmp bench env --solver`):
# "default" is MazeOptions' own; "ls20" the default with a line-search cap of 20 (the cap of the
# committed fast-task grids, docs/performance.md); "previous" 100 Newton iterations, cap 20,
# tolerance 1e-8 and every chassis-wall pair a contact; "mujoco" MuJoCo's defaults (100 Newton
# iterations, 50 line-search steps, tolerance 1e-8, every chassis-wall pair a contact).
SOLVERS = {
    "default": {},
    "ls20": dict(iterations=8, ls_iterations=20, tolerance=1e-6, max_contacts=4),
    "previous": dict(iterations=100, ls_iterations=20, tolerance=1e-8, max_contacts=0),
    "mujoco": dict(iterations=100, ls_iterations=50, tolerance=1e-8, max_contacts=0),
    # the default's settings through a fixed-trip solver loop (envs.solver_patches), MuJoCo's
    # conjugate-gradient solver, and both
    "fixed": dict(solver_loop="fixed"),
    "cg": dict(solver="cg"),
    "cg_fixed": dict(solver="cg", solver_loop="fixed"),
    # the line search rolled (one trip per iteration, the default on CPUs), unrolled by 20
    # trips (the fast task's whole cap), and unrolled inside the fixed loop
    "rolled": dict(ls_unroll=1),
    "unroll": dict(ls_unroll=20),
    "fixed_unroll": dict(solver_loop="fixed", ls_unroll=20),
    # the 3x3 Cholesky factorisations written out on scalars (envs.solver_patches, the
    # default), alone and with the fixed loop and the unrolled search, and jax.scipy's calls
    # (the physics of the pre-registered grids but fast_three_room, sweeps/fig7)
    "chol": dict(cholesky="unrolled"),
    "library_chol": dict(cholesky="library"),
    "fixed_unroll_chol": dict(solver_loop="fixed", ls_unroll=20, cholesky="unrolled"),
    # and the Newton trips unrolled too: one straight run of code per substep
    "fixed_unroll_chol_newton": dict(solver_loop="fixed", ls_unroll=20, cholesky="unrolled",
                                     newton_unroll=8),
    # half the substeps: the timestep 0.04 s with MuJoCo's contacts (refsafe raises their
    # time constant to 0.08 s), and with the default step's 0.04 s kept (refsafe off)
    "dt04": dict(timestep=0.04),
    "dt04_stiff": dict(timestep=0.04, contact_timeconst=0.04),
    # fewer Newton trips of the fixed loop: its cost is per trip, converged or not
    "fixed_unroll_it4": dict(solver_loop="fixed", ls_unroll=20, iterations=4),
    "fixed_unroll_it2": dict(solver_loop="fixed", ls_unroll=20, iterations=2),
    # the default's settings stepped by MuJoCo Warp's kernels (impl = "warp", the warp extra),
    # over a config's own with JAX's loop patches undone
    "warp": dict(impl="warp", solver_loop="while", ls_unroll=0, newton_unroll=1),
}

# The MazeOptions fields that make up a run's physics, which the presets set and the
# benchmarks record beside each timing.
PHYSICS_KEYS = ("impl", "solver", "solver_loop", "newton_unroll", "iterations", "ls_iterations",
                "ls_unroll", "substep_unroll", "cholesky", "tolerance", "max_contacts",
                "contact_timeconst", "timestep")
assert all(set(p) <= set(PHYSICS_KEYS) for p in SOLVERS.values())
