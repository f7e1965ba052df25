"""`softdmp bench agents`: speed of the deep learners on one maze, per compiled program.

For each program (sql: DQN/SQL; softdmp_one: DMP/softDMP-one; softdmp_sep) a batch of
agents (default 85 = the paper's 17 configurations x 5 seeds, all in one program here to
measure the worst case) runs `steps` control steps in one jitted chunk, after a first
compiled call. Reports compile time, agent-steps/s, replay memory per agent and the wall
time a full grid of `--grid-steps` steps per agent would take. The paper's simulator is
real-time Gazebo: 0.2 s per control step per robot.
"""
from __future__ import annotations

import datetime as dt
import pathlib
import time

import jax
import jax.numpy as jnp

from softdmp_jax import results
from softdmp_jax.deep import replay as rb
from softdmp_jax.deep.agent import PROGRAMS, DeepConfig, hparams_for, make_train
from softdmp_jax.envs.maze_env import make_env

GAZEBO_STEP_S = 0.2


def measure(maze: str, program: str, agents: int, steps: int, image: int, beams: int,
            buffer_size: int) -> dict:
  env = make_env(maze, n_beams=beams, image_size=(image, image) if image else None,
                 obs_keys=("lidar", "image") if image else ("lidar",), final_obs=True)
  cfg = DeepConfig(program=program, n_steps=steps, chunk_steps=steps, buffer_size=buffer_size,
                   min_replay=min(64, buffer_size))
  trainer = make_train(env, cfg)
  method = {"sql": "sql", "softdmp_one": "softdmp_one", "softdmp_sep": "softdmp_sep"}[program]
  _, hp = hparams_for(method, eta=100.0, eta_plus=100.0, eta_minus=-100.0)
  hp = jax.tree.map(lambda x: jnp.broadcast_to(x, (agents,) + x.shape), hp)
  keys = jax.random.split(jax.random.key(0), agents)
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
  return {"maze": maze, "program": program, "agents": agents, "steps": steps, "image": image,
          "beams": beams, "buffer_size": buffer_size, "init_s": init_s, "compile_s": compile_s,
          "run_s": run_s, "agent_steps_per_s": rate, "step_ms": 1e3 * run_s / steps,
          "replay_bytes_per_agent": rb.nbytes(state.replay) / agents,
          "vs_gazebo": rate * GAZEBO_STEP_S}


def main(args) -> int:
  started = dt.datetime.now(dt.timezone.utc)
  info = results.device_info()
  quick = args.quick
  agents = args.agents or (4 if quick else 85)
  steps = args.steps or (50 if quick else 500)
  image = 8 if quick else 32
  beams = 8 if quick else 24
  buffer_size = 256 if quick else 10_000
  print(f"bench agents on {info['platform']} ({info['kind']}), {started:%Y-%m-%d}: "
        f"{args.maze}, {agents} agents, {steps} steps, camera {image}x{image}, {beams} beams")
  rows = []
  for program in PROGRAMS:
    r = measure(args.maze, program, agents, steps, image, beams, buffer_size)
    rows.append(r)
    print(f"  {program:12s}: {r['agent_steps_per_s']:10.0f} agent-steps/s "
          f"({r['step_ms']:.2f} ms per batched step), compile {r['compile_s']:.1f} s, "
          f"replay {r['replay_bytes_per_agent'] / 1e6:.1f} MB/agent")
  # The grid runs its three programs one after another, each on fewer agents than
  # measured here (30, 30, 25 of 85), so the batched step time is an upper bound.
  total = sum(r["compile_s"] + r["init_s"] + args.grid_steps * r["step_ms"] / 1e3 for r in rows)
  print(f"  one maze's grid (17 configurations x 5 seeds, {args.grid_steps} steps each, "
        f"3 programs in turn): at most about {total / 60:.1f} min")
  report = {"date": f"{started:%Y-%m-%d}", "device": info, "rows": rows,
            "grid_steps": args.grid_steps, "grid_wall_s_est": total}
  if args.out:
    results.save_json(pathlib.Path(args.out), report)
    print(f"wrote {args.out}")
  return 0
