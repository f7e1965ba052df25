"""Sweep configurations: TOML files in sweeps/, checked completely before anything compiles.

A config is a TOML table of sections. `SCHEMAS[kind]` lists, for each section, every key it
may hold with its type, default and check; anything else is an error naming the key. Values
can be overridden with `section.key=value` strings (parsed as TOML values).
"""
from __future__ import annotations

import copy
import math
import pathlib
import tomllib
from dataclasses import dataclass
from typing import Any, Callable

SWEEP_DIR = pathlib.Path(__file__).resolve().parents[1] / "sweeps"


class ConfigError(ValueError):
  """A config that cannot run; the message names the file and key."""


@dataclass(frozen=True)
class Key:
  kind: str  # "float", "int", "str", "bool", "eta" (float, +-inf allowed, NaN not), "etas"
  default: Any = None
  check: Callable[[Any], str | None] | None = None
  doc: str = ""


def _gamma(x):
  return None if 0.0 <= x < 1.0 else "gamma must lie in [0, 1)"


def _positive(x):
  return None if x > 0 else "must be > 0"


def _prob(x):
  return None if 0.0 <= x <= 1.0 else "must lie in [0, 1]"


def _one_of(*choices):
  return lambda x: None if x in choices else f"must be one of {list(choices)}"


_MDP = {
    "kind": Key("str", "grid", _one_of("grid", "chain"), "grid (ASCII maze) or chain"),
    "maze": Key("str", "gridworld_umaze_9x9", None, "grid file: a path or a name in mazes/"),
    "bump_reward": Key("float", -0.1, None, "grid: reward of a bump"),
    "goal_reward": Key("float", 0.0, None, "grid: reward for entering the goal"),
    "n_states": Key("int", 21, lambda x: None if x >= 2 else "must be >= 2", "chain length"),
    "edge_reward": Key("float", -0.1, None, "chain: reward of any step from an edge state"),
}

SCHEMAS: dict[str, dict[str, dict[str, Key]]] = {
    "qvi": {
        "experiment": {
            "kind": Key("str", "qvi", _one_of("qvi")),
            "name": Key("str", None, None, "results go to results/NAME/"),
            "description": Key("str", ""),
        },
        "mdp": _MDP,
        "qvi": {
            "eta": Key("etas", None, None, "entropy parameters, a list ([-inf, +inf] allowed)"),
            "gamma": Key("float", 0.9, _gamma),
            "tol": Key("float", 1e-6, _positive, "sup-norm tolerance"),
            "max_iters": Key("int", 10_000, _positive),
        },
    },
    "tabular_learning": {
        "experiment": {
            "kind": Key("str", "tabular_learning", _one_of("tabular_learning")),
            "name": Key("str", None),
            "description": Key("str", ""),
        },
        "mdp": _MDP,
        "learning": {
            "seeds": Key("int", 8, _positive, "independent runs per configuration"),
            "seed": Key("int", 0, None, "base PRNG seed"),
            "n_steps": Key("int", 30_000, _positive, "agent steps per run"),
            "chunk_steps": Key("int", 1_000, _positive, "steps per compiled chunk"),
            "max_episode_steps": Key("int", 200, _positive, "truncation length"),
            "max_episodes": Key("int", 2_000, _positive, "episodes recorded per run"),
            "alpha": Key("float", 0.1, _positive, "learning rate (both modules)"),
            "gamma": Key("float", 0.9, _gamma, "discount (both modules)"),
            "epsilon": Key("float", 0.1, _prob, "epsilon-uniform exploration"),
            "smooth": Key("int", 20, _positive, "moving-average window of the plots"),
        },
    },
}

_NONNEG = lambda x: None if x >= 0 else "must be >= 0"  # noqa: E731

