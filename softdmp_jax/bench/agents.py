"""`softdmp bench agents`: speed of the deep learner on one maze.

A batch of agents (default 85 = the paper's 17 configurations x 5 seeds, in the grid's
proportions: 6 SQL/DQN, 6 softDMP-one/DMP and 5 softDMP-sep configurations) runs `steps`
control steps in one jitted chunk, after a first call that fills the buffers past
min_replay. Reports compile time, agent-steps/s, replay memory per agent and the wall time of
a full grid of `--grid-steps` steps per agent. The paper's simulator is real-time Gazebo:
0.2 s per control step per robot.
"""
from __future__ import annotations

import dataclasses
import datetime as dt
import functools
import pathlib
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from softdmp_jax import results
from softdmp_jax.bench import profiling
from softdmp_jax.deep import replay as rb
from softdmp_jax.deep.agent import (DeepConfig, DeepHParams, hparams_for, make_train,
                                   needs_separate_buffers, stack_hparams)
from softdmp_jax.deep.networks import resolve_conv
from softdmp_jax.envs.maze_env import make_env
from softdmp_jax.envs.solvers import PHYSICS_KEYS, SOLVERS
from softdmp_jax.parallel import check_fits

GAZEBO_STEP_S = 0.2


def grid_like(agents: int) -> DeepHParams:
  """`agents` agents split over the methods as the paper's grid is (6 : 6 : 5)."""
  kinds = np.resize(np.repeat([0, 1, 2], [6, 6, 5]), agents)
  n = [int((kinds == k).sum()) for k in range(3)]
  parts = [hparams_for("sql", eta=np.full(n[0], 100.0, np.float32)),
           hparams_for("softdmp_one", eta_plus=np.full(n[1], 100.0, np.float32),
                       eta_minus=np.full(n[1], -100.0, np.float32)),
           hparams_for("softdmp_sep", eta_plus=np.full(n[2], 100.0, np.float32),
                       eta_minus=np.full(n[2], -100.0, np.float32))]
  return stack_hparams([p for p, k in zip(parts, n) if k])


class Prepared(NamedTuple):
  """What `measure` built and ran, for `breakdown` to reuse (no second compile)."""

  env: object
  trainer: object
  hp: DeepHParams
  state: object  # after two chunks: buffers past min_replay
  chunk: object  # the compiled chunk of `steps` steps


class Setup(NamedTuple):
  """One program to time: its env, static config and agents (hyperparameters and keys), and
  what the report says it is."""

  env: object
  cfg: DeepConfig
  hp: DeepHParams
  keys: jax.Array
  info: dict


def synthetic_setup(maze: str, agents: int, steps: int, image: int, beams: int,
                    buffer_size: int, conv: str = "auto", ls_iterations: int | None = None,
                    solver: str = "default", timestep: float | None = None,
                    robots: int = 1) -> Setup:
  """The benchmark's own program: `agents` agents in the grid's proportions (`grid_like`)."""
  physics = _physics(solver, ls_iterations, timestep)
  env = make_env(maze, n_beams=beams, image_size=(image, image) if image else None,
                 obs_keys=("lidar", "image") if image else ("lidar",), final_obs=True,
                 **physics)
  cfg = DeepConfig(n_steps=steps, chunk_steps=steps, buffer_size=buffer_size,
                   min_replay=min(64, buffer_size), conv=conv, robots=robots)
  keys = jax.random.split(jax.random.key(0), agents)
  return Setup(env, cfg, grid_like(agents), keys,
               {"maze": maze, "image": image, "beams": beams, "solver": solver})


def _physics(solver: str | None, ls_iterations: int | None, timestep: float | None) -> dict:
  """MazeOptions keywords of a solver preset with a line-search cap and a timestep, if given."""
  physics = dict(SOLVERS[solver]) if solver else {}
  if ls_iterations is not None:
    physics["ls_iterations"] = ls_iterations
  if timestep is not None:
    physics["timestep"] = timestep
  return physics


