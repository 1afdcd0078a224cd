"""Stored checker fits (collision.stored_fit): exact round trip, the same checker from a stored fit, misses refit."""

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vrrt_jax.collision import checker as checker_lib
from vrrt_jax.collision import stored_fit
from vrrt_jax.collision.fitting import fit_primitives
from vrrt_jax.collision.queries import pair_distances
from vrrt_jax.robots import get_robot

ARGS = dict(n_slots=2, padding=0.005, margin=0.05, backend="jax", structural_threshold=0.9,
            structural_samples=200, seed=0, exclude_pairs=(), max_pairs=None, fit_kwargs={})


@pytest.fixture
def folder(tmp_path):
    before = stored_fit.folder()  # an in-process `vrrt` command earlier in this worker may have set one
    stored_fit.set_folder(str(tmp_path / "fits"))
    yield tmp_path / "fits"
    stored_fit.set_folder(before)


def test_primitives_round_trip_exactly():
    prims = fit_primitives("ur5e")
    back = stored_fit.primitives_from_json(json.loads(json.dumps(stored_fit.primitives_to_json(prims))))
    assert back == prims


def test_a_stored_fit_builds_the_same_checker_without_refitting(folder, monkeypatch):
    robot = get_robot("panda")  # it has structural pairs (in contact at the default pose)
    fresh = checker_lib._make_checker(robot, **ARGS)
    (stored,) = list(folder.iterdir())
    assert stored.suffix == ".json"

    def refit(*args, **kwargs):
        raise AssertionError("refitted although a stored fit exists")

    monkeypatch.setattr(checker_lib, "fit_primitives", refit)
    monkeypatch.setattr(checker_lib, "structural_pairs", refit)
    loaded = checker_lib._make_checker(robot, **ARGS)
    assert loaded.info.rows == fresh.info.rows
    plain = lambda pairs: [(b1, b2, why, None if np.isnan(f) else f) for b1, b2, why, f in pairs]  # noqa: E731
    assert plain(loaded.info.excluded_pairs) == plain(fresh.info.excluded_pairs)
    assert any(why.startswith("structural") for _, _, why, _ in loaded.info.excluded_pairs)
    qs = jnp.asarray(robot.random_q(np.random.default_rng(0), 16), jnp.float32)
    boxes = (jnp.asarray([[0.5, 0.0, 0.5], [5.0, 5.0, 5.0]]), jnp.full((2, 3), 0.05), jnp.tile(jnp.asarray([1.0, 0, 0, 0]), (2, 1)))
    dist = jax.vmap(lambda c, q: pair_distances(c, q, boxes), in_axes=(None, 0))
    np.testing.assert_array_equal(np.asarray(dist(loaded, qs)), np.asarray(dist(fresh, qs)))


def test_another_argument_misses_and_a_broken_file_is_refitted(folder):
    robot = get_robot("ur5e")
    key = stored_fit.fit_key(robot, {"padding": 0.005})
    assert stored_fit.fit_key(robot, {"padding": 0.006}) != key
    assert stored_fit.load(key) is None
    folder.mkdir()
    (folder / f"{key}.json").write_text("{not json")
    assert stored_fit.load(key) is None  # ignored, so make_checker fits again
    stored_fit.store(key, fit_primitives(robot), [(1, 2, "structural", 0.95)])
    prims, structural = stored_fit.load(key)
    assert prims == fit_primitives(robot) and structural == [(1, 2, "structural", 0.95)]


def test_off_by_default():
    """Importing the package (the Python API) stores nothing; only the command line turns it on.
    In a fresh interpreter: in this one a `vrrt` command run by another test may have set a folder."""
    code = ("import vrrt_jax, vrrt_jax.api; from vrrt_jax.collision import stored_fit; "
            "print(stored_fit.folder())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout.strip() == "None"
