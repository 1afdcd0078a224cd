"""The planner's rasterizer settings (``objective.planning_raster``) render the
shipped models exactly at the planner's image sizes: nothing dropped by a
static budget, the same image as compositing every tile with a budget no tile
can reach."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vrrt_jax.kinematics import make_kinematics
from vrrt_jax.models import load_shipped
from vrrt_jax.render.gaussians import render_q
from vrrt_jax.render.objective import planning_raster, visual_goal
from vrrt_jax.render.rasterize import RasterConfig


@pytest.mark.parametrize("size", [96, 240])
def test_shipped_models_render_without_overflow(robot, size):
    rg, kin, cam = load_shipped(robot), make_kinematics(robot), robot.camera(size)
    q = jnp.asarray(robot.q_start, jnp.float32)
    cfg = planning_raster(size)
    out = jax.jit(lambda q: render_q(rg, kin, q, cam, jnp.ones(3), cfg))(q)
    assert int(out.overflow) == 0
    exact = RasterConfig(tile_size=cfg.tile_size, max_gaussians_per_tile=4096, intersections_per_gaussian=32)
    ref = jax.jit(lambda q: render_q(rg, kin, q, cam, jnp.ones(3), exact))(q)
    assert int(ref.overflow) == 0
    np.testing.assert_allclose(out.rgb, ref.rgb, atol=1e-6)
    # The old fixed settings (16-px tiles, 256 per tile) dropped hits at these sizes.
    old = jax.jit(lambda q: render_q(rg, kin, q, cam, jnp.ones(3), RasterConfig(active_tile_fraction=0.5)))(q)
    assert int(old.overflow) > 0
    # The flat list's slots (``intersections_per_gaussian``) hold random poses too, not only the start.
    qs = jnp.asarray(robot.random_q(np.random.default_rng(1), 16), jnp.float32)
    overflow = jax.jit(jax.vmap(lambda q: render_q(rg, kin, q, cam, jnp.ones(3), cfg).overflow))(qs)
    assert np.all(np.asarray(overflow) == 0)


def test_settings_by_size_and_overrides(robot):
    assert planning_raster(96).tile_size == planning_raster(128).tile_size == 4
    assert planning_raster(192).tile_size == planning_raster(256).tile_size == 8
    assert planning_raster(480).tile_size == 16
    assert planning_raster(96).max_gaussians_per_tile >= planning_raster(240).max_gaussians_per_tile
    assert all(planning_raster(s).active_tile_fraction == 0.5 for s in (64, 240, 480))
    assert planning_raster(240, compositor="pallas", tile_groups=1) == dataclasses.replace(
        planning_raster(240), compositor="pallas", tile_groups=1)
    with pytest.raises(TypeError):
        planning_raster(96, no_such_field=1)
    with pytest.raises(ValueError):
        planning_raster(96, max_gaussians_per_tile=100)  # not a multiple of the chunk size
    goal = visual_goal(load_shipped(robot), make_kinematics(robot), robot.camera(64), np.ones((64, 64, 3), np.float32))
    assert goal.raster == planning_raster(64)
