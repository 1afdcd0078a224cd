"""Multi-host benchmark runs with ``jax.distributed`` (no cluster code of our own).

Every host runs the same command; ``jax.distributed.initialize`` joins them
into one JAX program whose ``jax.devices()`` are all hosts' devices. The
runner then builds its 1-D ``("problems",)`` mesh over all of them: each
batch of problems is split over every device of every host with
``shard_map``, each process loads only the goal images of its own rows
(``jax.make_array_from_process_local_data``), and the results come back to
every process with ``multihost_utils.process_allgather``; process 0 writes the
results file. Which tasks run is decided from process 0's results file and
broadcast (``multihost_utils.broadcast_one_to_all``), so the hosts always agree.
Each of these collectives waits first at a barrier of the coordination
service (``gather``, ``broadcast_from_first``): a host may arrive minutes late.

Set-up (the same on every host, only the process id differs)::

    export VRRT_COORDINATOR=host0.example:12355   # process 0's address, a free port
    export VRRT_NUM_PROCESSES=2
    export VRRT_PROCESS_ID=0                      # 1 on the second host
    vrrt bench run --distributed --devices all --dataset DATA --out results.jsonl ...

or from Python: ``initialize("host0:12355", 2, process_id)`` before any other
JAX call. On GPU clusters under SLURM or Open MPI ``jax.distributed.initialize()``
with no arguments discovers all three; ``initialize_from_env`` falls back to
that when ``VRRT_COORDINATOR`` is unset. On CPUs (the tests: two processes
on one machine) cross-process collectives need ``gloo``, set here.
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax._src import distributed as _jax_distributed  # private: the coordination service's barrier and client
from jax.experimental import multihost_utils


# A process reaches a collective only after its own share of a batch, and shares differ (compilation,
# iterations, a loaded machine). gloo's CPU collectives give up after 30 s, so every cross-process
# collective here is preceded by a barrier of the coordination service, whose wait is ours to choose.
BARRIER_TIMEOUT_S = 6 * 3600
_barriers = 0


def barrier(name: str, timeout_s: float = BARRIER_TIMEOUT_S) -> None:
    """Wait until every process of the ``jax.distributed`` job gets here (a no-op in one process).

    Every process must call the barriers in the same order; ``name`` is for the error message."""
    global _barriers
    if jax.process_count() == 1:
        return
    _barriers += 1
    _jax_distributed.global_state.client.wait_at_barrier(f"vrrt:{_barriers}:{name}", int(timeout_s * 1000))


def gather(tree, name: str):
    """Every process's rows of ``tree`` (sharded over the problem axis), on every process, as NumPy."""
    barrier(name)
    return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


def broadcast_from_first(x, name: str):
    """Process 0's ``x`` (a NumPy array) on every process."""
    barrier(name)
    return multihost_utils.broadcast_one_to_all(x)


def initialize(coordinator_address: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, local_device_ids=None) -> None:
    """``jax.distributed.initialize`` with the CPU collectives set (idempotent)."""
    if _initialized():
        return
    try:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except (AttributeError, ValueError):  # option renamed or removed in another jax
        pass
    kwargs = {}
    if local_device_ids is not None:
        kwargs["local_device_ids"] = local_device_ids
    jax.distributed.initialize(coordinator_address=coordinator_address, num_processes=num_processes,
                               process_id=process_id, **kwargs)


def _initialized() -> bool:
    try:
        return _jax_distributed.global_state.client is not None
    except AttributeError:
        return False


def initialize_from_env() -> None:
    """Initialise from ``VRRT_COORDINATOR``, ``VRRT_NUM_PROCESSES``, ``VRRT_PROCESS_ID``
    (or let JAX detect the cluster when ``VRRT_COORDINATOR`` is unset)."""
    address = os.environ.get("VRRT_COORDINATOR")
    if not address:
        try:
            initialize()
        except ValueError as e:  # JAX found no cluster it knows
            raise ValueError(f"--distributed: no cluster detected ({e}); set VRRT_COORDINATOR, VRRT_NUM_PROCESSES "
                             "and VRRT_PROCESS_ID") from None
        return
    try:
        n = int(os.environ["VRRT_NUM_PROCESSES"])
        i = int(os.environ["VRRT_PROCESS_ID"])
    except (KeyError, ValueError):
        raise ValueError("--distributed: set VRRT_NUM_PROCESSES and VRRT_PROCESS_ID (integers) with VRRT_COORDINATOR") from None
    if not 0 <= i < n:
        raise ValueError(f"--distributed: VRRT_PROCESS_ID={i} must be in [0, VRRT_NUM_PROCESSES={n})")
    initialize(address, n, i)
