"""`softdmp rollout FOLDER --run LABEL`: watch one trained agent of a maze sweep.

The agent's final parameters come from the folder's params.npz (written by every maze sweep
beside agents.npz); its env, network and hyperparameters from the folder's config.json, as
the sweep built them. The robot then acts from its networks with its acting reading
(`learning.behaviour`) and no exploration, from the maze's start, and each control step
becomes one frame of an animation: the map with the path so far, the camera frame the
networks saw and the lidar scan. GIF through Pillow, MP4 through ffmpeg where it is
installed. Beside it a CSV traces what the agent acted on at each step: every module's Q
values and value MM_eta Q at the backup's eta, which sub-policy the hard-max weight chose, the
action, the reward and whether the robot touched a wall.
"""
from __future__ import annotations

import csv
import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from softdmp_jax import operators as ops
from softdmp_jax import plots, results
from softdmp_jax.analysis import summaries
from softdmp_jax.deep.agent import make_train
from softdmp_jax.deep.sweep import build_env, grid_hparams
from softdmp_jax.envs.layout import load_layout
from softdmp_jax.envs.render import draw_top_down
from softdmp_jax.parallel import lower_as_a_fresh_process
from softdmp_jax.policies import (acting_etas, acts_from_plus, behaviour_probs, is_maxpain,
                                  sample_action)
from softdmp_jax.spec import Spec

plt = plots.plt


class RolloutError(ValueError):
  """An agent that cannot be rolled out (no params.npz, unknown label or seed)."""


def agent_index(spec: Spec, label: str, seed: int) -> int:
  """The agent's position in the sweep's batch: runs in order, seeds within a run."""
  labels = spec.labels
  if label not in labels:
    raise RolloutError(f"{spec.name}: no configuration {label!r}; its runs: "
                       + ", ".join(repr(x) for x in labels))
  first, count = spec.seeds.first, spec.seeds.count
  if not first <= seed < first + count:
    raise RolloutError(f"{spec.name}: seed {seed} is not among its seeds "
                       f"{first}..{first + count - 1}")
  return labels.index(label) * count + seed - first


def load_agent_params(folder, index: int) -> dict:
  """One agent's parameter tree (module axis first) from folder/params.npz."""
  import flax

  path = pathlib.Path(folder) / "params.npz"
  if not path.is_file():
    raise RolloutError(f"{folder}: no params.npz (a finished maze sweep writes one)")
  with np.load(path) as f:
    rows = results.params_rows(f)
    if rows is not None and index not in rows:
      raise RolloutError(f"{path} keeps only the parameters of the agents its report shows "
                         f"(batch positions {sorted(rows)}), not agent {index}")
    row = index if rows is None else rows[index]
    flat = {k.removeprefix(results.PARAMS_PREFIX): f[k][row] for k in f.files
            if k.startswith(results.PARAMS_PREFIX)}
  return flax.traverse_util.unflatten_dict(flat, sep="/")


_PROGRAMS: dict = {}  # (spec, maze layout) -> _build's (env, reset, run_all), the newest few


def _program(spec: Spec):
  """The env and the jitted reset and rollout of `spec`'s agents, built once per sweep and
  maze layout (read again each call: a maze file edited since builds anew): the agent enters
  as arguments, not constants, so one traced and compiled program serves every agent of a
  sweep (and, through JAX's persistent cache, every later rollout of it, as the program is
  lowered as a fresh process would lower it)."""
  layout = load_layout(spec.maze)
  key = (spec, tuple(v.tobytes() if isinstance(v, np.ndarray) else v
                     for v in dataclasses.astuple(layout)))
  if key not in _PROGRAMS:
    while len(_PROGRAMS) >= 4:
      _PROGRAMS.pop(next(iter(_PROGRAMS)))
    _PROGRAMS[key] = _build(spec, layout)
  return _PROGRAMS[key]


