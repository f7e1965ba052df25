"""The README's Speed table, rendered from the benchmark JSONs in docs/bench/.

`python -m softdmp_jax.bench.speed_table` prints it; a test checks that the README holds
exactly this table, so the README's numbers are always the committed benchmarks'. Each row
names its JSON, the card it ran on and the baseline it is compared with in the same run.
"""
from __future__ import annotations

import json
import pathlib

BENCH_DIR = pathlib.Path(__file__).resolve().parents[2] / "docs" / "bench"


def _load(name: str) -> dict:
  return json.loads((BENCH_DIR / name).read_text())


def _row(rows: list[dict], **match) -> dict:
  found = [r for r in rows if all(r.get(k) == v for k, v in match.items())]
  if len(found) != 1:
    raise ValueError(f"expected one row with {match}, found {len(found)}")
  return found[0]


def _device(d: dict) -> str:
  kind = d["device"]["kind"]
  return "2-core CPU" if d["device"]["platform"] == "cpu" else kind.replace("NVIDIA ", "")


def rows() -> list[tuple[str, str, str, str]]:
  """(benchmark, result, baseline in the same run, source) per row."""
  out = []
  tab = _load("tabular_cpu.json")
  q = tab["qvi"]
  out.append((f"soft QVI, 1x21 chain, {q['n_etas']:,} etas in one call",
              f"{q['all_devices']['run_s'] * 1e3:.1f} ms ({_device(tab)}, "
              f"{q['all_devices']['speedup_vs_numpy']:.0f}x)",
              f"{q['numpy']['loop_s']:.1f} s, float64 NumPy loop", "tabular_cpu.json"))
  for r in tab["learning"]:
    out.append((f"tabular {r['method']}, {r['agents']:,} agents on the 9x9 grid",
                f"{r['all_devices']['agent_steps_per_s'] / 1e6:.1f} M agent-steps/s "
                f"({_device(tab)}, {r['all_devices']['speedup_vs_numpy']:.0f}x)",
                f"{r['numpy']['agent_steps_per_s'] / 1e3:.1f} k agent-steps/s, Python loop",
                "tabular_cpu.json"))
  env_json = "env_gpu_h100_chol.json"
  env = _load(env_json)
  for sensors in ("lidar", "lidar+camera32"):
    new = _row(env["rows"], sensors=sensors, solver="chol")
    old = _row(env["rows"], sensors=sensors, solver="default")
    if (new["physics"]["cholesky"], old["physics"]["cholesky"]) != ("unrolled", "library"):
      raise ValueError(f"{env_json}: expected the unrolled Cholesky against the library's")
    out.append((f"MJX maze, {sensors.replace('camera32', '32x32 camera')}, batch "
                f"{new['batch']:,}",
                f"{new['env_steps_per_s'] / 1e6:.2f} M env-steps/s ({_device(env)})",
                f"{old['env_steps_per_s'] / 1e6:.2f} M with jax.scipy's Cholesky calls; "
                "Gazebo: 5 per robot", env_json))
  paper_json = "agents_gpu_h100_255_chol.json"
  paper = _load(paper_json)
  new = _row(paper["rows"], solver="chol", cholesky="unrolled")
  old = _row(paper["rows"], solver="default", cholesky="library")
  out.append((f"deep agents, the paper's configuration, {new['agents']} agents (camera + "
              "lidar, replay, one update a step)",
              f"{new['step_ms']:.1f} ms per batched step ({_device(paper)})",
              f"{old['step_ms']:.1f} ms with jax.scipy's Cholesky calls "
              f"({new['step_ms'] / old['step_ms']:.2f}x the time)", paper_json))
  fast_json = "agents_gpu_h100_fig7_fast_umaze_ls.json"
  fast = _load(fast_json)
  new, old = _row(fast["rows"], ls_iterations=5), _row(fast["rows"], ls_iterations=20)
  out.append((f"deep agents, the pre-registered fast-task U-maze grid (`fig7/fast_umaze`), "
              f"{new['agents']} agents x {new['robots']} robots",
              f"{new['step_ms']:.1f} ms per batched step ({_device(fast)})",
              f"{old['step_ms']:.1f} ms at the probes' line-search cap of 20 "
              f"({new['step_ms'] / old['step_ms']:.2f}x the time)", fast_json))
  loop_json = "agents_gpu_h100_fig7_fast_umaze_chol.json"
  loop = _load(loop_json)
  new = _row(loop["rows"], solver="fixed_unroll_chol", solver_loop="fixed", cholesky="unrolled")
  old = _row(loop["rows"], solver="default", solver_loop="while", cholesky="library")
  out.append(("the same grid, fixed-trip solver loop and unrolled Cholesky "
              "(`fig7/fast_three_room`'s physics)",
              f"{new['step_ms']:.1f} ms per batched step ({_device(loop)})",
              f"{old['step_ms']:.1f} ms with the grid's own physics "
              f"({new['step_ms'] / old['step_ms']:.2f}x the time)", loop_json))
  return out


def table() -> str:
  lines = ["| benchmark | result | baseline (same run) | docs/bench/ |", "|---|---|---|---|"]
  lines += [f"| {a} | {b} | {c} | `{d}` |" for a, b, c, d in rows()]
  return "\n".join(lines)


if __name__ == "__main__":
  print(table())
