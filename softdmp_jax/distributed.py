"""One sweep over several processes with `jax.distributed`: hosts of a cluster, or one process
per GPU of a node.

Agents never talk to each other, so a multi-process sweep is many independent slices of one
grid: process i of P takes the contiguous block `share(N)` of the N flattened
(configuration x seed) agents, runs it on its own local devices (`parallel.sharded`), checkpoints
and writes it under results/NAME/shards/, and process 0 merges the shards into the same files a
one-process run writes. `jax.distributed` provides who-is-who and the barrier before the merge.

  softdmp --coordinator host0:12345 --num-processes 2 --process-id 0 sweep umaze  # on host0
  softdmp --coordinator host0:12345 --num-processes 2 --process-id 1 sweep umaze  # on host1
  srun softdmp --distributed sweep umaze   # SLURM (and other clusters JAX detects) fill it in

Tabular sweeps take seconds and run whole on process 0.
"""
from __future__ import annotations

import jax


class DistributedError(ValueError):
  """Bad multi-process arguments (given before anything starts)."""


def check_args(coordinator: str | None, num_processes: int | None,
               process_id: int | None, auto: bool = False) -> None:
  """All three of coordinator ("host:port"), num_processes (>= 1) and process_id (in
  [0, num_processes)), or none of them (auto: the cluster gives them)."""
  given = [a is not None for a in (coordinator, num_processes, process_id)]
  if auto and any(given):
    raise DistributedError("--distributed reads the coordinator, process count and id from the "
                           "cluster; give either it or the three flags")
  if not any(given):
    return
  if not all(given):
    raise DistributedError("--coordinator, --num-processes and --process-id go together "
                           "(or use --distributed to read them from the cluster, e.g. SLURM)")
  host, _, port = coordinator.rpartition(":")
  if not host or not port.isdigit() or not 0 < int(port) < 65536:
    raise DistributedError(f"--coordinator must be HOST:PORT, got {coordinator!r}")
  if num_processes < 1:
    raise DistributedError(f"--num-processes must be >= 1, got {num_processes}")
  if not 0 <= process_id < num_processes:
    raise DistributedError(f"--process-id must be in [0, {num_processes}), got {process_id}")


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, auto: bool = False) -> None:
  """Join a multi-process run; a no-op without arguments. Call before any computation.

  auto: let JAX read the cluster's environment (SLURM's, Open MPI's, ...)."""
  check_args(coordinator, num_processes, process_id, auto)
  if coordinator is None and not auto:
    return
  if auto:
    jax.distributed.initialize()
  else:
    jax.distributed.initialize(coordinator, num_processes=num_processes, process_id=process_id)


def share(n: int, index: int | None = None, count: int | None = None) -> slice:
  """This process's contiguous block of n agents (sizes differ by at most one)."""
  index = jax.process_index() if index is None else index
  count = jax.process_count() if count is None else count
  return slice(index * n // count, (index + 1) * n // count)


def barrier(name: str, timeout_s: int = 6 * 3600) -> None:
  """Wait until every process gets here (nothing to wait for in a one-process run).

  The coordinator's barrier, not a device collective: processes may arrive minutes apart
  (shares differ by an agent, hosts differ in speed), and it needs no CPU collectives."""
  if jax.process_count() > 1:
    import orbax.checkpoint as ocp

    ocp.multihost.sync_global_processes(name, timeout=timeout_s,
                                        processes=set(range(jax.process_count())))
