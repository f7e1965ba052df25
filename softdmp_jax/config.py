"""Sweep configurations: TOML files in sweeps/, checked completely before anything compiles.

A config is a TOML table of sections. `schemas()[kind]` lists, for each section, every key it
may hold with its type, default and check; anything else is an error naming the key. The
keys of the settings the code runs on (`[env]`: MazeOptions; the maze `[learning]`:
DeepConfig; the tabular `[learning]`: TabularConfig) are derived from those dataclasses'
fields, and the hyperparameter defaults from the functions that take them, so each default
and each check exists once (softdmp_jax.options). Values
can be overridden with `section.key=value` strings (parsed as TOML values).
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import inspect
import math
import pathlib
import tomllib
from typing import Any, Callable

from softdmp_jax.deep.agent import DeepConfig, hparams_for
from softdmp_jax.envs.adapters.gymnax import GymnaxOptions
from softdmp_jax.envs.maze_env import MazeOptions, make_env
from softdmp_jax.options import (OptionError, gamma, kind_of, nonneg, nonpos, one_of, positive,
                                 prob, settable)
from softdmp_jax.policies import BEHAVIOURS, FIXED_ETAS, METHODS, HParams, is_maxpain, learner_of
from softdmp_jax.spec import (DEEP_KINDS, AgentDefaults, Checkpoints, MDPSpec, QVISpec,
                              Run, Seeds, Spec, TabularDefaults, completed)
from softdmp_jax.tabular.learning import TabularConfig
from softdmp_jax.tabular.mdp import chain, grid_maze
from softdmp_jax.tabular.qvi import behaviour_outcomes, q_value_iteration

SWEEP_DIR = pathlib.Path(__file__).resolve().parents[1] / "sweeps"

ENV_SUITES = ("gymnax",)


class ConfigError(ValueError):
  """A config that cannot run; the message names the file and key."""


@dataclasses.dataclass(frozen=True)
class Key:
  kind: str  # "float", "int", "str", "bool", "eta" (float, +-inf allowed, NaN not), "etas",
  # "ints", "floats" (non-empty lists)
  default: Any = None
  check: Callable[[Any], str | None] | None = None
  doc: str = ""


def _from_fields(cls) -> dict[str, Key]:
  """The TOML keys of a settings dataclass: each settable field with its default, check and
  help (softdmp_jax.options)."""
  return {f.name: Key(kind_of(f), list(f.default) if isinstance(f.default, tuple) else
                      f.default, f.metadata["check"], f.metadata["help"])
          for f in settable(cls)}


def _defaults(fn) -> dict[str, Any]:
  """A function's keyword defaults: a config's default is the Python API's."""
  return {k: p.default for k, p in inspect.signature(fn).parameters.items()
          if p.default is not inspect.Parameter.empty}


# [experiment] extends = "NAME": read when the file loads (`_read_extended`), so it is in no
# resolved config (a run's config.json holds every value itself)
EXTENDS = Key("str", None, None, "start from that config's values (resolved on load)")


def _experiment(kind: str) -> dict[str, Key]:
  return {"kind": Key("str", kind, one_of(kind)),
          "name": Key("str", None, None, "results go to results/NAME/"),
          "description": Key("str", "")}


def _sweep_keys(seeds: int, smooth: int) -> dict[str, Key]:
  """The [learning] keys that belong to a sweep, not to the learner."""
  return {"seeds": Key("int", seeds, positive, "independent agents per configuration"),
          "seed": Key("int", 0, None, "base PRNG seed"),
          "first_seed": Key("int", 0, nonneg, "index of the first seed: a later run of "
                            "seeds 5.. adds to a finished grid (softdmp merge)"),
          "smooth": Key("int", smooth, positive, "moving-average window of the plots")}


