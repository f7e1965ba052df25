"""Every shipped maze sweep fits an 80 GB H100 at the CLI's defaults, from the shapes of its
state alone (nothing compiles), so that no sweep needs an environment variable to run."""
import pytest

from softdmp_jax.config import SWEEP_DIR, load_spec
from softdmp_jax.deep.sweep import grid_state_bytes
from softdmp_jax.parallel import GPU_MEMORY_FRACTION, H100_BYTES, STATE_SHARE, fits_h100
from softdmp_jax.sweeps import prepare

SWEEPS = sorted(p.relative_to(SWEEP_DIR).with_suffix("").as_posix()
                for p in SWEEP_DIR.rglob("*.toml"))


@pytest.mark.slow
def test_every_shipped_maze_sweep_fits_an_h100():
  sizes = {}
  for name in SWEEPS:
    spec = load_spec(name)
    if spec.kind != "maze_learning":
      continue
    plan = prepare([spec])
    sizes[name] = grid_state_bytes(plan.specs, plan.tasks)
  assert {"umaze", "fig7/fast_umaze", "fig7/fast_three_room", "paper_speed_pilot"} <= set(sizes)
  too_big = {k: f"{v / 2**30:.1f} GiB" for k, v in sizes.items() if not fits_h100(v)}
  assert not too_big, too_big
  # the check can fail: 30 times the U-maze grid's agents do not fit
  assert not fits_h100(30 * sizes["umaze"])
  share = float(GPU_MEMORY_FRACTION)
  assert fits_h100(int(STATE_SHARE * share * H100_BYTES)) and not fits_h100(H100_BYTES)