def config_setup(specs: list, layouts: list, steps: int, conv: str | None = None,
                 ls_iterations: int | None = None, solver: str | None = None,
                 timestep: float | None = None) -> Setup:
  """The program of sweeps (spec.Spec) run as one batch (`softdmp sweep A B`; `layouts`: the mazes
  `sweeps.prepare` loaded for them): their env, agents,
  network, buffers and robots per agent, so that the step timed is the grid's own. Only the
  chunk is `steps` long and the modules learn from 64 transitions on (not min_replay), so
  that every timed update is live; conv, ls_iterations and a solver preset, if given,
  replace the config's."""
  from softdmp_jax.deep.sweep import build_grid

  physics = _physics(solver, ls_iterations, timestep)
  specs = [dataclasses.replace(s, env=dataclasses.replace(s.env, **physics)) for s in specs]
  grid = build_grid(specs, layouts, log=lambda *a: None)
  learner = specs[0].learner
  cfg = dataclasses.replace(learner, n_steps=steps, chunk_steps=steps,
                            min_replay=min(64, learner.buffer_size),
                            min_replay_negative=0, conv=conv or learner.conv)
  env = specs[0].env
  return Setup(grid.env, cfg, grid.hp, grid.keys,
               {"maze": grid.name, "image": env.image_size[0] if env.image_size else 0,
                "beams": env.n_beams, "solver": solver or "config"})


def measure(setup: Setup) -> tuple[dict, Prepared]:
  env, cfg, hp, keys = setup.env, setup.cfg, setup.hp, setup.keys
  agents, steps = len(keys), cfg.chunk_steps
  env.check_batch(agents * cfg.robots)
  trainer = make_train(env, cfg, separate_buffers=needs_separate_buffers(hp.learner))
  check_fits(jax.eval_shape(trainer.init, keys, hp), 1, f"{agents} agents x {cfg.robots} robots",
             "--agents or the buffer size (--set learning.buffer_size=...)")
  t = time.perf_counter()
  state = jax.jit(trainer.init)(keys, hp)
  jax.block_until_ready(state.t)
  init_s = time.perf_counter() - t
  t = time.perf_counter()
  chunk = jax.jit(trainer.chunk).lower(state, hp).compile()
  compile_s = time.perf_counter() - t
  state = chunk(state, hp)  # fill the buffers past min_replay so every update is live
  jax.block_until_ready(state.t)
  t = time.perf_counter()
  state = chunk(state, hp)
  jax.block_until_ready(state.t)
  run_s = time.perf_counter() - t
  rate = agents * steps / run_s
  o = env.options
  row = {**setup.info, "agents": agents, "steps": steps, "buffer_size": cfg.buffer_size,
         "conv": resolve_conv(cfg.conv),
         **{"physics_solver" if k == "solver" else k: getattr(o, k) for k in PHYSICS_KEYS},
         "substeps": o.substeps, "robots": cfg.robots,
         "init_s": init_s, "compile_s": compile_s,
         "run_s": run_s, "agent_steps_per_s": rate, "robot_steps_per_s": rate * cfg.robots,
         "step_ms": 1e3 * run_s / steps,
         "replay_bytes_per_agent": rb.nbytes(state.replay) / agents,
         "vs_gazebo": rate * cfg.robots * GAZEBO_STEP_S,  # real-time robots simulated
         "fingerprint": fingerprint(state)}
  return row, Prepared(env, trainer, hp, state, chunk)


def fingerprint(state) -> dict:
  """A few sums of the state after the timed chunks: two runs of one program (say, under
  other XLA flags, which must not change what it computes) give the same ones."""
  get = lambda x: np.asarray(jax.device_get(x), np.float64)
  return {"episodes": int(get(state.episodes.count).sum()),
          "loss_sum": float(get(state.loss).sum()),
          "return_sum": float(get(state.episodes.ret).sum()),
          "pose_sum": float(get(state.env.data.qpos).sum())}


