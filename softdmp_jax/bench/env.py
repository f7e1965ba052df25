"""`softdmp bench env`: env-steps/s of the MJX mazes against batch size, lidar only and lidar +
camera, with compile time and memory per env; and how often a random walk finds the goal.

Each timing runs `steps` control steps of random actions inside one jitted `lax.scan` over a
`vmap`ped batch (auto-resets included) and takes the best of two runs after compilation.
The paper's simulator is real-time Gazebo: about 5 control steps per second per robot.
"""
from __future__ import annotations

import dataclasses
import datetime as dt
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from softdmp_jax import results
from softdmp_jax.envs.maze_env import make_env
from softdmp_jax.envs.solvers import PHYSICS_KEYS, SOLVERS

GAZEBO_STEPS_PER_S = 5.0  # one robot, real time, 0.2 s per control step


def _tree_bytes(tree) -> int:
  return int(sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree)))


def measure(env, batch: int, steps: int, seed: int = 0, profile_dir=None) -> dict:
  """Env-steps/s of `batch` robots for `steps` control steps under random actions.
  profile_dir: also trace one more run there and add its slowest kernels ("profile")."""
  env.check_batch(batch)
  reset = jax.jit(jax.vmap(env.reset))

  def run(state, key):
    def body(carry, k):
      s = carry
      a = jax.random.randint(k, (batch,), 0, env.num_actions)
      s = jax.vmap(env.step)(s, a)
      return s, (s.done, s.truncated)
    state, ends = jax.lax.scan(body, state, jax.random.split(key, steps))
    return state, ends

  state = reset(jax.random.split(jax.random.key(seed), batch))
  t = time.perf_counter()
  compiled = jax.jit(run).lower(state, jax.random.key(1)).compile()
  compile_s = time.perf_counter() - t
  best = float("inf")
  for i in range(2):
    t = time.perf_counter()
    out = compiled(state, jax.random.key(2 + i))
    jax.block_until_ready(out)
    best = min(best, time.perf_counter() - t)
  mem = compiled.memory_analysis()
  temp = getattr(mem, "temp_size_in_bytes", None) if mem is not None else None
  state_bytes = _tree_bytes(state)
  profile = None
  if profile_dir is not None:
    from softdmp_jax.bench import profiling

    profiling.trace(lambda: compiled(state, jax.random.key(9)), profile_dir)
    views = profiling.top_kernels(profile_dir, n=30)
    print(profiling.format_table(views, per=steps), flush=True)
    profile = {"steps": steps, "views": views}
  return {"profile": profile, "batch": batch, "steps": steps, "compile_s": compile_s,
          "run_s": best,
          "env_steps_per_s": batch * steps / best, "state_bytes_per_env": state_bytes / batch,
          "temp_bytes_per_env": (temp / batch) if temp else None,
          "vs_gazebo_per_robot": batch * steps / best / GAZEBO_STEPS_PER_S}


def random_walk_success(maze: str, batch: int, caps=(500, 1000, 2000), seed: int = 0) -> dict:
  """Fraction of uniformly random episodes that reach the goal within each step cap (one run
  with the largest cap, recording when each first episode ends at the goal)."""
  horizon = max(caps)
  env = make_env(maze, image_size=None, obs_keys=("lidar",), max_episode_steps=horizon)

  def run(key):
    k0, k1 = jax.random.split(key)
    state = jax.vmap(env.reset)(jax.random.split(k0, batch))

    def body(carry, k):
      s, t, first_goal = carry
      s = jax.vmap(env.step)(s, jax.random.randint(k, (batch,), 0, env.num_actions))
      first_goal = jnp.where((first_goal < 0) & s.done, t + 1, first_goal)
      return (s, t + 1, first_goal), None

    init = (state, jnp.asarray(0), jnp.full(batch, -1))
    (_, _, first_goal), _ = jax.lax.scan(body, init, jax.random.split(k1, horizon))
    return first_goal

  first = np.asarray(jax.jit(run)(jax.random.key(seed)))
  return {"maze": maze, "episodes": batch,
          "success_within": {str(c): float(np.mean((first > 0) & (first <= c))) for c in caps}}


