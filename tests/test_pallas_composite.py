"""The Pallas compositor (``RasterConfig(compositor="pallas")``) against the XLA one.

On a CPU the kernels run in Pallas interpret mode (chosen automatically), so
these tests check the kernels' math and their plumbing (custom_vjp, jit, vmap),
not Triton. On a GPU machine the same tests run the Triton kernels (not done
yet: their first GPU run stopped on an import newer JAX removed, since fixed). ``test_kernels_lower_to_triton``
checks only that the kernels lower to Triton IR (the Pallas step before
Triton's own compiler).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from test_rasterize import enable_x64, layered_scene, make_camera, random_scene
from vrrt_jax.render import pallas_composite
from vrrt_jax.render.rasterize import (
    Gaussians,
    RasterConfig,
    _composite_custom,
    _tile_pixel_centres,
    rasterize,
)

# Small budgets so that a tile's list spans several chunks in a 20-Gaussian scene.
SMALL = RasterConfig(chunk_size=8, max_gaussians_per_tile=32, intersections_per_gaussian=9)
W, H = 40, 36  # 3 x 3 tiles, the last row and column partial


def pallas(cfg: RasterConfig) -> RasterConfig:
    return dataclasses.replace(cfg, compositor="pallas")


def render_both(g, cam, bg, cfg):
    xla = jax.jit(lambda g: rasterize(g, cam, bg, cfg))(g)
    pal = jax.jit(lambda g: rasterize(g, cam, bg, pallas(cfg)))(g)
    return xla, pal


def assert_images_equal(xla, pal):
    np.testing.assert_allclose(pal.rgb, xla.rgb, atol=1e-5)
    np.testing.assert_allclose(pal.alpha, xla.alpha, atol=1e-5)
    np.testing.assert_allclose(pal.depth, xla.depth, atol=1e-5 * max(1.0, float(np.max(xla.depth))))
    assert int(pal.overflow) == int(xla.overflow)


def corner_scene(n=20, seed=3):
    """Small Gaussians in the top-left corner of a 64 x 48 image: most of its 12 tiles are empty."""
    cam = make_camera(width=64, height=48)
    rng = np.random.default_rng(seed)
    eye = np.asarray(cam.position_world)
    R = np.asarray(cam.T_cam_world)[:3, :3]
    right, down, fwd = R[0], R[1], R[2]
    means = eye + 2.0 * fwd - 0.55 * right - 0.4 * down + rng.normal(size=(n, 3)) * 0.03
    g = Gaussians(
        means=jnp.asarray(means, jnp.float32),
        quats=jnp.asarray(rng.normal(size=(n, 4)), jnp.float32),
        scales=jnp.asarray(rng.uniform(0.008, 0.025, (n, 3)), jnp.float32),  # anisotropic: quats matter
        opacities=jnp.asarray(rng.uniform(0.3, 1.0, n), jnp.float32),
        colors=jnp.asarray(rng.uniform(size=(n, 3)), jnp.float32),
    )
    return g, cam


# ---------------------------------------------------------------------------
# Images.


@pytest.mark.parametrize("seed", [0, 1])
def test_images_match_xla(seed):
    g, cam = random_scene(seed, 20), make_camera(W, H)
    bg = jnp.asarray(np.random.default_rng(seed).uniform(size=(H, W, 3)), jnp.float32)
    for cfg in (SMALL, RasterConfig()):
        xla, pal = render_both(g, cam, bg, cfg)
        assert int(xla.overflow) == 0
        assert float(jnp.max(xla.alpha)) > 0.5  # not trivially empty
        assert_images_equal(xla, pal)


def test_overflow_and_early_stop_match_xla():
    """Opaque layers: pixels stop early, and tile lists beyond the budget are cut."""
    g, cam, bg = layered_scene(20), make_camera(W, H), jnp.ones(3)
    cut = RasterConfig(chunk_size=8, max_gaussians_per_tile=16, intersections_per_gaussian=9)
    for cfg in (SMALL, cut, RasterConfig()):  # the default drops hits past the intersection budget
        xla, pal = render_both(g, cam, bg, cfg)
        assert float(jnp.mean(xla.alpha > 0.999)) > 0.3  # many pixels hit the transmittance stop
        assert_images_equal(xla, pal)
    assert int(render_both(g, cam, bg, cut)[0].overflow) > 0
    assert int(render_both(g, cam, bg, RasterConfig())[0].overflow) > 0


def test_empty_tiles_and_active_tiles():
    g, cam = corner_scene()
    bg = jnp.asarray([0.2, 0.5, 0.9])
    xla, pal = render_both(g, cam, bg, SMALL)
    tiles_empty = np.asarray(xla.alpha).reshape(3, 16, 4, 16).max(axis=(1, 3)) == 0
    assert tiles_empty.sum() >= 6 and not tiles_empty.all()
    assert_images_equal(xla, pal)
    empty = np.asarray(pal.alpha) == 0  # pixels nothing reached show the background exactly
    np.testing.assert_array_equal(np.asarray(pal.rgb)[empty], np.broadcast_to(np.asarray(bg), pal.rgb.shape)[empty])
    half = dataclasses.replace(SMALL, active_tile_fraction=0.5)
    xla_h, pal_h = render_both(g, cam, bg, half)
    assert_images_equal(xla_h, pal_h)


def test_no_gaussians():
    g = jax.tree.map(lambda a: a[:0], random_scene(0, 5))
    out = rasterize(g, make_camera(W, H), jnp.full(3, 0.5), pallas(SMALL))
    np.testing.assert_array_equal(out.rgb, np.full((H, W, 3), 0.5, np.float32))


# ---------------------------------------------------------------------------
# Gradients.


def _loss(cfg, cam, seed=0):
    rng = np.random.default_rng(seed)
    target = jnp.asarray(rng.uniform(size=(cam.height, cam.width, 3)), jnp.float32)
    w_alpha = jnp.asarray(rng.uniform(size=(cam.height, cam.width)), jnp.float32)
    w_depth = jnp.asarray(rng.uniform(size=(cam.height, cam.width)) * 0.1, jnp.float32)

    def loss(g, bg):
        out = rasterize(g, cam, bg, cfg)
        return jnp.sum((out.rgb - target) ** 2) + jnp.sum(w_alpha * out.alpha) + jnp.sum(w_depth * out.depth)

    return loss


@pytest.mark.parametrize("scene", ["random", "layered", "corner"])
def test_gradients_match_xla_custom_vjp(scene):
    if scene == "corner":
        g, cam = corner_scene()
    else:
        g, cam = (random_scene(5, 20) if scene == "random" else layered_scene(20)), make_camera(W, H)
    bg = jnp.asarray([0.2, 0.5, 0.9], jnp.float32)
    grads = {
        name: jax.jit(jax.grad(_loss(cfg, cam), argnums=(0, 1)))(g, bg)
        for name, cfg in (("xla", SMALL), ("pallas", pallas(SMALL)))
    }
    (gx, bx), (gp, bp) = grads["xla"], grads["pallas"]
    for key in ("means", "colors", "opacities", "scales", "quats"):
        ref = np.asarray(getattr(gx, key))
        scale = np.abs(ref).max()
        assert scale > 0, key
        np.testing.assert_allclose(getattr(gp, key), ref, rtol=1e-4, atol=2e-5 * scale, err_msg=key)
    np.testing.assert_allclose(bp, bx, rtol=1e-5)


def test_compositor_vjp_on_feature_tables():
    """Straight on [tiles, budget, F] tables with chosen counts: an empty tile, a
    full one, one ending mid-chunk, one whose pixels all stop after a few
    opaque Gaussians (the kernel's early exit), and garbage in the padding."""
    cfg = RasterConfig(chunk_size=8, max_gaussians_per_tile=32)
    ts, B = cfg.tile_size, cfg.max_gaussians_per_tile
    counts = np.array([0, 32, 13, 30, 5], np.int32)
    T = len(counts)
    pix = jnp.asarray(_tile_pixel_centres(T, 1, ts), jnp.float32)  # tiles side by side
    rng = np.random.default_rng(0)
    feats = np.zeros((T, B, 10), np.float32)
    for t in range(T):
        feats[t, :, 0] = t * ts + rng.uniform(-4, 20, B)  # means
        feats[t, :, 1] = rng.uniform(-4, 20, B)
        s = rng.uniform(2.0, 8.0, (B, 2))  # axis-aligned std devs, plus a correlation
        rho = rng.uniform(-0.6, 0.6, B)
        det = (s[:, 0] * s[:, 1]) ** 2 * (1 - rho**2)
        feats[t, :, 2] = s[:, 1] ** 2 / det
        feats[t, :, 3] = -rho * s[:, 0] * s[:, 1] / det
        feats[t, :, 4] = s[:, 0] ** 2 / det
        feats[t, :, 5] = rng.uniform(0.05, 1.0, B)
        feats[t, :, 6:9] = rng.uniform(size=(B, 3))
        feats[t, :, 9] = np.sort(rng.uniform(1.0, 3.0, B))
    feats[3, :, 2:5] = [1e-4, 0.0, 1e-4]  # tile 3: huge and near opaque -> every pixel stops
    feats[3, :, 5] = 0.95  # after 4 or 5 Gaussians (alpha 0.91-0.95; not at a rounding tie)
    padding = counts[:, None] <= np.arange(B)
    feats[padding] += rng.normal(size=(int(padding.sum()), 10)) * 5  # must be ignored
    feats = jnp.asarray(feats)
    counts = jnp.asarray(counts)

    starts = jnp.arange(T, dtype=jnp.int32) * B  # the XLA compositor reads the table as one flat list
    out_x, vjp_x = jax.vjp(lambda f: _composite_custom(cfg, f.reshape(T * B, 10), starts, counts, pix), feats)
    out_p, vjp_p = jax.vjp(lambda f: pallas_composite.composite(pallas(cfg), f, counts, pix), feats)
    for a, b in zip(out_p, out_x):
        np.testing.assert_allclose(a, b, atol=1e-5)
    rgb, depth, trans = out_x
    assert np.all(np.asarray(trans[0]) == 1.0)  # the empty tile
    assert np.all(np.asarray(trans[3]) <= 1e-2)  # stopped after a few Gaussians
    cot = tuple(jnp.asarray(rng.normal(size=x.shape), jnp.float32) for x in out_x)
    (gx,), (gp,) = vjp_x(cot), vjp_p(cot)
    gx, gp = np.asarray(gx), np.asarray(gp)
    assert np.all(gp[0] == 0) and np.all(gp[3, 8:] == 0)  # nothing reached past the stop
    assert np.all(gp[padding] == 0)
    for f in range(10):
        scale = np.abs(gx[..., f]).max()
        assert scale > 0, f
        np.testing.assert_allclose(gp[..., f], gx[..., f], rtol=1e-4, atol=2e-5 * scale, err_msg=f"feature {f}")


# ---------------------------------------------------------------------------
# Transformations, validation, lowering.


def test_jit_and_vmap_over_cameras_and_means():
    g = random_scene(13, 20)
    cams = [make_camera(W, H, eye=e) for e in [(2.5, 0.4, 0.9), (0.3, 2.4, 1.0)]]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *cams)
    bg = jnp.ones(3)
    cfg = pallas(SMALL)
    batched = jax.jit(jax.vmap(lambda cam: rasterize(g, cam, bg, cfg)))(stacked)
    for i, cam in enumerate(cams):
        ref = rasterize(g, cam, bg, SMALL)
        np.testing.assert_allclose(batched.rgb[i], ref.rgb, atol=1e-5)
        np.testing.assert_allclose(batched.depth[i], ref.depth, atol=1e-5 * float(np.max(ref.depth)))

    offsets = jnp.asarray(np.random.default_rng(0).normal(size=(2, 1, 3)) * 0.1, jnp.float32)

    def loss(offset, cfg):
        out = rasterize(dataclasses.replace(g, means=g.means + offset), cams[0], bg, cfg)
        return jnp.sum(out.rgb**2) + jnp.sum(out.depth)

    values, grads = jax.jit(jax.vmap(jax.value_and_grad(lambda o: loss(o, cfg))))(offsets)
    for i in range(2):
        v, gr = jax.jit(jax.value_and_grad(lambda o: loss(o, SMALL)))(offsets[i])
        np.testing.assert_allclose(values[i], v, rtol=1e-5)
        np.testing.assert_allclose(grads[i], gr, rtol=1e-4, atol=2e-5 * np.abs(gr).max())