def _time_loop(body, state, hp, steps: int) -> float:
  """Seconds per iteration of `body(state, hp) -> state` in a jitted fori_loop (after one
  compile-and-warm call)."""
  loop = jax.jit(lambda s, h: jax.lax.fori_loop(0, steps, lambda _, x: body(x, h), s))
  jax.block_until_ready(loop(state, hp))
  t = time.perf_counter()
  jax.block_until_ready(loop(state, hp))
  return (time.perf_counter() - t) / steps


def breakdown(row: dict, prepared: Prepared) -> dict:
  """Milliseconds per batched step of the parts of one control step of `measure`'s `row`:
  the robots' physics and sensors alone (uniform random actions; a fixed action that circles
  in free space costs a third of that on the CPU: contacts cost), the replay write alone (and a
  candidate whose scatter declares its indices unique and sorted), `act` (choose, step,
  store), `learn` (two minibatch updates), `learn` with TF32 matmuls instead of the float32
  that JAX_DEFAULT_MATMUL_PRECISION=highest asks for, and the whole step (act, learn and the
  target copy: `row`'s own timing). Each part is its own program of `steps` iterations,
  whose input state (the whole replay) is copied once per call: on a CPU with few steps that
  copy shows in every row. The parts need not add up to the whole."""
  env, trainer, hp, state, _ = prepared
  agents, steps = row["agents"], row["steps"]

  def physics(s, h):  # uniform random actions, as early in training: they meet the walls
    a = jax.random.randint(jax.random.fold_in(jax.random.key(1), s.t[0]),
                           s.env.reward.shape, 0, env.num_actions)  # [agents, robots]
    return s.replace(env=jax.vmap(jax.vmap(env.step))(s.env, a), t=s.t + 1)

  def learn_tf32(s, h):
    with jax.default_matmul_precision("tensorfloat32"):
      return jax.vmap(trainer.learn)(s, h)

  robots, k = row["robots"], state.replay.ptr.shape[-1]
  route = jnp.arange(agents)[:, None] % k == jnp.arange(k)  # [agents, buffers]
  if robots == 1:  # one transition per agent, as `act` writes it
    transition = jax.tree.map(lambda x: x[:, 0, 0], state.replay.data)
  else:  # each agent's robots' transitions, all to one buffer
    transition = jax.tree.map(lambda x: x[:, 0, :robots], state.replay.data)
    route = jnp.broadcast_to(route[:, None], (agents, robots, k))

  def store(s, h, add=rb.add):
    return s.replace(replay=jax.vmap(add)(s.replay, transition, route))

  store_hinted = lambda s, h: store(s, h, functools.partial(rb.add, hinted=True))
  parts = {"env_step": physics, "replay_add": store, "replay_add_hinted": store_hinted,
           "act": jax.vmap(trainer.act),
           "learn": jax.vmap(trainer.learn), "learn_tf32": learn_tf32}
  out = {k: row[k] for k in ("maze", "agents", "robots", "image", "beams", "buffer_size",
                              "conv", "solver", "ls_iterations", "substeps", "steps")}
  for name, body in parts.items():
    out[f"{name}_ms"] = 1e3 * _time_loop(body, state, hp, steps)
  out["whole_step_ms"] = row["step_ms"]
  for name in list(parts) + ["whole_step"]:
    print(f"  {name}: {out[f'{name}_ms']:.2f} ms per batched step of {agents}", flush=True)
  return out


def _variant(row: dict) -> str:
  """What a measured row varied, as its report names it."""
  return (f"conv={row['conv']}, solver={row['solver']} (iterations {row['iterations']}, "
          f"ls_iterations {row['ls_iterations']}, tolerance {row['tolerance']:g}, "
          f"max_contacts {row['max_contacts']}, {row['substeps']} substeps of "
          f"{row['timestep']:g} s), robots per agent {row['robots']}")