@functools.cache
def schemas() -> dict[str, dict[str, dict[str, Key]]]:
  """For each experiment kind, each section's keys. The settings the code runs on are read
  off their dataclasses and signatures, so that a default or a check is written once."""
  grid, chn, qvi = _defaults(grid_maze), _defaults(chain), _defaults(q_value_iteration)
  outcomes = _defaults(behaviour_outcomes)
  mdp = {
      "kind": Key("str", "grid", one_of("grid", "chain", "layout"),
                  "grid (ASCII maze), chain, or layout (a robot maze's cell grid)"),
      "maze": Key("str", grid["path_or_text"], None,
                  "grid or layout file: a path or a name in mazes/"),
      "bump_reward": Key("float", grid["bump_reward"], None, "grid: reward of a bump"),
      "goal_reward": Key("float", grid["goal_reward"], None, "grid: reward for entering the goal"),
      "n_states": Key("int", chn["n_states"], lambda x: None if x >= 2 else "must be >= 2",
                      "chain length"),
      "edge_reward": Key("float", chn["edge_reward"], None,
                         "chain: reward of any step from an edge state"),
  }
  sql, maxpain = _defaults(HParams.sql), _defaults(HParams.maxpain)
  deep = _defaults(hparams_for)
  h, w = MazeOptions().image_size
  env = {"maze": Key("str", _defaults(make_env)["maze"], None,
                     "a name in mazes/ or a layout file"),
         "image_height": Key("int", h, nonneg, "camera rows; 0 for no camera"),
         "image_width": Key("int", w, nonneg, "camera columns; 0 for no camera"),
         **_from_fields(MazeOptions)}
  deep_learning = {
      **_sweep_keys(seeds=5, smooth=10),
      "checkpoint_every": Key("int", 10, nonneg, "chunks between checkpoints (0: none)"),
      "keep_checkpoint": Key("bool", False, None, "keep the finished run's last "
                             "checkpoint: --resume with a larger n_steps extends it"),
      **_from_fields(DeepConfig),
      # per-agent hyperparameters (traced leaves; a [[run]] may override some)
      "alpha": Key("float", deep["alpha"], positive, "learning rate of SQL/DQN and Q+"),
      "alpha_minus": Key("float", deep["alpha_minus"], positive, "learning rate of Q-"),
      "gamma": Key("float", deep["gamma"], gamma, "discount of SQL/DQN"),
      "gamma_plus": Key("float", deep["gamma_plus"], gamma, "discount of Q+"),
      "gamma_minus": Key("float", deep["gamma_minus"], gamma, "discount of Q-"),
      "epsilon": Key("float", deep["epsilon"], prob, "final exploration probability"),
      "behaviour": Key("str", deep["behaviour"], one_of(*BEHAVIOURS),
                       "acting reading: soft (the backup's etas), greedy (argmax + "
                       "epsilon), boltzmann (tau0 / (1 + episode tau_k))"),
      "tau0": Key("float", deep["tau0"], positive, "boltzmann: initial temperature"),
      "tau_k": Key("float", deep["tau_k"], nonneg,
                   "boltzmann: temperature decay per episode"),
  }
  return {
      "qvi": {
          "experiment": _experiment("qvi"),
          "mdp": mdp,
          "qvi": {
              "eta": Key("etas", None, None, "entropy parameters, a list ([-inf, +inf] allowed)"),
              "gamma": Key("float", sql["gamma"], gamma),
              "tol": Key("float", qvi["tol"], positive, "sup-norm tolerance"),
              "max_iters": Key("int", qvi["max_iters"], positive),
              # the MaxPain modules' fixed points and what their behaviour policy does
              "eta_plus": Key("etas", None, nonneg,
                              "MaxPain: Q+'s etas, paired with eta_minus (behaviour.csv)"),
              "eta_minus": Key("etas", None, nonpos,
                               "MaxPain: Q-'s etas, one per eta_plus"),
              "gamma_minus": Key("float", maxpain["gamma_minus"], gamma,
                                 "MaxPain: Q-'s discount (Q+ and SQL take gamma)"),
              "horizon": Key("int", 300, positive,
                             "behaviour.csv: steps each policy is followed from the start"),
              "epsilon": Key("float", outcomes["epsilon"], prob,
                             "behaviour.csv: probability of a uniform action at each step"),
          },
      },
      "tabular_learning": {
          "experiment": _experiment("tabular_learning"),
          "mdp": mdp,
          "learning": {
              **_sweep_keys(seeds=8, smooth=20),
              **_from_fields(TabularConfig),
              "alpha": Key("float", sql["alpha"], positive, "learning rate (both modules)"),
              "gamma": Key("float", sql["gamma"], gamma, "discount (both modules)"),
              "epsilon": Key("float", sql["epsilon"], prob, "epsilon-uniform exploration"),
          },
      },
      "maze_learning": {"experiment": _experiment("maze_learning"), "env": env,
                        "learning": deep_learning},
      "env_learning": {"experiment": _experiment("env_learning"),
                       "env": {"suite": Key("str", "gymnax", one_of(*ENV_SUITES),
                                            "the env suite (an optional extra)"),
                               **_from_fields(GymnaxOptions)},
                       "learning": deep_learning},
  }


