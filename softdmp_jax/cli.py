"""The `softdmp` command: run sweeps, list them, benchmark.

  softdmp list
  softdmp keys maze_learning   (every key a config may set: type, default, help)
  softdmp sweep sweeps/chain_eta.toml [--set qvi.gamma=0.95] [--out results]
  softdmp sweep umaze tmaze three_room   (the three maze grids as one batch of agents)
  softdmp redraw results/umaze [--smooth 20]   (a maze sweep's summary and figures, again)
  softdmp table results/umaze results/tmaze [--out t.md]   (markdown: configurations, claims)
  softdmp sweep umaze --set learning.first_seed=5 --out more   (seeds 5.. of the same grid)
  softdmp merge results/umaze more/umaze --out merged/umaze   (one 10-seed folder)
  softdmp merge results_dqn/umaze results_sql/umaze --out both/umaze   (one grid of both runs)
  softdmp bench tabular [--quick]
  softdmp render umaze [--rollout 500]
  softdmp bench env [--quick]
  softdmp bench agents [--quick] [--agents 85]
  softdmp --coordinator HOST:PORT --num-processes N --process-id I sweep umaze  (or --distributed)
"""
from __future__ import annotations

import argparse
import math
import sys

from softdmp_jax.spec import KINDS
from softdmp_jax.deep.networks import CONVS
from softdmp_jax.envs.solvers import SOLVERS


def _cmd_list(args) -> int:
  from softdmp_jax.config import SWEEP_DIR, ConfigError, load_config

  # sweeps/ and its folders (sweeps/fig7/: the pre-registered grids), named as `sweep` takes them
  for path in sorted(SWEEP_DIR.rglob("*.toml"), key=lambda p: (len(p.parts), p)):
    try:
      cfg = load_config(path)
      desc = cfg["experiment"]["description"]
      kind = cfg["experiment"]["kind"]
    except ConfigError as err:
      kind, desc = "invalid", str(err)
    name = path.relative_to(SWEEP_DIR).with_suffix("").as_posix()
    print(f"{name:24s} {kind:18s} {desc}")
  return 0


def _cmd_keys(args) -> int:
  from softdmp_jax.config import EXTENDS, run_schema, schemas

  kinds = [args.kind] if args.kind else sorted(schemas())
  for kind in kinds:
    sections = dict(schemas()[kind])
    sections["experiment"] = {**sections["experiment"], "extends": EXTENDS}
    if kind != "qvi":
      sections["[run]"] = run_schema()  # printed as [[run]]
    for section, keys in sections.items():
      print(f"{kind}: [{section}]")
      for name, key in keys.items():
        default = "-" if key.default is None else repr(key.default)
        print(f"  {name:22s} {key.kind:6s} {default:28s} {key.doc}")
  return 0


def _cmd_sweep(args) -> int:
  from softdmp_jax.config import ConfigError, load_spec, parse_methods
  from softdmp_jax.envs.layout import LayoutError
  from softdmp_jax.tabular.mdp import MazeFormatError

  try:  # prepare: every config and input checked, before anything compiles
    methods = parse_methods(args.methods)
    specs = [load_spec(c, args.set or [], methods) for c in args.config]
    from softdmp_jax.sweeps import prepare

    plan = prepare(specs, args.out)
  except (ConfigError, MazeFormatError, LayoutError, FileNotFoundError) as err:
    print(f"softdmp: {err}", file=sys.stderr)
    return 2
  if args.dry_run:
    import json

    cfgs = [s.resolved for s in specs]
    print(json.dumps(cfgs[0] if len(cfgs) == 1 else cfgs, indent=2, default=str))
    if plan.specs[0].deep:
      from softdmp_jax.deep.sweep import grid_state_bytes
      from softdmp_jax.parallel import fits_h100

      state = grid_state_bytes(plan.specs, plan.tasks)
      agents = sum(len(s.runs) * s.seeds.count for s in plan.specs)
      print(f"state of the grid: {state / 2**30:.1f} GiB on one device ({state / agents / 1e6:.1f}"
            f" MB per agent, {agents} agents): "
            + ("fits" if fits_h100(state) else "does not fit") + " an 80 GB H100",
            file=sys.stderr)  # stdout stays the config's JSON
    return 0
  from softdmp_jax.checkpoint import CheckpointError
  from softdmp_jax.parallel import DeviceMemoryError
  from softdmp_jax.sweeps import execute

  try:  # train and report
    outs = execute(plan, progress=not args.no_progress, resume=args.resume)
  except KeyboardInterrupt:
    print("softdmp: interrupted", file=sys.stderr)
    return 130
  except (CheckpointError, DeviceMemoryError) as err:
    print(f"softdmp: {err}", file=sys.stderr)
    return 2
  print(f"results: {', '.join(map(str, outs))}")
  return 0