def main(args, plan=None) -> int:
  """plan: checked sweeps (`--config`, `sweeps.prepare`): time their grid's own program
  instead of the benchmark's."""
  started = dt.datetime.now(dt.timezone.utc)
  info = results.device_info()
  quick = args.quick
  steps = args.steps or (50 if quick else 500)
  if plan:
    specs = plan.specs
    variants = [(c, sol, ls, ts, None) for c in (args.conv or [None])
                for sol in (args.solver or [None]) for ls in args.ls_iterations
                for ts in args.timesteps or [None]]
    make = lambda conv, sol, ls, ts, _: config_setup(specs, plan.tasks, steps, conv, ls,
                                                      sol, ts)
    print(f"bench agents on {info['platform']} ({info['kind']}), {started:%Y-%m-%d}: the "
          f"program of {' + '.join(s.name for s in specs)}, {steps} steps")
  else:
    agents = args.agents or (4 if quick else 85)
    image = 8 if quick else 32
    beams = 8 if quick else 24
    buffer_size = args.buffer_size or (256 if quick else 10_000)
    variants = [(c, sol, ls, ts, n) for c in (args.conv or ["auto"])
                for sol in (args.solver or ["default"]) for ls in args.ls_iterations
                for ts in args.timesteps or [None] for n in args.robots or [1]]
    maze = args.maze or "umaze"
    make = lambda conv, sol, ls, ts, n: synthetic_setup(maze, agents, steps, image, beams,
                                                        buffer_size, conv, ls, sol, ts, n)
    print(f"bench agents on {info['platform']} ({info['kind']}), {started:%Y-%m-%d}: "
          f"{maze}, {agents} agents, {steps} steps, camera {image}x{image}, {beams} "
          f"beams, buffers of {buffer_size}")
  grid_steps = args.grid_steps or (plan.specs[0].learner.n_steps if plan else 100_000)
  rows, first = [], None
  # the first variant is the one reported; the others are baselines, each with its ratio
  for variant in variants:
    r, prepared = measure(make(*variant))
    if first is None and (args.breakdown or args.profile):  # kept; else freed at once
      first = prepared
    del prepared
    agents = r["agents"]
    grid_s = r["compile_s"] + r["init_s"] + grid_steps * r["step_ms"] / 1e3
    r["grid_steps"], r["grid_wall_s_est"] = grid_steps, grid_s
    ratio = (f"; {rows[0]['agent_steps_per_s'] / r['agent_steps_per_s']:.2f}x the time of "
             f"{_variant(rows[0])}") if rows else ""
    print(f"  {_variant(r)}: {r['agent_steps_per_s']:.0f} agent-steps/s "
          f"({r['step_ms']:.2f} ms per batched step; {r['vs_gazebo']:.0f}x one real-time "
          f"Gazebo robot; {r['robot_steps_per_s']:.0f} robot-steps/s), compile "
          f"{r['compile_s']:.1f} s, replay "
          f"{r['replay_bytes_per_agent'] / 1e6:.1f} MB/agent{ratio}", flush=True)
    print(f"  a grid of {agents} agents x {grid_steps} steps: about {grid_s / 60:.1f} min "
          f"({grid_s / 3600:.2f} device hours on this card)", flush=True)
    rows.append(r)
  report = {"date": f"{started:%Y-%m-%d}", "device": info, "rows": rows}
  if args.breakdown:
    print(f"  where a batched step's time goes ({_variant(rows[0])}):", flush=True)
    report["breakdown"] = breakdown(rows[0], first)
  if args.out:  # before the trace, so a failed trace keeps the timings
    results.save_json(pathlib.Path(args.out), report)
  if args.profile:
    steps_traced = rows[0]["steps"]
    print(f"  device time per batched step, by kernel ({steps_traced} steps traced, "
          f"{_variant(rows[0])}; trace in {args.profile}):", flush=True)
    profiling.trace(lambda: first.chunk(first.state, first.hp), args.profile)
    views = profiling.top_kernels(args.profile, n=30)
    print(profiling.format_table(views, per=steps_traced), flush=True)
    report["profile"] = {"steps": steps_traced, "views": views}
  if args.out:
    results.save_json(pathlib.Path(args.out), report)
    print(f"wrote {args.out}")
  return 0