def _build(spec: Spec, layout):
  lower_as_a_fresh_process()
  env = build_env(spec, [layout])
  net = make_train(env, spec.learner).network

  def run_all(params, hp, eta_act, start, keys):
    def body(state, key):
      q = jax.vmap(net.apply, (0, None))(params, state.obs)
      u = jax.random.uniform(key, (2,))
      a = sample_action(behaviour_probs(hp.learner, q, hp, eta_act), 0.0, u[0], u[1])
      nxt = env.step(state, a)
      goal = nxt.info["episode_metrics"]["success"]
      return nxt, (nxt.data.qpos, nxt.obs, a, nxt.reward, nxt.done | nxt.truncated, goal, q,
                   nxt.info["collision"])
    return jax.lax.scan(body, start, keys)[1]

  return env, jax.jit(env.reset), jax.jit(run_all)


MODULE_NAMES = {False: ("q",), True: ("q_plus", "q_minus")}
STEP_KEYS = ("action", "reward", "ended", "goal", "collision", "q", "v", "from_plus")


def rollout(spec: Spec, params: dict, index: int, steps: int, seed: int = 0,
            episodes_done: int = 0) -> dict:
  """`steps` control steps of agent `index` of the sweep from the maze's start (the
  boltzmann reading at the temperature its `episodes_done` episodes had lowered it to): per step
  (and the start) the pose qpos [steps + 1, 3], the observations, and per step the action,
  reward, whether an episode ended there (the env then resets, as in training), whether
  it ended at the goal, whether the robot touched a wall, and the module values the agent
  acted on: q [steps, modules, actions], v = MM_eta q at the backup's etas [steps, modules]
  and, for the MaxPain methods, from_plus (the hard-max weight: 1 where pi+ acted)."""
  env, reset, run_all = _program(spec)
  run = spec.runs[index // spec.seeds.count]
  hp = jax.tree.map(lambda x: x[0], grid_hparams((run,), 1, spec.defaults))
  eta_act = acting_etas(hp.behaviour, hp.eta, hp.tau0 / (1.0 + episodes_done * hp.tau_k))
  k_reset, k_act = jax.random.split(jax.random.key(seed))
  start = reset(k_reset)
  qpos, obs, action, reward, ended, goal, q, collision = run_all(
      params, hp, eta_act, start, jax.random.split(k_act, steps))
  cat = lambda a, b: np.concatenate([np.asarray(a)[None], np.asarray(b)])
  q_m = jnp.moveaxis(q, 0, -1)  # [modules, actions, steps]: the policies' agents-trailing layout
  v = np.asarray(ops.mellowmax(q_m, hp.eta.reshape(-1, 1), axis=1)).T
  maxpain = is_maxpain(run.method)
  from_plus = np.asarray(acts_from_plus(q_m, hp)) if maxpain else None
  modules = MODULE_NAMES[maxpain]  # a one-module learner's second is unused
  n = len(modules)
  return {"env": env, "qpos": cat(start.data.qpos, qpos),
          "obs": jax.tree.map(cat, start.obs, obs), "action": np.asarray(action),
          "reward": np.asarray(reward), "ended": np.asarray(ended),
          "goal": np.asarray(ended) & np.asarray(goal), "collision": np.asarray(collision),
          "q": np.asarray(q)[:, :n], "v": v[:, :n], "from_plus": from_plus, "modules": modules}


def write_trace(roll: dict, out) -> pathlib.Path:
  """The rollout's steps as CSV: step, action, reward, collision, episode_end, goal,
  from_plus (MaxPain), then per module (q, or q_plus and q_minus) its value v_<module> and
  its Q per action <module>_a<i>."""
  mods = roll["modules"]
  n_act = roll["q"].shape[-1]
  head = ["step", "action", "reward", "collision", "episode_end", "goal"]
  plus = roll["from_plus"] is not None
  if plus:
    head.append("from_plus")
  head += [f"v_{m}" for m in mods]
  head += [f"{m}_a{a}" for m in mods for a in range(n_act)]
  out = pathlib.Path(out)
  with out.open("w", newline="") as f:
    w = csv.writer(f)
    w.writerow(head)
    for t in range(len(roll["action"])):
      row = [t, int(roll["action"][t]), f"{roll['reward'][t]:.4g}", int(roll["collision"][t]),
             int(roll["ended"][t]), int(roll["goal"][t])]
      if plus:
        row.append(int(roll["from_plus"][t]))
      row += [f"{x:.6g}" for x in roll["v"][t]]
      row += [f"{x:.6g}" for x in roll["q"][t].reshape(-1)]
      w.writerow(row)
  return out


def trace_summary(roll: dict) -> str:
  """One line on what the rollout's agent acted on: the share of steps in wall contact, from
  pi+ (MaxPain), and the median gap between the best and second-best action of the module
  that acted, at steps in contact and free (how clearly its Q separates the actions)."""
  q = roll["q"]
  acting = (np.zeros(len(q), int) if roll["from_plus"] is None
            else np.where(roll["from_plus"] > 0, 0, 1))
  q_act = q[np.arange(len(q)), acting]  # ¬pi- favours Q-'s largest values: the least pain
  top2 = np.sort(q_act, axis=-1)[:, -2:]
  gap = top2[:, 1] - top2[:, 0]
  contact = roll["collision"].astype(bool)
  med = lambda m: f"{np.median(gap[m]):.3g}" if m.any() else "-"
  plus = ("" if roll["from_plus"] is None
          else f", from pi+ {np.mean(roll['from_plus']):.0%}")
  return (f"in contact {contact.mean():.0%} of steps{plus}; the acting module's gap between "
          f"its best two actions, median: {med(contact)} in contact, {med(~contact)} free")


def animate(roll: dict, out, title: str, fps: int = 10, every: int = 1) -> pathlib.Path:
  """Write the rollout as an animation (GIF, or MP4 where ffmpeg is installed): the map with
  the path so far, the camera frame and the lidar scan of each step. every: draw only every
  `every`-th step and the last (a 1,000-step episode at 4 is a quarter of the file)."""
  from matplotlib import animation

  env, qpos, obs = roll["env"], roll["qpos"], roll["obs"]
  cuts = np.flatnonzero(roll["ended"]) + 1
  camera = "image" in obs
  fig = plt.figure(figsize=(11 if camera else 8, 4))
  ax_map = fig.add_subplot(1, 3 if camera else 2, 1)
  ax_cam = fig.add_subplot(1, 3, 2) if camera else None
  ax_lidar = fig.add_subplot(1, 3 if camera else 2, 3 if camera else 2, projection="polar")
  angles = np.append(env.lidar_angles, env.lidar_angles[0])

  def frame(t):
    ax_map.clear()
    path = qpos[:t + 1]
    path = np.insert(path, cuts[cuts <= t], np.nan, axis=0)  # no line across a reset
    draw_top_down(ax_map, env, path, qpos[t])
    steps_in = t - (cuts[cuts <= t].max() if (cuts <= t).any() else 0)
    ax_map.set_title(f"{title}\nstep {t}, {steps_in} into its episode", fontsize=8)
    if camera:
      ax_cam.clear()
      ax_cam.imshow(obs["image"][t], interpolation="nearest")
      ax_cam.set_title("camera (what the networks see)", fontsize=8)
      ax_cam.axis("off")
    ax_lidar.clear()
    ranges = obs["lidar"][t]
    ax_lidar.plot(angles, np.append(ranges, ranges[0]), lw=1.0)
    ax_lidar.set_rmax(env.options.lidar_max)
    ax_lidar.set_title("lidar (0 = ahead)", fontsize=8)
    return []

  out = pathlib.Path(out)
  out.parent.mkdir(parents=True, exist_ok=True)
  frames = sorted(set(range(0, len(qpos), every)) | {len(qpos) - 1})
  anim = animation.FuncAnimation(fig, frame, frames=frames, blit=False)
  writer = (animation.FFMpegWriter(fps=fps) if out.suffix == ".mp4" else
            animation.PillowWriter(fps=fps))
  anim.save(out, writer=writer)
  plt.close(fig)
  return out


def first_episode(roll: dict) -> dict:
  """The rollout up to the end of its first episode (all of it where none ended)."""
  ends = np.flatnonzero(roll["ended"])
  if not len(ends):
    return roll
  n = int(ends[0]) + 1
  return {**roll, "qpos": roll["qpos"][:n + 1], "obs": jax.tree.map(lambda x: x[:n + 1],
                                                                     roll["obs"]),
          **{k: roll[k][:n] for k in STEP_KEYS if roll[k] is not None}}


def rollout_agent(folder, spec: Spec, label: str, seed: int, steps: int, out=None,
                  fps: int = 10, log=print, one_episode: bool = False,
                  every: int = 1) -> pathlib.Path:
  """Roll out and animate the agent (`label`, `seed`) of the sweep in `folder` (`spec`, its
  config.json), its trace beside the animation (write_trace, the same name .csv); returns the
  animation's path (default folder/rollouts/LABEL_seedJ.gif).
  one_episode: stop the animation where the first episode ends (at most `steps`).
  every: animate every `every`-th step (animate's); the trace keeps every step."""
  index = agent_index(spec, label, seed)
  params = load_agent_params(folder, index)
  with np.load(pathlib.Path(folder) / "agents.npz") as f:
    episodes_done = int(f["count"][index])
  roll = rollout(spec, params, index, steps, seed, episodes_done)
  if one_episode:
    roll = first_episode(roll)
    steps = len(roll["action"])
  goals = int(roll["goal"].sum())
  safe = "".join(c if c.isalnum() else "_" for c in label).strip("_")
  out = (pathlib.Path(out) if out else
         pathlib.Path(folder) / "rollouts" / f"{safe}_seed{seed}.gif")
  animate(roll, out, f"{spec.name}: {label}, seed {seed}", fps, every)
  trace = write_trace(roll, out.with_suffix(".csv"))
  log(f"{out}: {steps} steps of {label} (seed {seed}), {int(roll['ended'].sum())} episode "
      f"ends, {goals} at the goal; {trace_summary(roll)} (per step: {trace.name})")
  return out


def report_rollouts(folder, spec: Spec, steps: int, keep: bool = False, fps: int = 10,
                    log=print, every: int = 1) -> list[pathlib.Path]:
  """Animate the agents a report shows (summaries.report_agents, from the folder's
  agents.npz): each one's first episode, at most `steps` control steps, into
  folder/rollouts/. keep: then rewrite params.npz to hold only those agents' parameters
  (results.keep_params), for a folder that is committed."""
  folder = pathlib.Path(folder)
  with np.load(folder / "agents.npz") as f:
    agents = {k: f[k] for k in f.files if k != "labels"}
  per_run = summaries.split_runs(agents, spec.seeds.count, range(len(spec.runs)))
  picks = summaries.report_agents(summaries.per_seed_rows(spec, per_run))
  paths = []
  for pick in picks:
    log(f"  {pick['why']}: {pick['label']}, median seed {pick['seed']}")
    paths.append(rollout_agent(folder, spec, pick["label"], pick["seed"], steps, fps=fps,
                               log=log, one_episode=True, every=every))
  if keep:
    try:
      kept = results.keep_params(folder / "params.npz",
                                 [agent_index(spec, p["label"], p["seed"]) for p in picks])
    except ValueError as err:
      raise RolloutError(str(err)) from None
    log(f"  {folder}/params.npz now keeps only agents {kept} (the report's)")
  return paths
