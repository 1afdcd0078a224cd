import ctypes
import gc
import os
import resource
import tempfile

import numpy as np
import pytest

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")
# One persistent compilation cache for the whole run, shared by the xdist workers and by the
# subprocesses the tests start (the CLI, notebook kernels): many tests build planners of the same
# shapes, and a program compiled once is loaded from disk after that. Tests that check compilation
# count lowerings or traces, which a cache hit does not skip.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), f"vrrt-jax-tests-{os.getuid()}"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))

import vrrt_jax  # noqa: E402,F401  (GL backend before mujoco)
from vrrt_jax.robots import ROBOT_NAMES, get_robot  # noqa: E402

_LIBC = ctypes.CDLL("libc.so.6")


def pytest_collection_modifyitems(config, items):
    """Modules with a test marked ``slow`` first (each keeps its order): the two xdist workers take
    modules in this order, so the longest start early and the workers finish together."""
    slow = {item.module.__name__ for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.module.__name__ not in slow)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs(request):
    """Drop every compiled program after each test module.

    Kept for the whole run, compiled programs grew one process past CI's 24 GiB (killed at test 381
    of 425). Dropped after each module, a worker goes back to about 1 GiB between modules (one
    module alone peaks at a few GiB: test_numerics at 4.3 GiB from a cold cache). Later modules
    reload what they need from the persistent cache.
    """
    yield
    jax.clear_caches()
    gc.collect()
    _LIBC.malloc_trim(0)  # hand the freed pages back, or the worker keeps its peak for the rest of the run
    if os.environ.get("VRRT_TEST_RSS_LOG"):
        with open(os.environ["VRRT_TEST_RSS_LOG"], "a") as f:  # where the memory goes, module by module
            rss = int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # the worker's, since it started
            f.write(f"{os.getpid()} {request.module.__name__} rss_after={rss:.0f}MiB worker_peak={peak:.0f}MiB\n")


@pytest.fixture(params=ROBOT_NAMES)
def robot(request):
    return get_robot(request.param)


@pytest.fixture
def rng():
    return np.random.default_rng(0)