def task_horizon(maze: str, gamma=(0.9, 0.99), **options) -> dict:
  """How far the goal is in control steps and what its reward is worth at the start: the
  shortest path (`shortest_path`, clearance the chassis radius) over the distance one control
  step drives, and goal_reward * gamma^steps for each gamma."""
  from softdmp_jax.envs.layout import ROBOT, load_layout, shortest_path
  from softdmp_jax.envs.maze_env import MazeOptions

  o = MazeOptions(**options)
  layout = load_layout(maze)
  metres = shortest_path(layout, ROBOT["collision_radius"], o.goal_reach)
  steps = metres / (o.linear_velocity * o.control_period)
  return {"maze": maze, "path_m": metres, "steps": steps, "max_episode_steps": o.max_episode_steps,
          "goal_value_at_start": {str(g): o.goal_reward * g ** steps for g in gamma}}


def solver_accuracy(maze: str, caps, n_paths: int = 8, task: dict | None = None,
                    timesteps=(None,), solvers=("default",)) -> list[dict]:
  """How far float32 MJX drifts with each line-search cap in `caps` and physics timestep in
  `timesteps` (None: the task's; the other solver settings the defaults, or `task`'s), on
  `n_paths` wall-pressing paths of 320 control steps, for each preset of `solvers`
  (envs.solvers.SOLVERS): the max |qpos| error per path, after
  each control step, against the float64 C engine and against MJX at MuJoCo's own settings
  (both at the task's timestep), and the fraction of steps whose collision flag agrees with
  the C engine's contacts. task: MazeOptions keywords (a config's speed and control period)."""
  from softdmp_jax.envs import reference

  kw = {**(task or {}), **dict(image_size=None, obs_keys=("lidar",), start_noise_xy=0.0,
                               start_noise_heading=0.0, max_episode_steps=2000)}
  base = make_env(maze, **kw)
  # its mj_model is the C reference's
  mujoco_env = make_env(maze, **{**kw, **SOLVERS["mujoco"]})
  paths = reference.wall_pressing_paths(n_paths)
  qpos0 = np.asarray(jax.jit(base.reset)(jax.random.key(0)).data.qpos, np.float64)
  c_ref = [reference.c_rollout(base, qpos0, p, mujoco_env.mj_model) for p in paths]
  at_mujoco = reference.mjx_roller(mujoco_env)
  mjx_ref = [np.asarray(at_mujoco(p).data.qpos) for p in paths]
  rows = []
  for solver, timestep, cap in [(s, dt_, c) for s in solvers for dt_ in timesteps
                                for c in caps]:
    physics = {**SOLVERS[solver], "ls_iterations": cap,
               **({} if timestep is None else {"timestep": timestep})}
    env = make_env(maze, **{**kw, **physics})
    roll = reference.mjx_roller(env)
    row = {"maze": maze, "solver": solver, "ls_iterations": cap, "timestep": env.options.timestep,
           "reference_timestep": base.options.timestep, "vs_c": [], "vs_mjx_mujoco": [],
           "flag_agree": []}
    for p, (c_q, c_contact), m_q in zip(paths, c_ref, mjx_ref):
      out = roll(p)
      q = np.asarray(out.data.qpos)
      row["vs_c"].append(float(np.abs(q - c_q).max()))
      row["vs_mjx_mujoco"].append(float(np.abs(q - m_q).max()))
      row["flag_agree"].append(float(np.mean(np.asarray(out.info["collision"]) == c_contact)))
    print(f"  {solver}, timestep {env.options.timestep:g} s, line-search cap {cap:3d}: max "
          f"|qpos| error "
          f"vs C {max(row['vs_c']):.2e}, vs MJX at "
          f"MuJoCo's settings {max(row['vs_mjx_mujoco']):.2e} (per path: "
          f"{', '.join(f'{v:.1e}' for v in row['vs_mjx_mujoco'])}); collision flag agrees with "
          f"C in {100 * min(row['flag_agree']):.1f}-{100 * max(row['flag_agree']):.1f}% of steps",
          flush=True)
    rows.append(row)
  return rows


def config_task(spec) -> dict:
  """The MazeOptions keywords of a maze sweep's env (spec.Spec) but its sensors (the
  benchmark sets its own): its speed, control period, physics solver, episode length."""
  return {f.name: getattr(spec.env, f.name) for f in dataclasses.fields(spec.env)
          if f.name not in ("image_size", "obs_keys", "final_obs")}