def _maze_options(env: dict) -> dict:
  """The MazeOptions keywords of a resolved [env] section (all but the maze), with the
  transition's final observation on, as the deep learner needs."""
  camera = env["image_height"] > 0
  return {**_fields_of(MazeOptions, env),
          "image_size": (env["image_height"], env["image_width"]) if camera else None,
          "obs_keys": ("lidar", "image") if camera else ("lidar",), "final_obs": True}


def _gymnax_options(env: dict):
  """The GymnaxOptions of a resolved env_learning [env] section (suite = "gymnax")."""
  return GymnaxOptions(**_fields_of(GymnaxOptions, env))


def _fields_of(cls, section: dict) -> dict:
  """A resolved section's values of the settable fields of `cls` (lists as tuples)."""
  return {f.name: tuple(section[f.name]) if isinstance(section[f.name], list) else
          section[f.name] for f in settable(cls)}


def _deep_config(learning: dict):
  """The DeepConfig of a resolved maze-learning [learning] section."""
  return DeepConfig(**_fields_of(DeepConfig, learning))


def _tabular_config(learning: dict, method: str = "sql"):
  """The TabularConfig of a resolved tabular [learning] section, for one method."""
  return TabularConfig(method=method, **_fields_of(TabularConfig, learning))


@functools.cache
def run_schema() -> dict[str, Key]:
  """The keys of each [[run]] of a learning config: one labelled configuration of one of the
  paper's methods (policies.METHODS; dqn and dmp have their etas fixed, FIXED_ETAS)."""
  return {
      "label": Key("str", None),
      "method": Key("str", "sql", one_of(*METHODS)),
      "eta": Key("eta", None, None, "sql: the eta"),
      "eta_plus": Key("eta", None, None, "MaxPain: eta+ (>= 0)"),
      "eta_minus": Key("eta", None, None, "MaxPain: eta- (<= 0)"),
      "alpha": Key("float", None, positive, "overrides learning.alpha (MaxPain: alpha+)"),
      "alpha_minus": Key("float", None, positive, "MaxPain: overrides alpha-"),
      "gamma": Key("float", None, gamma, "overrides the discount (MaxPain: gamma+)"),
      "gamma_minus": Key("float", None, gamma, "MaxPain: overrides gamma-"),
      "behaviour": Key("str", None, one_of(*BEHAVIOURS), "overrides learning.behaviour"),
      "epsilon": Key("float", None, prob, "overrides learning.epsilon"),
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
  elif spec.kind in ("etas", "ints", "floats"):
    if not isinstance(value, list) or not value:
      fail("expected a non-empty list of " + ("integers" if spec.kind == "ints" else "numbers"))
    element = Key({"etas": "eta", "ints": "int", "floats": "float"}[spec.kind])
    value = [_coerce(f"{where}[{i}]", element, v) for i, v in enumerate(value)]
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


def load_config(path: str | pathlib.Path, overrides: list[str] = (),
                methods: list[str] | None = None) -> dict:
  """Read, override and validate a sweep config. methods: keep only the [[run]]s of these
  methods (rerun part of a grid, say the MaxPain rows at another alpha-). Returns the
  resolved config (defaults filled in) or raises ConfigError with one message naming the
  file and the key."""
  path = _find(path)
  raw = _read_extended(path, ())
  for text in overrides:
    keys, value = _parse_override(text)
    node = raw
    for k in keys[:-1]:
      node = node.setdefault(k, {})
      if not isinstance(node, dict):
        raise ConfigError(f"override {text!r}: {k} is not a section")
    node[keys[-1]] = value
  if methods is not None:
    raw["run"] = _select_runs(str(path), raw.get("run", []), methods)
  return validate(raw, str(path))


def load_spec(path: str | pathlib.Path, overrides: list[str] = (),
              methods: list[str] | None = None) -> Spec:
  """A sweep config read, overridden and checked (load_config), as the typed Spec that every
  later stage takes. Raises ConfigError with one message naming the file and the key."""
  path = _find(path)
  return build_spec(load_config(path, overrides, methods), str(path))


def saved_spec(cfg: dict, where: str) -> Spec:
  """The Spec of a saved resolved config (a results folder's or checkpoint's config.json),
  `completed` first; one ConfigError naming `where` if it lacks another key the code needs."""
  try:
    return build_spec(completed(cfg), where)
  except KeyError as err:
    raise ConfigError(f"{where}: lacks {err}, which this version needs (written by an "
                      "older one)") from None


def _find(path: str | pathlib.Path, near: pathlib.Path = SWEEP_DIR) -> pathlib.Path:
  """A sweep config's file: a path, or a name in `near` (with or without .toml) or sweeps/."""
  path = pathlib.Path(path)
  for candidate in (path, near / path, near / f"{path}.toml", SWEEP_DIR / path,
                    SWEEP_DIR / f"{path}.toml"):
    if candidate.is_file():
      return candidate
  raise ConfigError(f"{path}: no such sweep config; `softdmp list` shows the shipped ones")


def _read(path: pathlib.Path) -> dict:
  try:
    return tomllib.loads(path.read_text())
  except tomllib.TOMLDecodeError as err:
    raise ConfigError(f"{path}: not valid TOML: {err}") from None


def _read_extended(path: pathlib.Path, seen: tuple) -> dict:
  """A config's raw tables over those of the config its experiment.extends names (a name
  beside it or in sweeps/, itself possibly extending another): each section's keys replace
  the base's one by one, a [[run]] list replaces the base's whole, and the name never comes
  from the base (results/NAME/ is each config's own)."""
  raw = _read(path)
  experiment = raw.get("experiment", {})
  base_name = experiment.pop("extends", None) if isinstance(experiment, dict) else None
  if base_name is None:
    return raw
  if not isinstance(base_name, str):
    raise ConfigError(f"{path}: experiment.extends must be a config's name (got {base_name!r})")
  base_path = _find(base_name, path.parent)
  if base_path.resolve() in seen + (path.resolve(),):
    raise ConfigError(f"{path}: experiment.extends = {base_name!r} makes a cycle")
  base = _read_extended(base_path, seen + (path.resolve(),))
  base.get("experiment", {}).pop("name", None)
  for section, table in raw.items():
    if isinstance(table, dict) and isinstance(base.get(section), dict):
      base[section] = {**base[section], **table}
    else:  # [[run]], or a malformed section that validation names
      base[section] = table
  return base


def check_methods(methods: list[str]) -> None:
  """ConfigError naming the first of `methods` that is not a method."""
  unknown = sorted(set(methods) - set(METHODS))
  if unknown:
    raise ConfigError(f"--methods: unknown method {unknown[0]!r}; choose from "
                      f"{', '.join(METHODS)}")


def parse_methods(text: str | None) -> list[str] | None:
  """The CLI's --methods (comma-separated), checked; None where it is not given."""
  if not text:
    return None
  methods = [m.strip() for m in text.split(",")]
  check_methods(methods)
  return methods


def _select_runs(where: str, runs, methods: list[str]) -> list:
  check_methods(methods)
  kept = [r for r in runs if isinstance(r, dict) and r.get("method") in methods]
  if not kept:
    raise ConfigError(f"{where}: no [[run]] of the methods {', '.join(methods)}")
  return kept


def validate(raw: dict, where: str = "config") -> dict:
  """Validate a raw config dict (see load_config)."""
  kind = raw.get("experiment", {}).get("kind")
  if kind not in schemas():
    raise ConfigError(f"{where}: experiment.kind must be one of {sorted(schemas())} "
                      f"(got {kind!r})")
  schema = schemas()[kind]
  learns = kind in ("tabular_learning", *DEEP_KINDS)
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
  if kind == "qvi" and (len(out["qvi"]["eta_plus"] or ()) != len(out["qvi"]["eta_minus"] or ())):
    raise ConfigError(f"{where}: qvi.eta_plus and qvi.eta_minus are pairs: give both, of one "
                      f"length (got {out['qvi']['eta_plus']} and {out['qvi']['eta_minus']})")
  if kind == "maze_learning":
    env = out["env"]
    if (env["image_height"] == 0) != (env["image_width"] == 0):
      raise ConfigError(f"{where}: env.image_height and env.image_width are both 0 (no "
                        f"camera) or both > 0 (got {env['image_height']}, {env['image_width']})")
  if learns:
    out["run"] = _check_runs(where, raw.get("run"))
    learning = out["learning"]
    # (the maze learner's DeepConfig has this rule; TabularConfig runs a last partial chunk)
    if kind == "tabular_learning" and learning["n_steps"] % learning["chunk_steps"]:
      raise ConfigError(f"{where}: learning.n_steps ({learning['n_steps']}) must be a multiple "
                        f"of learning.chunk_steps ({learning['chunk_steps']})")
  build_spec(out, where)  # the settings' own cross-field rules, run by building them
  return out


def build_spec(cfg: dict, where: str = "config") -> Spec:
  """The typed Spec of a resolved config (load_config's or validate's output). The settings
  the code runs on are built here, once, and their constructors run their cross-field rules:
  an OptionError becomes one ConfigError naming the file and the key."""
  kind, ex = cfg["experiment"]["kind"], cfg["experiment"]
  common = dict(kind=kind, name=ex["name"], description=ex["description"], resolved=cfg)
  if kind == "qvi":
    q = cfg["qvi"]
    return Spec(**common, mdp=MDPSpec(**cfg["mdp"]),
                qvi=QVISpec(tuple(q["eta"]), q["gamma"], q["tol"], q["max_iters"],
                            tuple(zip(q["eta_plus"] or (), q["eta_minus"] or ())),
                            q["gamma_minus"], q["horizon"], q["epsilon"]))
  learning = cfg["learning"]
  runs = tuple(Run(**r) for r in cfg["run"])
  seeds = Seeds(learning["seeds"], learning["seed"], learning["first_seed"])
  section = "learning"
  try:
    if kind == "tabular_learning":
      methods = dict.fromkeys(learner_of(r.method) for r in runs)
      return Spec(**common, mdp=MDPSpec(**cfg["mdp"]), runs=runs, seeds=seeds,
                  learner={m: _tabular_config(learning, m) for m in methods},
                  defaults=TabularDefaults(learning["alpha"], learning["gamma"],
                                           learning["epsilon"]), smooth=learning["smooth"])
    section = "env"
    if kind == "maze_learning":
      env, maze = MazeOptions(**_maze_options(cfg["env"])), cfg["env"]["maze"]
    else:
      env, maze = _gymnax_options(cfg["env"]), None
    section = "learning"
    learner = _deep_config(learning)
  except OptionError as err:
    raise ConfigError(f"{where}: {err.render(section + '.')}") from None
  defaults = AgentDefaults(**{f.name: learning[f.name]
                              for f in dataclasses.fields(AgentDefaults)})
  return Spec(**common, env=env, maze=maze, learner=learner, defaults=defaults, runs=runs,
              seeds=seeds, smooth=learning["smooth"],
              checkpoints=Checkpoints(learning["checkpoint_every"], learning["keep_checkpoint"]))


def _check_runs(where: str, runs) -> list[dict]:
  """The [[run]] tables, checked; dqn's and dmp's fixed etas filled in (policies.FIXED_ETAS).
  A run's learner is derived from its method where needed (policies.learner_of)."""
  if not isinstance(runs, list) or not runs:
    raise ConfigError(f"{where}: needs at least one [[run]] table")
  out = []
  for i, run in enumerate(runs):
    name = f"run[{i}]"
    if not isinstance(run, dict):
      raise ConfigError(f"{where}: {name} must be a table")
    run = _check_table(where, name, run, run_schema())
    fixed = FIXED_ETAS.get(run["method"])
    if fixed:
      if any(run[k] is not None for k in ("eta", "eta_plus", "eta_minus")):
        raise ConfigError(f"{where}: {name}: method {run['method']!r} fixes its etas "
                          "(dqn: +inf, dmp: (+inf, -inf)); give none")
      run.update(fixed)
    elif not is_maxpain(run["method"]):
      if run["eta"] is None or run["eta_plus"] is not None or run["eta_minus"] is not None:
        raise ConfigError(f"{where}: {name}: method 'sql' takes eta (and not eta_plus/eta_minus)")
    else:
      if run["eta_plus"] is None or run["eta_minus"] is None or run["eta"] is not None:
        raise ConfigError(f"{where}: {name}: method {run['method']!r} takes eta_plus and "
                          "eta_minus (and not eta)")
      if run["eta_plus"] < 0 or run["eta_minus"] > 0:
        raise ConfigError(f"{where}: {name}: the paper's MaxPain modules need eta_plus >= 0 "
                          f"and eta_minus <= 0 (got {run['eta_plus']}, {run['eta_minus']})")
    if not run["label"]:
      run["label"] = (run["method"].upper() if run["method"] in FIXED_ETAS else
                      f"{run['method']} eta={run['eta']:g}" if not is_maxpain(run["method"]) else
                      f"{run['method']} eta=({run['eta_plus']:g}, {run['eta_minus']:g})")
      if run["behaviour"]:
        run["label"] += f" [{run['behaviour']}]"
    out.append(run)
  labels = [r["label"] for r in out]
  dup = sorted({x for x in labels if labels.count(x) > 1})
  if dup:
    raise ConfigError(f"{where}: run labels must be unique; repeated: {dup[0]!r}")
  return out


# Sweeps run jointly share one program and one checkpoint cadence: they must agree on every
# [env] key but the maze, and on the [learning] keys of the program (DeepConfig's fields).
JOINT_ENV_EXEMPT = ("maze",)


def joint_problem(specs: list[Spec]) -> str | None:
  """Why these maze-learning sweeps cannot run as one program, or None if they can: they
  must differ only in [env].maze, [experiment], [[run]] and per-agent hyperparameters
  (alpha, gamma, epsilon, seeds, seed, smooth), and name different results folders."""
  program = [f.name for f in settable(DeepConfig)] + ["checkpoint_every", "keep_checkpoint"]
  cfgs = [s.resolved for s in specs]
  first = cfgs[0]
  names = [c["experiment"]["name"] for c in cfgs]
  if len(set(names)) < len(names):
    return f"two sweeps share the name {max(names, key=names.count)!r} (one results folder)"
  for c in cfgs:
    if c["experiment"]["kind"] != "maze_learning":
      return f"{c['experiment']['name']} is a {c['experiment']['kind']} sweep; only " \
             "maze_learning sweeps run jointly"
  for c in cfgs[1:]:
    for key in sorted(set(first["env"]) | set(c["env"])):
      if key not in JOINT_ENV_EXEMPT and first["env"].get(key) != c["env"].get(key):
        return (f"env.{key} differs ({names[0]}: {first['env'].get(key)!r}, "
                f"{c['experiment']['name']}: {c['env'].get(key)!r}); one program needs one")
    for key in program:
      if first["learning"].get(key) != c["learning"].get(key):
        return (f"learning.{key} differs ({names[0]}: {first['learning'].get(key)!r}, "
                f"{c['experiment']['name']}: {c['learning'].get(key)!r}); one program needs one")
  return None