def _cmd_redraw(args) -> int:
  if args.smooth is not None and args.smooth < 1:
    print(f"softdmp: --smooth must be a positive integer, got {args.smooth}", file=sys.stderr)
    return 2
  from softdmp_jax.envs.layout import LayoutError

  try:
    from softdmp_jax.sweeps import redraw

    for folder in args.folder:
      redraw(folder, smooth=args.smooth)
  except (FileNotFoundError, ValueError, LayoutError) as err:
    print(f"softdmp: {err}", file=sys.stderr)
    return 2
  return 0


def _cmd_table(args) -> int:
  from softdmp_jax.analysis.tables import TableError, paired_table, tables
  from softdmp_jax.config import ConfigError, parse_methods

  try:
    if args.command == "compare":
      text = paired_table(args.a, args.b, parse_methods(args.methods))
    else:
      text = tables(args.folder)
  except (TableError, ConfigError) as err:
    print(f"softdmp: {err}", file=sys.stderr)
    return 2
  if args.out:
    from softdmp_jax.results import atomic_write_bytes
    import pathlib

    atomic_write_bytes(pathlib.Path(args.out), text.encode())
    print(f"wrote {args.out}")
  else:
    print(text, end="")
  return 0


def _cmd_merge(args) -> int:
  from softdmp_jax.envs.layout import LayoutError
  from softdmp_jax.merge import merge, parse_seed_range

  try:
    merge(args.folder, args.out, seeds=args.seeds and parse_seed_range(args.seeds),
          runs=args.run)
  except (FileNotFoundError, ValueError, LayoutError) as err:  # MergeError, bad JSON: ValueError
    print(f"softdmp: {err}", file=sys.stderr)
    return 2
  return 0


def _cmd_inspect(args) -> int:
  from softdmp_jax.checkpoint import CheckpointError
  from softdmp_jax.envs.layout import LayoutError

  try:  # a ConfigError is a ValueError
    from softdmp_jax.config import saved_spec
    from softdmp_jax.deep.inspect import inspect, saved_configs

    for folder in args.folder:
      where = f"{folder}/checkpoint/config.json"
      inspect(folder, [saved_spec(c, where) for c in saved_configs(folder)])
  except (FileNotFoundError, ValueError, LayoutError, CheckpointError) as err:
    print(f"softdmp: {err}", file=sys.stderr)
    return 2
  return 0


