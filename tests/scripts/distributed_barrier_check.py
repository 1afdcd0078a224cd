"""One process of a two-process CPU ``jax.distributed`` job whose process 1 reaches the
gather ``--lag`` seconds after process 0 (for test_bench_sharding). Prints the gathered ids.

gloo gives up making its context for the first collective after 30 s; the barrier that
``vrrt_jax.bench.distributed.gather`` waits at first is what lets a late process still join
(``--no-barrier`` gathers without it, and fails)."""

import argparse
import time

import jax
import numpy as np
from jax.experimental import multihost_utils

from vrrt_jax.bench.distributed import gather, initialize

ap = argparse.ArgumentParser()
ap.add_argument("--coordinator", required=True)
ap.add_argument("--process-id", type=int, required=True)
ap.add_argument("--lag", type=float, default=40.0)
ap.add_argument("--no-barrier", action="store_true")
args = ap.parse_args()

initialize(args.coordinator, 2, args.process_id)
mine = np.full((1,), jax.process_index(), np.int32)
if args.process_id == 1:
    time.sleep(args.lag)
ids = multihost_utils.process_allgather(mine, tiled=True) if args.no_barrier else gather(mine, "lagging gather")
print(",".join(str(int(i)) for i in np.ravel(ids)))
