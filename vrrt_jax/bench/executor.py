"""Where the benchmark's batches run: one device, or a 1-D mesh of devices (and processes).

Tasks of one (robot, method) are planned in batches with ``jax.vmap`` over
problems. With several devices the batch is split over them with
``jax.shard_map`` on a 1-D mesh along the problem axis (each device runs its
own ``while_loop`` over its share), across processes too when
``jax.distributed`` is initialised (``bench.distributed``); results do not
depend on the split (every problem's key is derived from its task id and
seed, and a vmapped while_loop freezes each finished problem).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from vrrt_jax.bench.distributed import gather

class Executor:
    """Places batches on devices and runs compiled batched solves.

    One device: ``jit(vmap(solve))``. Several (or several processes): the
    problem axis is split over a 1-D mesh ``("problems",)`` with
    ``shard_map``; shared arrays are replicated. ``batch`` must be a multiple
    of ``n_devices`` (``RunSpec.problems_per_batch`` is rounded up).
    """

    AXIS = "problems"

    def __init__(self, devices: str = "1"):
        self.multiprocess = jax.process_count() > 1
        local = jax.local_devices()
        if self.multiprocess:
            if devices not in ("all", str(len(local))):
                raise ValueError("--devices: with jax.distributed every process shards over all its local devices; "
                                 "use --devices all")
            self.devices = jax.devices()
        else:
            self.devices = local[: parse_devices(devices, len(local))]
        self.n_devices = len(self.devices)
        self.mesh = None
        if self.n_devices > 1 or self.multiprocess:
            self.mesh = Mesh(np.asarray(self.devices), (self.AXIS,))

    def batch_size(self, requested: int) -> int:
        n = self.n_devices
        return -(-requested // n) * n

    def wrap(self, solve: Callable) -> Callable:
        batched = jax.vmap(solve, in_axes=(None, 0, None))
        if self.mesh is None:
            return jax.jit(batched)
        # No collectives inside: every device plans its rows alone (its own while_loop). check_vma=False:
        # the planners' loop carries mix replicated and per-device values, which the checker rejects.
        return jax.jit(jax.shard_map(batched, mesh=self.mesh, in_specs=(P(), P(self.AXIS), P()), out_specs=P(self.AXIS),
                                     check_vma=False))

    def replicate(self, tree):
        if self.mesh is None:
            return tree
        sharding = NamedSharding(self.mesh, P())
        if not self.multiprocess:
            return jax.device_put(tree, sharding)

        def put(x):
            x = np.asarray(x)
            return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

        return jax.tree.map(put, tree)

    def local_rows(self, batch: int) -> tuple[int, int]:
        """The rows [start, stop) of a batch this process provides."""
        if not self.multiprocess:
            return 0, batch
        per = batch // self.n_devices
        mine = [i for i, d in enumerate(self.devices) if d.process_index == jax.process_index()]
        return min(mine) * per, (max(mine) + 1) * per

    def shard(self, items, batch: int):
        """Host arrays [rows, ...] (this process's rows) -> device arrays of the batch."""
        if self.mesh is None:
            return jax.tree.map(jnp.asarray, items)
        sharding = NamedSharding(self.mesh, P(self.AXIS))
        if not self.multiprocess:
            return jax.device_put(items, sharding)
        return jax.tree.map(
            lambda x: jax.make_array_from_process_local_data(sharding, np.asarray(x), (batch,) + np.shape(x)[1:]), items)

    def fetch(self, out):
        if self.multiprocess:
            return gather(out, "batch planned")
        return jax.tree.map(np.asarray, jax.device_get(out))


def parse_devices(text: str, available: int) -> int:
    """``--devices``: "all" or a number of local devices (at most ``available``)."""
    if str(text) == "all":
        return available
    try:
        n = int(text)
    except ValueError:
        raise ValueError(f"--devices: expected 'all' or a number, got {text!r}") from None
    if n < 1:
        raise ValueError(f"--devices: expected 'all' or a number >= 1, got {text!r}")
    if n > available:
        raise ValueError(f"--devices: asked for {n} device(s) but {available} local device(s) exist")
    return n