SCHEMAS["maze_learning"] = {
    "experiment": {
        "kind": Key("str", "maze_learning", _one_of("maze_learning")),
        "name": Key("str", None),
        "description": Key("str", ""),
    },
    "env": {
        "maze": Key("str", "umaze", None, "a name in mazes/ or a layout file"),
        "n_beams": Key("int", 24, lambda x: None if 1 <= x <= 360 else "must lie in [1, 360]"),
        "image_height": Key("int", 32, _NONNEG, "camera rows; 0 for no camera"),
        "image_width": Key("int", 32, _NONNEG, "camera columns; 0 for no camera"),
        "lidar_noise": Key("float", 0.0, _NONNEG, "Gaussian sigma (m)"),
        "max_episode_steps": Key("int", 1000, _positive, "truncation (control steps)"),
        "start_noise_xy": Key("float", 0.2, _NONNEG, "half-width (m) of the start box"),
        "start_noise_heading": Key("float", 0.3, _NONNEG, "heading noise (rad)"),
        # the task's physics and timing (envs.maze_env.MazeOptions; its defaults are the
        # paper's robot and the solver settings chosen in docs/envs.md)
        "linear_velocity": Key("float", 0.15, _positive, "forward speed of every action (m/s)"),
        "control_period": Key("float", 0.2, _positive, "seconds per action"),
        "goal_reach": Key("float", 0.35, _positive, "centre distance (m) that reaches the goal"),
        "iterations": Key("int", 8, _positive, "the physics solver's Newton iteration cap"),
        "ls_iterations": Key("int", 20, _positive, "the physics solver's line-search cap"),
        "tolerance": Key("float", 1e-6, _positive, "the physics solver's tolerance"),
        "max_contacts": Key("int", 4, _NONNEG, "chassis-wall contacts the solver sees (0: all)"),
    },
    "learning": {
        "seeds": Key("int", 5, _positive, "independent agents per configuration"),
        "seed": Key("int", 0, None, "base PRNG seed"),
        "n_steps": Key("int", 100_000, _positive, "control steps per agent"),
        "chunk_steps": Key("int", 1_000, _positive, "steps per compiled chunk (progress unit)"),
        "buffer_size": Key("int", 10_000, _positive, "capacity of each replay buffer"),
        "batch_size": Key("int", 32, _positive, "minibatch per module and update"),
        "min_replay": Key("int", 1_000, _positive, "a module learns once its buffer holds this"),
        "min_replay_negative": Key("int", 0, _NONNEG, "the same for softDMP-sep's negative "
                                   "buffer (0: batch_size, one minibatch)"),
        "behaviour": Key("str", "soft", _one_of("soft", "greedy", "boltzmann"),
                         "acting reading: soft (the backup's etas), greedy (argmax + epsilon), "
                         "boltzmann (tau0 / (1 + episode tau_k))"),
        "tau0": Key("float", 1.0, _positive, "boltzmann: initial temperature"),
        "tau_k": Key("float", 0.1, _NONNEG, "boltzmann: temperature decay per episode"),
        "train_every": Key("int", 1, _positive, "control steps per update"),
        "target_every": Key("int", 3_000, _positive, "control steps between target copies"),
        "explore_steps": Key("int", 20_000, _positive, "linear epsilon decay from 1"),
        "epsilon": Key("float", 0.05, _prob, "final exploration probability"),
        "optimizer": Key("str", "sgd", _one_of("sgd", "adam", "rmsprop")),
        "max_grad_norm": Key("float", 10.0, _positive),
        "huber_delta": Key("float", 1.0, _positive),
        "max_episodes": Key("int", 1_000, _positive, "episodes recorded per agent"),
        "hidden": Key("int", 256, _positive, "width of the fused dense layer"),
        "alpha": Key("float", 0.025, _positive, "learning rate of SQL/DQN and of Q+"),
        "alpha_minus": Key("float", 0.001, _positive, "learning rate of Q-"),
        "gamma": Key("float", 0.9, _gamma, "discount of SQL/DQN"),
        "gamma_plus": Key("float", 0.99, _gamma, "discount of Q+"),
        "gamma_minus": Key("float", 0.9, _gamma, "discount of Q-"),
        "smooth": Key("int", 10, _positive, "moving-average window of the plots"),
        "checkpoint_every": Key("int", 10, _NONNEG, "chunks between checkpoints (0: none)"),
    },
}

