"""Settings with one source: a dataclass field carries its default, its check and its help.

The static settings the code runs on (`envs.maze_env.MazeOptions`, `deep.agent.DeepConfig`,
`tabular.learning.TabularConfig`) declare their fields with `option(...)`. Their
`__post_init__` runs the field checks (`check_fields`), and the TOML schema of the sweep
configs (`softdmp_jax.config`) is derived from the same fields, so a default, a bound or a
help text is written once. Cross-field rules raise `OptionError`, whose message names the
keys; `render(prefix)` names them as a config does ("learning.n_steps").
"""
from __future__ import annotations

import dataclasses
import math
import re
from typing import Any, Callable

Check = Callable[[Any], "str | None"]


def option(default, help: str = "", check: Check | None = None, *, toml: bool = True,
           kind: str | None = None):
  """A dataclass field with its check (value -> message or None) and help text.

  toml: whether sweep configs may set it; kind: its TOML type when the default does not say
  ("int", "float", "str", "bool", "ints", "floats")."""
  return dataclasses.field(default=default, metadata={
      "help": help, "check": check, "toml": toml, "kind": kind})


class OptionError(ValueError):
  """A setting that cannot run. `keys` are the field names the message mentions."""

  def __init__(self, keys, text: str):
    super().__init__(text)
    self.keys, self.text = tuple(keys), text

  def render(self, prefix: str) -> str:
    """The message with each key named `prefix + key` (e.g. "learning.")."""
    if not self.keys:
      return self.text
    pattern = r"(?<![\w.])(" + "|".join(map(re.escape, self.keys)) + r")\b"
    return re.sub(pattern, lambda m: prefix + m.group(1), self.text)


def require(ok: bool, keys, text: str):
  if not ok:
    raise OptionError(keys if isinstance(keys, (tuple, list)) else (keys,), text)


def check_fields(obj) -> None:
  """Run every field's own check; the first failure raises OptionError naming the field."""
  for f in dataclasses.fields(obj):
    check = f.metadata.get("check")
    if check is not None:
      value = getattr(obj, f.name)
      msg = check(value)
      if msg:
        raise OptionError((f.name,), f"{f.name}: {msg} (got {value!r})")


def settable(cls) -> list[dataclasses.Field]:
  """The fields of `cls` a sweep config may set, in declaration order."""
  return [f for f in dataclasses.fields(cls) if f.metadata.get("toml", False)]


def kind_of(f: dataclasses.Field) -> str:
  """The TOML type of a field: declared, or read off its default."""
  if f.metadata.get("kind"):
    return f.metadata["kind"]
  d = f.default
  if isinstance(d, bool):
    return "bool"
  if isinstance(d, int):
    return "int"
  if isinstance(d, float):
    return "float"
  if isinstance(d, str):
    return "str"
  if isinstance(d, tuple) and d:
    return "ints" if all(isinstance(x, int) and not isinstance(x, bool) for x in d) else "floats"
  raise TypeError(f"option {f.name}: declare its kind (default {d!r})")


# ------------------------------------------------------------------ checks

def positive(x):
  return None if x > 0 else "must be > 0"


def nonneg(x):
  return None if x >= 0 else "must be >= 0"


def nonpos(x):
  return None if x <= 0 else "must be <= 0"


def positive_int(x):
  ok = isinstance(x, int) and not isinstance(x, bool) and x >= 1
  return None if ok else "must be a positive integer"


def nonneg_int(x):
  ok = isinstance(x, int) and not isinstance(x, bool) and x >= 0
  return None if ok else "must be an integer >= 0"


def gamma(x):
  return None if 0.0 <= x < 1.0 else "gamma must lie in [0, 1)"


def prob(x):
  return None if 0.0 <= x <= 1.0 else "must lie in [0, 1]"


def finite(x):
  return None if math.isfinite(x) else "must be finite"


def in_range(lo, hi):
  return lambda x: None if lo <= x <= hi else f"must lie in [{lo}, {hi}]"


def one_of(*choices):
  return lambda x: None if x in choices else f"must be one of {list(choices)}"


def each(check: Check):
  """A check of every element of a tuple."""
  def run(xs):
    if not isinstance(xs, (tuple, list)) or not xs:
      return "must be a non-empty list"
    for x in xs:
      msg = check(x)
      if msg:
        return f"every element {msg}"
    return None
  return run