def main(args, spec=None) -> int:
  """spec: a maze sweep (`--config`), whose maze and task the benchmark uses."""
  quick = args.quick
  started = dt.datetime.now(dt.timezone.utc)
  info = results.device_info()
  maze = spec.maze if spec else (args.maze or "umaze")
  task = config_task(spec) if spec else {}
  print(f"bench env on {info['platform']} ({info['kind']}), {started:%Y-%m-%d}: {maze}"
        + (f", the task of {spec.name}" if spec else ""))
  on_cpu = info["platform"] == "cpu"
  batches = args.batches or ([1, 64] if quick else ([1, 16, 256, 1024] if on_cpu else
                                                     [1, 256, 4096, 16384, 32768]))
  steps = args.steps or (20 if quick else 100)
  rows = []
  for sensors_name, opts in (("lidar", dict(image_size=None, obs_keys=("lidar",))),
                             ("lidar+camera32", dict(image_size=(32, 32),
                                                     obs_keys=("lidar", "image")))):
    for solver in args.solver or ["default"]:  # the first is reported, the rest baselines
      env = make_env(maze, **{**task, **opts, **SOLVERS[solver]})
      for b in batches:
        # the reported physics' largest lidar batch is the one traced
        traced = (args.profile and sensors_name == "lidar" and b == batches[-1]
                  and solver == (args.solver or ["default"])[0])
        r = measure(env, b, steps, profile_dir=args.profile if traced else None)
        r["sensors"], r["solver"] = sensors_name, solver
        r["physics"] = {k: getattr(env.options, k) for k in PHYSICS_KEYS}
        base = next((x for x in rows if x["sensors"] == sensors_name and x["batch"] == b), None)
        if base is not None:
          r["vs_first_solver"] = r["env_steps_per_s"] / base["env_steps_per_s"]
        rows.append(r)
        ratio = (f"; {r['vs_first_solver']:.2f}x the throughput of {base['solver']}"
                 if base is not None else "")
        print(f"  {sensors_name:15s} {solver:8s} batch {b:6d}: {r['env_steps_per_s']:12.0f} "
              f"env-steps/s (compile {r['compile_s']:.1f} s, state "
              f"{r['state_bytes_per_env'] / 1e3:.1f} kB/env){ratio}", flush=True)
  report = {"date": f"{started:%Y-%m-%d}", "device": info, "maze": maze,
            "config": spec.name if spec else None, "task": task, "rows": rows}
  if args.random_walk:
    caps = (50, 100) if quick else (500, 1000, 2000)
    report["random_walk"] = [random_walk_success(m, 16 if quick else args.walkers, caps)
                             for m in ("umaze", "tmaze", "three_room")]
    for r in report["random_walk"]:
      rates = ", ".join(f"{100 * v:.1f}% within {k}" for k, v in r["success_within"].items())
      print(f"  random walk {r['maze']:10s} ({r['episodes']} episodes): {rates} steps")
  if args.accuracy:
    caps = [c for c in args.ls_iterations if c is not None] or [20, 8, 5]
    report["accuracy"] = solver_accuracy(maze, caps, 2 if quick else 8, task,
                                         args.timesteps or (None,), args.solver or ("default",))
  if args.random_walk:
    report["horizon"] = [task_horizon(m, **task) for m in ("umaze", "tmaze", "three_room")]
    for r in report["horizon"]:
      worth = ", ".join(f"{v:.2g} at gamma {g}" for g, v in r["goal_value_at_start"].items())
      print(f"  shortest path {r['maze']:10s}: {r['path_m']:.2f} m = {r['steps']:.0f} control "
            f"steps; the goal's reward is worth {worth} at the start")
  print("\n| sensors | solver | batch | env-steps/s | x Gazebo (5 steps/s/robot) | compile (s) |")
  print("|---|---|---|---|---|---|")
  for r in rows:
    print(f"| {r['sensors']} | {r['solver']} | {r['batch']} | {r['env_steps_per_s']:.0f} | "
          f"{r['vs_gazebo_per_robot']:.0f}x | {r['compile_s']:.1f} |")
  if args.out:
    results.save_json(pathlib.Path(args.out), report)
    print(f"wrote {args.out}")
  return 0