# Each [[run]] of a learning config: one labelled configuration. dqn and dmp are sql and
# softdmp_one with their etas fixed at +inf and (+inf, -inf).
RUN_SCHEMA = {
    "label": Key("str", None),
    "method": Key("str", "sql", _one_of("dqn", "sql", "dmp", "softdmp_one", "softdmp_sep")),
    "eta": Key("eta", None, None, "sql: the eta"),
    "eta_plus": Key("eta", None, None, "MaxPain: eta+ (>= 0)"),
    "eta_minus": Key("eta", None, None, "MaxPain: eta- (<= 0)"),
    "alpha": Key("float", None, _positive, "overrides learning.alpha (MaxPain: alpha+)"),
    "alpha_minus": Key("float", None, _positive, "MaxPain: overrides alpha-"),
    "gamma": Key("float", None, _gamma, "overrides the discount (MaxPain: gamma+)"),
    "gamma_minus": Key("float", None, _gamma, "MaxPain: overrides gamma-"),
    "behaviour": Key("str", None, _one_of("soft", "greedy", "boltzmann"),
                     "overrides learning.behaviour"),
}


def _coerce(where: str, spec: Key, value):
  def fail(msg):
    raise ConfigError(f"{where}: {msg} (got {value!r})")

  if spec.kind in ("float", "eta"):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
      fail("expected a number")
    value = float(value)
    if math.isnan(value):
      fail("NaN is not allowed" + (" as an eta" if spec.kind == "eta" else ""))
    if spec.kind == "float" and math.isinf(value):
      fail("must be finite")
  elif spec.kind == "etas":
    if not isinstance(value, list) or not value:
      fail("expected a non-empty list of numbers")
    value = [_coerce(f"{where}[{i}]", Key("eta"), v) for i, v in enumerate(value)]
  elif spec.kind == "int":
    if isinstance(value, bool) or not isinstance(value, int):
      fail("expected an integer")
  elif spec.kind == "str":
    if not isinstance(value, str):
      fail("expected a string")
  elif spec.kind == "bool":
    if not isinstance(value, bool):
      fail("expected true or false")
  if spec.check is not None:
    values = value if spec.kind == "etas" else [value]
    for v in values:
      msg = spec.check(v)
      if msg:
        fail(msg)
  return value


def _check_table(where: str, section: str, table: dict, schema: dict[str, Key]) -> dict:
  unknown = sorted(set(table) - set(schema))
  if unknown:
    raise ConfigError(f"{where}: unknown key '{section}.{unknown[0]}' (known keys of "
                      f"[{section}]: {', '.join(sorted(schema))})")
  return {key: (_coerce(f"{where}: {section}.{key}", spec, table[key]) if key in table
                else copy.deepcopy(spec.default)) for key, spec in schema.items()}


def _parse_override(text: str) -> tuple[list[str], Any]:
  if "=" not in text:
    raise ConfigError(f"override {text!r}: expected section.key=value")
  path, raw = text.split("=", 1)
  try:
    value = tomllib.loads(f"v = {raw}")["v"]
  except tomllib.TOMLDecodeError:
    value = raw  # a bare string
  return path.strip().split("."), value


def load_config(path: str | pathlib.Path, overrides: list[str] = ()) -> dict:
  """Read, override and validate a sweep config. Returns the resolved config (defaults
  filled in) or raises ConfigError with one message naming the file and the key."""
  path = pathlib.Path(path)
  if not path.is_file() and (SWEEP_DIR / path).is_file():
    path = SWEEP_DIR / path
  if not path.is_file() and (SWEEP_DIR / f"{path}.toml").is_file():
    path = SWEEP_DIR / f"{path}.toml"
  if not path.is_file():
    raise ConfigError(f"{path}: no such sweep config; `softdmp list` shows the shipped ones")
  try:
    raw = tomllib.loads(path.read_text())
  except tomllib.TOMLDecodeError as err:
    raise ConfigError(f"{path}: not valid TOML: {err}") from None
  for text in overrides:
    keys, value = _parse_override(text)
    node = raw
    for k in keys[:-1]:
      node = node.setdefault(k, {})
      if not isinstance(node, dict):
        raise ConfigError(f"override {text!r}: {k} is not a section")
    node[keys[-1]] = value
  return validate(raw, str(path))


