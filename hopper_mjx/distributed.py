"""Runs over several processes (hosts, or one process per GPU) through JAX's own distributed runtime.

Every process runs the same training loop on the same config: `jax.devices()` then lists the devices of
all processes, the rollouts of an iteration are sharded over all of them (hopper_mjx.rollout), and the
update, computed from the results gathered from all devices, is the same on every process. Process 0
alone writes the run folder's files (orbax checkpoints are written by all processes together, as orbax
requires).

Launch: set `"distributed": true` in the config and start one `hopper-mjx train` per process.
`jax.distributed.initialize` finds its coordinator, process count and process index by itself under
SLURM, Open MPI, Kubernetes and on Cloud TPU; elsewhere (e.g. several processes on one machine) give
them in the environment variables below, as the tests do.
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.experimental import multihost_utils

ENV_VARS = {
    "JAX_COORDINATOR_ADDRESS": "coordinator_address",
    "JAX_NUM_PROCESSES": "num_processes",
    "JAX_PROCESS_ID": "process_id",
}
"""Environment variable -> `jax.distributed.initialize` argument, for launches JAX cannot detect.
(JAX itself reads only JAX_COORDINATOR_ADDRESS.)"""


def available_cores() -> int:
    """The cores this process may run on (its affinity mask, which a scheduler's allocation or a
    container's cpuset sets), not the host's count, which `os.cpu_count` gives."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def initialize() -> None:
    """Join the run's other processes; blocks until all have joined. Call before anything uses JAX."""
    kwargs: dict[str, str | int] = {}
    for var, arg in ENV_VARS.items():
        if var in os.environ:
            kwargs[arg] = os.environ[var] if arg == "coordinator_address" else int(os.environ[var])
    jax.distributed.initialize(**kwargs)


def is_primary() -> bool:
    """True in the one process that writes files and prints progress (always, in a 1-process run)."""
    return jax.process_index() == 0


def any_process(flag: bool) -> bool:
    """True on every process when `flag` is True on any (e.g. a stop signal that reached only some):
    processes must agree before leaving a loop whose iterations hold collectives."""
    return any(gather_int(int(flag)))


def gather_int(value: int) -> list[int]:
    """Every process's `value`, in process order (`[value]` in a 1-process run)."""
    if jax.process_count() == 1:
        return [value]
    return [int(v) for v in multihost_utils.process_allgather(np.int64(value))]


def barrier(name: str) -> None:
    """Wait until every process has got here (a no-op in a 1-process run)."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)