def _pallas_grids(jaxpr):
    """The grid of every pallas_call in ``jaxpr`` and its sub-jaxprs."""
    grids = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "pallas_call":
            grids.append(tuple(eqn.params["grid_mapping"].grid))
        for v in eqn.params.values():
            for sub in v if isinstance(v, (tuple, list)) else (v,):
                inner = getattr(sub, "jaxpr", sub)
                if isinstance(inner, jax.extend.core.Jaxpr):
                    grids += _pallas_grids(inner)
    return grids


def test_vmap_folds_the_batch_into_the_tile_grid():
    """A vmapped kernel (a second grid axis) crashed XLA's GPU compiler; the batch is folded into the tiles."""
    g = random_scene(13, 20)
    cams = [make_camera(W, H, eye=e) for e in [(2.5, 0.4, 0.9), (0.3, 2.4, 1.0), (1.5, 1.5, 1.2)]]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *cams)
    bg = jnp.ones(3)
    cfg = pallas(SMALL)

    def loss(o, cam):
        return jnp.sum(rasterize(g, dataclasses.replace(cam, fx=cam.fx + o), bg, cfg).rgb ** 2)

    single = _pallas_grids(jax.make_jaxpr(jax.value_and_grad(loss))(0.0, cams[0]).jaxpr)
    batched = _pallas_grids(jax.make_jaxpr(jax.vmap(jax.value_and_grad(loss)))(jnp.zeros(3), stacked).jaxpr)
    assert len(single) == len(batched) >= 2  # forward and backward
    assert all(len(grid) == 1 for grid in batched), batched
    assert sorted(b[0] for b in batched) == sorted(3 * s[0] for s in single)


