"""The typed form of a checked sweep config, which every stage after parsing takes.

`config.load_spec` checks a TOML file and its `--set` overrides once and returns a `Spec`
(`config.saved_spec` rebuilds one from a results folder's config.json); `sweeps.prepare`, the
trainers, `bench`, `inspect`, `rollout` and the analysis package read its fields and never the
dict. The settings the code runs on are the dataclasses of the modules
that run them (`envs.maze_env.MazeOptions`, `deep.agent.DeepConfig`,
`tabular.learning.TabularConfig`, an adapter's options), built once from the config and kept
here; the resolved dict is kept beside them only as what a results folder's config.json
records and what a resumed run is compared against.

This module sits below the trainers: it names their settings' types without importing them.
"""
from __future__ import annotations

import dataclasses
from typing import Any

# deep learners' experiment kinds: the paper's robot mazes, and any env an adapter brings in
DEEP_KINDS = ("maze_learning", "env_learning")
KINDS = ("qvi", "tabular_learning", *DEEP_KINDS)


# Keys a maze sweep's saved config.json (a results folder's, a checkpoint's) may lack, having
# been written before the key existed, each with the value every run without it had: such a
# file reads as having that value, and merges with a run that states it.
ABSENT_MEANS = {"env": {"solver": "newton", "solver_loop": "while", "ls_unroll": 0,
                        "cholesky": "library", "contact_timeconst": 0.0, "newton_unroll": 1,
                        "impl": "jax", "warp_robots": 32768},
                "learning": {"first_seed": 0, "keep_checkpoint": False,
                             "updates_per_step": 1}}


def completed(cfg: dict) -> dict:
  """A saved maze sweep's resolved config with the ABSENT_MEANS keys it lacks filled in (any
  other config as it is)."""
  if cfg.get("experiment", {}).get("kind") != "maze_learning":
    return cfg
  return {**cfg, **{s: {**keys, **cfg.get(s, {})} for s, keys in ABSENT_MEANS.items()}}


@dataclasses.dataclass(frozen=True)
class Run:
  """One [[run]]: a labelled configuration of one of the paper's methods
  (policies.REGISTRY). Unset overrides (None) take [learning]'s value; dqn's and dmp's etas
  are filled in (policies.FIXED_ETAS)."""

  label: str
  method: str
  eta: float | None = None  # sql
  eta_plus: float | None = None  # MaxPain, >= 0
  eta_minus: float | None = None  # MaxPain, <= 0
  alpha: float | None = None  # MaxPain: alpha+
  alpha_minus: float | None = None
  gamma: float | None = None  # MaxPain: gamma+
  gamma_minus: float | None = None
  behaviour: str | None = None
  epsilon: float | None = None

  def get(self, key: str, default=None):
    """The override `key`, or `default` where the run leaves it unset."""
    value = getattr(self, key)
    return default if value is None else value


@dataclasses.dataclass(frozen=True)
class Seeds:
  """A sweep's seeds: `count` of them, first .. first + count - 1, from root seed `root`.
  Seed j's key is fold_in(key(root), j) whatever the sweep's size (random.seed_keys), so a
  later run of seeds 5..9 adds to a grid of seeds 0..4 (softdmp merge)."""

  count: int
  root: int = 0
  first: int = 0


@dataclasses.dataclass(frozen=True)
class AgentDefaults:
  """A deep sweep's per-agent hyperparameters ([learning]), each a traced leaf of the batch
  that a [[run]] may override (see deep.agent.hparams_for)."""

  alpha: float
  alpha_minus: float
  gamma: float
  gamma_plus: float
  gamma_minus: float
  epsilon: float
  behaviour: str
  tau0: float
  tau_k: float


@dataclasses.dataclass(frozen=True)
class TabularDefaults:
  """A tabular sweep's hyperparameters ([learning]: both modules'), overridable per run."""

  alpha: float
  gamma: float
  epsilon: float


@dataclasses.dataclass(frozen=True)
class MDPSpec:
  """A tabular sweep's [mdp]: a grid world (ASCII maze), a chain or a robot maze's cells."""

  kind: str
  maze: str
  bump_reward: float
  goal_reward: float
  n_states: int
  edge_reward: float


@dataclasses.dataclass(frozen=True)
class QVISpec:
  """A QVI sweep's [qvi]: the etas to solve for and the iteration's settings; the MaxPain
  (eta+, eta-) pairs whose module fixed points it also solves, Q-'s discount, and the horizon
  and exploration with which it follows each behaviour policy from the start."""

  eta: tuple[float, ...]
  gamma: float
  tol: float
  max_iters: int
  maxpain: tuple[tuple[float, float], ...]
  gamma_minus: float
  horizon: int
  epsilon: float


@dataclasses.dataclass(frozen=True)
class Checkpoints:
  """How a deep sweep keeps its state: every `every` chunks (0: never), and whether the
  finished run's last checkpoint stays so that --resume can extend it."""

  every: int
  keep: bool


@dataclasses.dataclass(frozen=True)
class Spec:
  """A checked sweep. Which fields are set depends on `kind`:

  - maze_learning: `maze` (a name in mazes/ or a layout file), `env` (MazeOptions),
    `learner` (DeepConfig), `defaults` (AgentDefaults), `runs`, `seeds`, `checkpoints`.
  - env_learning: `env` (an adapter's options, e.g. GymnaxOptions) and the same learner
    fields.
  - tabular_learning: `mdp`, `learner` ({method: TabularConfig} for the methods its runs
    use), `defaults` (TabularDefaults), `runs`, `seeds`.
  - qvi: `mdp`, `qvi`.

  resolved: the whole resolved config as JSON-like data (what config.json holds)."""

  kind: str
  name: str
  description: str
  resolved: dict = dataclasses.field(repr=False, compare=False)
  env: Any = None
  maze: str | None = None
  learner: Any = None
  defaults: Any = None
  runs: tuple[Run, ...] = ()
  seeds: Seeds | None = None
  checkpoints: Checkpoints | None = None
  mdp: MDPSpec | None = None
  qvi: QVISpec | None = None
  smooth: int | None = None

  @property
  def deep(self) -> bool:
    return self.kind in DEEP_KINDS

  @property
  def labels(self) -> list[str]:
    return [r.label for r in self.runs]