def _cmd_rollout(args) -> int:
  import json
  import pathlib

  from softdmp_jax.config import ConfigError, saved_spec
  from softdmp_jax.envs.layout import LayoutError

  for flag, value in (("--steps", args.steps), ("--frame-every", args.frame_every)):
    if value < 1:
      print(f"softdmp: {flag} must be a positive integer, got {value}", file=sys.stderr)
      return 2
  try:
    from softdmp_jax.deep.rollout import RolloutError, report_rollouts, rollout_agent

    where = pathlib.Path(args.folder) / "config.json"
    if not where.is_file():
      raise RolloutError(f"{args.folder}: no config.json (not a results folder)")
    spec = saved_spec(json.loads(where.read_text()), str(where))
    if spec.kind != "maze_learning":
      raise RolloutError(f"{args.folder}: a {spec.kind} sweep; rollouts are of maze agents")
    if args.report:
      if args.run is not None or args.out is not None:
        raise RolloutError("--report picks its agents and names their files: drop --run and "
                           "--out")
      report_rollouts(args.folder, spec, args.steps, args.keep_params, args.fps,
                      every=args.frame_every)
    elif args.run is None:
      raise RolloutError("name the agent with --run LABEL [--seed J], or use --report")
    else:
      if args.keep_params:
        raise RolloutError("--keep-params goes with --report")
      rollout_agent(args.folder, spec, args.run, args.seed, args.steps, args.out, args.fps,
                    every=args.frame_every)
  except (RolloutError, ConfigError, LayoutError) as err:
    print(f"softdmp: {err}", file=sys.stderr)
    return 2
  return 0


def _cmd_bench(args) -> int:
  for name in ("qvi_etas", "seeds", "etas", "steps", "walkers", "agents", "buffer_size",
               "grid_steps"):
    value = getattr(args, name)
    if value is not None and value < 1:
      print(f"softdmp: --{name.replace('_', '-')} must be a positive integer, got {value}",
            file=sys.stderr)
      return 2
  for name in ("batches", "ls_iterations", "robots"):  # flags that take several values
    values = getattr(args, name)
    if values is not None and None not in values and min(values) < 1:
      print(f"softdmp: --{name.replace('_', '-')} must be positive integers, got {values}",
            file=sys.stderr)
      return 2
  if args.timesteps is not None and not all(math.isfinite(t) and t > 0 for t in args.timesteps):
    print(f"softdmp: --timesteps must be positive seconds, got {args.timesteps}",
          file=sys.stderr)
    return 2
  plan = None
  if args.config:
    problem = _bench_config_problem(args)
    if problem:
      print(f"softdmp: {problem}", file=sys.stderr)
      return 2
    from softdmp_jax.config import ConfigError, load_spec
    from softdmp_jax.envs.layout import LayoutError
    from softdmp_jax.sweeps import prepare

    try:  # checked as `softdmp sweep` checks them, before anything compiles
      specs = [load_spec(c, args.set or []) for c in args.config]
      plan = prepare(specs)
    except (ConfigError, LayoutError, FileNotFoundError) as err:
      print(f"softdmp: {err}", file=sys.stderr)
      return 2
    if plan.kind != "maze_learning":
      print(f"softdmp: bench --config takes maze_learning sweeps; "
            f"{specs[0].name} is a {plan.kind} sweep", file=sys.stderr)
      return 2
  elif args.set:
    print("softdmp: --set needs --config", file=sys.stderr)
    return 2
  if args.timesteps:
    from softdmp_jax.envs.maze_env import MazeOptions
    from softdmp_jax.options import OptionError

    period = plan.specs[0].env.control_period if plan else MazeOptions().control_period
    try:
      for t in args.timesteps:
        MazeOptions(control_period=period, timestep=t)
    except OptionError as err:
      print(f"softdmp: --timesteps: {err}", file=sys.stderr)
      return 2
  if args.target == "agents":
    from softdmp_jax.bench import agents as agent_bench
    from softdmp_jax.parallel import DeviceMemoryError

    try:
      return agent_bench.main(args, plan)
    except DeviceMemoryError as err:
      print(f"softdmp: {err}", file=sys.stderr)
      return 2
  if args.target == "env":
    from softdmp_jax.bench import env as env_bench

    return env_bench.main(args, plan.specs[0] if plan else None)
  from softdmp_jax.bench import tabular as bench

  return bench.main(args)