def test_config_validation():
    assert RasterConfig().compositor == "xla"  # never the default
    from vrrt_jax.render.objective import planning_raster

    assert planning_raster(96).compositor == planning_raster(480).compositor == "xla"
    with pytest.raises(ValueError, match="compositor"):
        RasterConfig(compositor="triton")
    with pytest.raises(ValueError, match="custom_vjp"):
        RasterConfig(compositor="pallas", custom_vjp=False)
    with pytest.raises(ValueError, match="tile_size"):
        RasterConfig(compositor="pallas", tile_size=12)
    with pytest.raises(ValueError, match="chunk_size"):
        RasterConfig(compositor="pallas", chunk_size=24, max_gaussians_per_tile=96)
    hash(pallas(SMALL))


def test_float64_is_refused():
    with enable_x64():
        g = random_scene(0, 5, dtype=np.float64)
        with pytest.raises(ValueError, match="float32"):
            jax.eval_shape(lambda g: rasterize(g, make_camera(W, H), jnp.zeros(3), pallas(SMALL)), g)


def test_kernels_lower_to_triton():
    """Both kernels lower to Triton IR for CUDA (checked on a CPU-only jaxlib).

    This is the Pallas -> Triton-IR step only; Triton's compiler (TTIR -> PTX)
    and the GPU run are not exercised here."""
    pytest.importorskip("jax._src.lib.triton")
    cfg = pallas(RasterConfig())
    T, B, P = 4, cfg.max_gaussians_per_tile, cfg.tile_size**2
    S = jax.ShapeDtypeStruct
    f32, i32 = jnp.float32, jnp.int32
    feats, counts, pix = S((T, 10, B), f32), S((T, 1), i32), S((T, 2, P), f32)
    per_pixel = S((T, P), f32)
    fwd = jax.jit(lambda *a: pallas_composite._forward(cfg, *a, interpret=False))
    bwd = jax.jit(lambda *a: pallas_composite._backward(cfg, *a, interpret=False))
    lowered = [
        fwd.trace(feats, counts, pix).lower(lowering_platforms=("cuda",)),
        bwd.trace(feats, counts, pix, per_pixel, S((T, P), i32), S((T, 3, P), f32), per_pixel, per_pixel).lower(
            lowering_platforms=("cuda",)
        ),
    ]
    for low in lowered:
        assert "__gpu$xla.gpu.triton" in low.as_text()