def validate(raw: dict, where: str = "config") -> dict:
  """Validate a raw config dict (see load_config)."""
  kind = raw.get("experiment", {}).get("kind")
  if kind not in SCHEMAS:
    raise ConfigError(f"{where}: experiment.kind must be one of {sorted(SCHEMAS)} (got {kind!r})")
  schema = SCHEMAS[kind]
  learns = kind in ("tabular_learning", "maze_learning")
  sections = set(schema) | ({"run"} if learns else set())
  unknown = sorted(set(raw) - sections)
  if unknown:
    raise ConfigError(f"{where}: unknown section '{unknown[0]}' (known sections: "
                      f"{', '.join(sorted(sections))})")
  out = {}
  for section, keys in schema.items():
    table = raw.get(section, {})
    if not isinstance(table, dict):
      raise ConfigError(f"{where}: {section} must be a table")
    out[section] = _check_table(where, section, table, keys)
  if not out["experiment"]["name"]:
    out["experiment"]["name"] = pathlib.Path(where).stem
  if kind == "qvi" and out["qvi"]["eta"] is None:
    raise ConfigError(f"{where}: qvi.eta is required (a list of entropy parameters)")
  if kind == "maze_learning":
    env = out["env"]
    if (env["image_height"] == 0) != (env["image_width"] == 0):
      raise ConfigError(f"{where}: env.image_height and env.image_width are both 0 (no "
                        f"camera) or both > 0 (got {env['image_height']}, {env['image_width']})")
  if learns:
    out["run"] = _check_runs(where, raw.get("run"))
    learning = out["learning"]
    if kind == "maze_learning":
      for key in ("min_replay", "min_replay_negative", "batch_size"):
        if learning[key] > learning["buffer_size"]:
          raise ConfigError(f"{where}: learning.{key} ({learning[key]}) exceeds "
                            f"learning.buffer_size ({learning['buffer_size']}): a buffer can "
                            "never hold that many, so its module would never learn")
    if learning["n_steps"] % learning["chunk_steps"]:
      raise ConfigError(f"{where}: learning.n_steps ({learning['n_steps']}) must be a multiple "
                        f"of learning.chunk_steps ({learning['chunk_steps']})")
  return out


def _check_runs(where: str, runs) -> list[dict]:
  if not isinstance(runs, list) or not runs:
    raise ConfigError(f"{where}: needs at least one [[run]] table")
  out = []
  for i, run in enumerate(runs):
    name = f"run[{i}]"
    if not isinstance(run, dict):
      raise ConfigError(f"{where}: {name} must be a table")
    run = _check_table(where, name, run, RUN_SCHEMA)
    if run["method"] in ("dqn", "dmp"):
      if any(run[k] is not None for k in ("eta", "eta_plus", "eta_minus")):
        raise ConfigError(f"{where}: {name}: method {run['method']!r} fixes its etas "
                          "(dqn: +inf, dmp: (+inf, -inf)); give none")
      run["program"] = "sql" if run["method"] == "dqn" else "softdmp_one"
      if run["method"] == "dqn":
        run["eta"] = math.inf
      else:
        run["eta_plus"], run["eta_minus"] = math.inf, -math.inf
    elif run["method"] == "sql":
      run["program"] = "sql"
      if run["eta"] is None or run["eta_plus"] is not None or run["eta_minus"] is not None:
        raise ConfigError(f"{where}: {name}: method 'sql' takes eta (and not eta_plus/eta_minus)")
    else:
      run["program"] = run["method"]
      if run["eta_plus"] is None or run["eta_minus"] is None or run["eta"] is not None:
        raise ConfigError(f"{where}: {name}: method {run['method']!r} takes eta_plus and "
                          "eta_minus (and not eta)")
      if run["eta_plus"] < 0 or run["eta_minus"] > 0:
        raise ConfigError(f"{where}: {name}: the paper's MaxPain modules need eta_plus >= 0 "
                          f"and eta_minus <= 0 (got {run['eta_plus']}, {run['eta_minus']})")
    if not run["label"]:
      run["label"] = (run["method"].upper() if run["method"] in ("dqn", "dmp") else
                      f"{run['method']} eta={run['eta']:g}" if run["method"] == "sql" else
                      f"{run['method']} eta=({run['eta_plus']:g}, {run['eta_minus']:g})")
      if run["behaviour"]:
        run["label"] += f" [{run['behaviour']}]"
    out.append(run)
  labels = [r["label"] for r in out]
  dup = sorted({x for x in labels if labels.count(x) > 1})
  if dup:
    raise ConfigError(f"{where}: run labels must be unique; repeated: {dup[0]!r}")
  return out