def _bench_config_problem(args) -> str | None:
  """Why `bench --config` cannot take these flags (the config fixes what they set), if so."""
  if args.target == "tabular":
    return "bench tabular has no --config"
  if args.target == "env" and len(args.config) > 1:
    return "bench env --config takes one sweep"
  fixed = {"--agents": args.agents, "--buffer-size": args.buffer_size,
           "--quick": args.quick or None, "--maze": args.maze, "--robots": args.robots}
  given = [flag for flag, value in fixed.items() if value is not None]
  if given:
    return (f"{', '.join(given)} cannot go with --config, which sets them (override a "
            f"config value with --set, e.g. --set learning.seeds=2)")
  return None


def _cmd_render(args) -> int:
  from softdmp_jax.envs.layout import LayoutError

  try:
    from softdmp_jax.envs.render import render

    out = args.out or f"results/render/{args.maze}.png"
    path = render(args.maze, out, rollout_steps=args.rollout, seed=args.seed,
                  image_size=(args.height, args.width))
  except (LayoutError, FileNotFoundError, ValueError, TypeError) as err:
    print(f"softdmp: {err}", file=sys.stderr)
    return 2
  print(f"wrote {path}")
  return 0


def build_parser() -> argparse.ArgumentParser:
  p = argparse.ArgumentParser(prog="softdmp", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--devices", type=int, default=None,
                 help="CPU only: host devices to expose (default: one per core)")
  g = p.add_argument_group("several processes (hosts, or one per GPU): softdmp_jax/distributed.py")
  g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                 help="address of process 0's coordinator")
  g.add_argument("--num-processes", type=int, default=None, help="processes in the run")
  g.add_argument("--process-id", type=int, default=None, help="this process, 0-based")
  g.add_argument("--distributed", action="store_true",
                 help="read the three from the cluster's environment (SLURM, Open MPI)")
  sub = p.add_subparsers(dest="command", required=True)

  sp = sub.add_parser("list", help="list the shipped sweep configs")
  sp.set_defaults(fn=_cmd_list)

  sp = sub.add_parser("keys", help="every key a sweep config may set, with its default")
  sp.add_argument("kind", nargs="?", choices=KINDS,
                  help="one experiment kind (default: all)")
  sp.set_defaults(fn=_cmd_keys)

  sp = sub.add_parser("sweep", help="run a sweep config (several maze sweeps: as one program)")
  sp.add_argument("config", nargs="+",
                  help="a TOML file, or the name of one in sweeps/; several maze-learning "
                  "configs that differ only in maze and per-agent hyperparameters train as "
                  "one batch of agents (umaze tmaze three_room), each into its own folder")
  sp.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                  help="override a config value (TOML syntax), repeatable")
  sp.add_argument("--methods", metavar="M[,M...]",
                  help="run only the configurations of these methods (dmp,softdmp_one)")
  sp.add_argument("--out", default="results", help="results root (default: results/)")
  sp.add_argument("--no-progress", action="store_true", help="no progress bars")
  sp.add_argument("--dry-run", action="store_true",
                  help="validate and print the config, and a maze grid's state size")
  sp.add_argument("--resume", action="store_true",
                  help="continue from the newest checkpoint (a finished sweep is not rerun)")
  sp.set_defaults(fn=_cmd_sweep)

  sp = sub.add_parser("redraw", help="a maze sweep's summary.csv and figures, from its files")
  sp.add_argument("folder", nargs="+", help="results folder(s) of maze sweeps (results/umaze)")
  sp.add_argument("--smooth", type=int, default=None,
                  help="moving-average window of the learning curves (default: the sweep's)")
  sp.set_defaults(fn=_cmd_redraw)

  sp = sub.add_parser("table", help="markdown tables of finished maze sweeps: each one's "
                      "configurations (summary.csv), then the paper's claims across them "
                      "(claims.csv)")
  sp.add_argument("folder", nargs="+", help="results folders of maze sweeps (results/umaze)")
  sp.add_argument("--out", default=None, help="write the tables to this file (default: print)")
  sp.set_defaults(fn=_cmd_table)

  sp = sub.add_parser("compare", help="two finished maze sweeps of one root seed, paired by "
                      "seed: per configuration both ran, the difference of its agents' "
                      "success, steps and collisions, with intervals and Holm's p-values, "
                      "each side's agents at 0 success, and the settings A and B differ in")
  # two positionals, not nargs=2 with a tuple metavar, which argparse's help cannot print
  sp.add_argument("a", metavar="A", help="a results folder (A - B is reported)")
  sp.add_argument("b", metavar="B", help="the results folder it is paired with")
  sp.add_argument("--methods", metavar="M[,M...]",
                  help="compare only these methods' configurations (dqn,sql); Holm's "
                  "correction runs over the configurations compared")
  sp.add_argument("--out", default=None, help="write the table to this file (default: print)")
  sp.set_defaults(fn=_cmd_table)

  sp = sub.add_parser("merge", help="one results folder from finished maze sweeps: each "
                      "configuration's consecutive seed ranges (learning.first_seed), then "
                      "the configurations ([[run]]) of one program side by side")
  sp.add_argument("folder", nargs="+", help="results folders (results/umaze results5/umaze)")
  sp.add_argument("--out", required=True, help="the merged folder (new or empty)")
  sp.add_argument("--seeds", default=None, metavar="LO..HI",
                  help="only these seeds of each configuration (0..4: the first five)")
  sp.add_argument("--run", action="append", default=None, metavar="LABEL",
                  help="only this configuration (a [[run]] label; repeat for more, in order)")
  sp.set_defaults(fn=_cmd_merge)

  sp = sub.add_parser("rollout", help="an animation of one trained maze agent from a results "
                      "folder (its params.npz): the path on the map, camera and lidar")
  sp.add_argument("folder", help="a maze sweep's results folder (results/umaze)")
  sp.add_argument("--run", default=None, metavar="LABEL", help="the configuration's label")
  sp.add_argument("--seed", type=int, default=0, help="the agent's seed (default 0)")
  sp.add_argument("--steps", type=int, default=300, help="control steps to roll out")
  sp.add_argument("--out", default=None, help="GIF or MP4 path (default "
                  "FOLDER/rollouts/LABEL_seedJ.gif)")
  sp.add_argument("--fps", type=int, default=10, help="frames per second")
  sp.add_argument("--frame-every", type=int, default=1, metavar="K", help="draw every K-th "
                  "control step and the last (smaller files for long episodes; the CSV trace "
                  "keeps every step)")
  sp.add_argument("--report", action="store_true", help="instead of --run: the first episode "
                  "of the agents a report shows (the best configuration's and the best "
                  "softDMP's median-seed agent), into FOLDER/rollouts/")
  sp.add_argument("--keep-params", action="store_true", help="with --report: then keep only "
                  "those agents' parameters in params.npz (for a folder to commit)")
  sp.set_defaults(fn=_cmd_rollout)

  sp = sub.add_parser("inspect", help="a maze sweep's agents at the walls, from its kept "
                      "checkpoint (learning.keep_checkpoint=true): walls.csv")
  sp.add_argument("folder", nargs="+", help="results folder(s) holding a checkpoint/")
  sp.set_defaults(fn=_cmd_inspect)

  sp = sub.add_parser("render", help="draw a robot maze: map, camera frame, lidar scan")
  sp.add_argument("maze", help="umaze, tmaze, three_room, or a layout file")
  sp.add_argument("--rollout", type=int, default=0, metavar="STEPS",
                  help="also draw a random-policy rollout of this many control steps")
  sp.add_argument("--seed", type=int, default=0)
  sp.add_argument("--height", type=int, default=96, help="camera frame height (pixels)")
  sp.add_argument("--width", type=int, default=128, help="camera frame width (pixels)")
  sp.add_argument("--out", default=None, help="PNG path (default results/render/MAZE.png)")
  sp.set_defaults(fn=_cmd_render)

  sp = sub.add_parser("bench", help="benchmarks (numbers for docs/performance.md)")
  sp.add_argument("target", choices=["tabular", "env", "agents"])
  sp.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
  sp.add_argument("--out", default=None, help="write the results as JSON here")
  sp.add_argument("--qvi-etas", type=int, default=None, help="etas of the QVI benchmark")
  sp.add_argument("--seeds", type=int, default=None, help="seeds of the learning grid")
  sp.add_argument("--etas", type=int, default=None, help="etas of the learning grid")
  sp.add_argument("--steps", type=int, default=None, help="steps per agent or env")
  sp.add_argument("--maze", default=None, help="env: the maze to time (default umaze)")
  sp.add_argument("--batches", type=int, nargs="+", default=None, help="env: batch sizes")
  sp.add_argument("--random-walk", action="store_true",
                  help="env: also measure how often a random walk finds the goal")
  sp.add_argument("--walkers", type=int, default=256, help="env: random-walk episodes per maze")
  sp.add_argument("--agents", type=int, default=None, help="agents: batch of agents")
  sp.add_argument("--buffer-size", type=int, default=None,
                  help="agents: transitions per replay buffer (default 10,000; does the step's "
                       "time depend on the buffers' size?)")
  sp.add_argument("--conv", nargs="+", default=None, choices=CONVS,
                  help="agents: convolution implementations to time (default auto: patches "
                       "on GPUs, lax elsewhere); the first is reported, the others are "
                       "baselines")
  sp.add_argument("--solver", nargs="+", default=None, choices=list(SOLVERS),
                  help="env, agents: physics-solver presets to time (default: MazeOptions', "
                       "or the --config's), the first reported and the others its baselines "
                       "(envs.solvers.SOLVERS)")
  sp.add_argument("--config", nargs="+", default=None, metavar="SWEEP",
                  help="agents: time the program of these maze sweeps run as one batch "
                       "(their env, agents, network, buffers, robots) instead of the "
                       "benchmark's own; env: the maze and task of the first one's [env]")
  sp.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                  help="with --config: override a config value, as `softdmp sweep --set`")
  sp.add_argument("--ls-iterations", nargs="+", type=int, default=[None],
                  help="agents: physics line-search caps to time (MuJoCo's default: 50); env "
                       "--accuracy: the caps to check (default 20 8 5)")
  sp.add_argument("--timesteps", nargs="+", type=float, default=None,
                  help="agents: physics timesteps to time (MazeOptions.timestep; the control "
                       "period must be a multiple); env --accuracy: the timesteps to check "
                       "against the C engine at the task's own")
  sp.add_argument("--accuracy", action="store_true",
                  help="env: also check the physics against MuJoCo's C engine on wall-pressing "
                       "paths, for each --solver preset and --ls-iterations cap")
  sp.add_argument("--robots", nargs="+", type=int, default=None,
                  help="agents: robots per agent to time (learning.robots; 1 is the paper's)")
  sp.add_argument("--breakdown", action="store_true",
                  help="agents: also time the parts of a step (physics, act, learn) apart")
  sp.add_argument("--profile", default=None, metavar="DIR",
                  help="agents: trace one more chunk into DIR and print its slowest kernels; "
                       "env: the same for the first solver's largest lidar-only batch")
  sp.add_argument("--grid-steps", type=int, default=None,
                  help="agents: steps per agent of the full-grid estimate (default: the "
                  "config's learning.n_steps with --config, else 100000)")
  sp.set_defaults(fn=_cmd_bench)
  return p


def main(argv=None) -> int:
  args = build_parser().parse_args(argv)
  from softdmp_jax import distributed
  from softdmp_jax.parallel import claim_gpu_memory, use_all_cpu_cores

  use_all_cpu_cores(args.devices)  # before JAX starts a backend
  claim_gpu_memory()
  try:  # checks the flags before JAX starts
    distributed.initialize(args.coordinator, args.num_processes, args.process_id,
                           auto=args.distributed)
  except distributed.DistributedError as err:
    print(f"softdmp: {err}", file=sys.stderr)
    return 2
  return args.fn(args)


if __name__ == "__main__":
  sys.exit(main())
