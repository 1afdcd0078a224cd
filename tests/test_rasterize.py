"""Tests for the tile-based Gaussian rasterizer against slow, obvious references.

* ``reference_render``: NumPy float64, a Python loop over pixels; at each pixel
  the Gaussians whose tile rectangle contains the pixel's tile are sorted by
  depth and composited with gsplat's rules.
* ``dense_render``: the same rules in plain JAX (every pixel against every
  Gaussian, a scan in depth order), differentiated by ordinary autodiff.

Both share ``ref_project``, an implementation of the projection written
independently of the module (``xp`` is numpy or jax.numpy).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vrrt_jax.camera import Camera, look_at, project
from vrrt_jax.render.rasterize import (
    Gaussians,
    RasterConfig,
    project_gaussians,
    quat_to_rotmat,
    rasterize,
)

W, H = 40, 36  # not multiples of 16
CFG = RasterConfig()


@contextlib.contextmanager
def enable_x64():
    """float64 inside the block (jax.experimental.enable_x64 is gone from newer JAX)."""
    before = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", before)


@functools.lru_cache(maxsize=None)
def jit_render(config=CFG):
    """A jitted rasterize for ``config``, shared so compiled shapes are reused."""
    return jax.jit(functools.partial(rasterize, config=config))


# ---------------------------------------------------------------------------
# References.


def ref_quat_rot(xp, q):
    q = q / xp.sqrt(xp.sum(q * q, axis=-1, keepdims=True))
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return xp.stack(
        [
            xp.stack([w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            xp.stack([2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)], -1),
            xp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z], -1),
        ],
        -2,
    )


def ref_project(xp, means, quats, scales, fx, fy, cx, cy, T, width, height, cfg):
    """Returns means2d [N,2], conic [N,3], depth [N], valid [N], tile rect (x0, x1, y0, y1)."""
    R, t = T[:3, :3], T[:3, 3]
    p = means @ R.T + t
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    front = z >= cfg.near
    z = xp.where(front, z, 1.0)
    Rq = ref_quat_rot(xp, quats)
    sigma_world = (Rq * scales[:, None, :] ** 2) @ xp.swapaxes(Rq, 1, 2)
    sigma_cam = R @ sigma_world @ R.T
    mx = width / fx * (0.5 * cfg.jacobian_clip)
    my = height / fy * (0.5 * cfg.jacobian_clip)
    xz = xp.clip(x / z, -cx / fx - mx, (width - cx) / fx + mx)
    yz = xp.clip(y / z, -cy / fy - my, (height - cy) / fy + my)
    zero = 0.0 * z
    J = xp.stack(
        [xp.stack([fx / z, zero, -fx * xz / z], -1), xp.stack([zero, fy / z, -fy * yz / z], -1)], -2
    )
    cov = J @ sigma_cam @ xp.swapaxes(J, 1, 2)
    a, b, c = cov[:, 0, 0] + cfg.eps2d, cov[:, 0, 1], cov[:, 1, 1] + cfg.eps2d
    det = a * c - b * b
    conic = xp.stack([c / det, -b / det, a / det], -1)
    u, v = fx * x / z + cx, fy * y / z + cy
    if xp is jnp:
        a, c, det, u_, v_ = (jax.lax.stop_gradient(q) for q in (a, c, det, u, v))
    else:
        u_, v_ = u, v
    mid = 0.5 * (a + c)
    radius = xp.ceil(3.0 * xp.sqrt(mid + xp.sqrt(xp.maximum(0.01, mid * mid - det))))
    valid = front & (det > 0) & (u_ + radius > 0) & (u_ - radius < width) & (v_ + radius > 0) & (v_ - radius < height)
    ts = cfg.tile_size
    tx, ty = -(-width // ts), -(-height // ts)
    x0 = xp.clip(xp.floor(u_ / ts - radius / ts), 0, tx)
    x1 = xp.clip(xp.ceil(u_ / ts + radius / ts), 0, tx)
    y0 = xp.clip(xp.floor(v_ / ts - radius / ts), 0, ty)
    y1 = xp.clip(xp.ceil(v_ / ts + radius / ts), 0, ty)
    return xp.stack([u, v], -1), conic, p[:, 2], valid, (x0, x1, y0, y1)


def _np_camera(cam):
    return [float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy), np.asarray(cam.T_cam_world, np.float64)]


def reference_render(g: Gaussians, cam: Camera, bg, cfg=CFG):
    """NumPy float64, one pixel at a time.

    Returns rgb [H,W,3], alpha [H,W], depth [H,W], stopped [H,W] (the pixel hit
    the transmittance stop)."""
    f64 = lambda a: np.asarray(a, np.float64)
    means2d, conic, depth, valid, (x0, x1, y0, y1) = ref_project(
        np, f64(g.means), f64(g.quats), f64(g.scales), *_np_camera(cam), cam.width, cam.height, cfg
    )
    opac, col = f64(g.opacities), f64(g.colors)
    order = np.argsort(np.where(valid, depth, np.inf), kind="stable")
    order = order[valid[order]]
    bg = np.broadcast_to(f64(bg), (cam.height, cam.width, 3))
    rgb = np.zeros((cam.height, cam.width, 3))
    alpha = np.zeros((cam.height, cam.width))
    dimg = np.zeros((cam.height, cam.width))
    stopped = np.zeros((cam.height, cam.width), bool)
    ts = cfg.tile_size
    for v in range(cam.height):
        for u in range(cam.width):
            tx, ty = u // ts, v // ts
            o = order
            cand = o[(x0[o] <= tx) & (tx < x1[o]) & (y0[o] <= ty) & (ty < y1[o])]  # depth order
            dx = means2d[cand, 0] - (u + 0.5)
            dy = means2d[cand, 1] - (v + 0.5)
            ca, cb, cc = conic[cand, 0], conic[cand, 1], conic[cand, 2]
            sig = 0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
            al = np.minimum(cfg.max_alpha, opac[cand] * np.exp(-sig))
            T, C, D = 1.0, np.zeros(3), 0.0
            for k, i in enumerate(cand):
                if sig[k] < 0 or al[k] < cfg.min_alpha:
                    continue
                T_next = T * (1.0 - al[k])
                if T_next <= cfg.min_transmittance:
                    stopped[v, u] = True
                    break
                C += col[i] * al[k] * T
                D += depth[i] * al[k] * T
                T = T_next
            rgb[v, u] = C + T * bg[v, u]
            alpha[v, u] = 1.0 - T
            dimg[v, u] = D / (1.0 - T) if T < 1.0 else 0.0
    return rgb, alpha, dimg, stopped


def dense_render(g: Gaussians, cam: Camera, bg, cfg=CFG):
    """Plain-JAX reference (no tiles lists, no custom_vjp), same rules; differentiable."""
    means2d, conic, depth, valid, (x0, x1, y0, y1) = ref_project(
        jnp, g.means, g.quats, g.scales, cam.fx, cam.fy, cam.cx, cam.cy, cam.T_cam_world, cam.width, cam.height, cfg
    )
    vv, uu = np.mgrid[: cam.height, : cam.width]
    pu, pv = (uu.ravel() + 0.5), (vv.ravel() + 0.5)
    ptx, pty = uu.ravel() // cfg.tile_size, vv.ravel() // cfg.tile_size
    order = jnp.argsort(jnp.where(valid, jax.lax.stop_gradient(depth), jnp.inf))

    def step(carry, i):
        T, done, C, D = carry
        member = valid[i] & (x0[i] <= ptx) & (ptx < x1[i]) & (y0[i] <= pty) & (pty < y1[i])
        dx, dy = means2d[i, 0] - pu, means2d[i, 1] - pv
        sig = 0.5 * (conic[i, 0] * dx * dx + conic[i, 2] * dy * dy) + conic[i, 1] * dx * dy
        al = jnp.minimum(cfg.max_alpha, g.opacities[i] * jnp.exp(-jnp.maximum(sig, 0.0)))
        ok = member & (sig >= 0) & (al >= cfg.min_alpha) & ~done
        stop = ok & (T * (1 - al) <= cfg.min_transmittance)
        a = jnp.where(ok & ~stop, al, 0.0)
        C = C + (a * T)[:, None] * g.colors[i]
        D = D + a * T * depth[i]
        return (T * (1 - a), done | stop, C, D), None

    P = cam.height * cam.width
    dt = g.means.dtype
    init = (jnp.ones(P, dt), jnp.zeros(P, bool), jnp.zeros((P, 3), dt), jnp.zeros(P, dt))
    (T, _, C, D), _ = jax.lax.scan(step, init, order)
    T = T.reshape(cam.height, cam.width)
    alpha = 1 - T
    rgb = C.reshape(cam.height, cam.width, 3) + T[..., None] * jnp.broadcast_to(bg, (cam.height, cam.width, 3))
    d = jnp.where(alpha > 0, D.reshape(alpha.shape) / jnp.where(alpha > 0, alpha, 1.0), 0.0)
    return rgb, alpha, d


# ---------------------------------------------------------------------------
# Scenes.


def make_camera(width=W, height=H, eye=(2.5, 0.4, 0.9)):
    return look_at(eye, (0.0, 0.0, 0.2), fovy_deg=50.0, width=width, height=height)


def random_scene(seed, n, dtype=np.float32, behind=0.1, near_cam=2):
    """Anisotropic, overlapping Gaussians around the target; some off-screen,
    some behind the camera, a few very close to it (large on screen)."""
    rng = np.random.default_rng(seed)
    eye = np.array([2.5, 0.4, 0.9])
    target = np.array([0.0, 0.0, 0.2])
    means = target + rng.normal(size=(n, 3)) * 0.6
    k = int(behind * n)
    means[:k] = eye + (eye - target) * rng.uniform(0.1, 1.0, size=(k, 1)) + rng.normal(size=(k, 3)) * 0.2
    means[k : k + near_cam] = eye + (target - eye) * rng.uniform(0.05, 0.15, size=(near_cam, 1))
    g = Gaussians(
        means=means,
        quats=rng.normal(size=(n, 4)),
        scales=np.exp(rng.normal(size=(n, 3)) * 0.6) * 0.04,
        opacities=rng.uniform(0.05, 1.0, size=n),
        colors=rng.uniform(size=(n, 3)),
    )
    return jax.tree.map(lambda a: jnp.asarray(a, dtype), g)


def subset(g: Gaussians, idx) -> Gaussians:
    return jax.tree.map(lambda a: a[np.asarray(idx)], g)


# ---------------------------------------------------------------------------
# Forward against the NumPy reference.


@pytest.mark.parametrize("seed,n", [(0, 30), (1, 120), (2, 200)])
def test_matches_numpy_reference(seed, n):
    g = random_scene(seed, n)
    cam = make_camera()
    rng = np.random.default_rng(100 + seed)
    bg = jnp.asarray(rng.uniform(size=(H, W, 3)) if seed % 2 else rng.uniform(size=3), jnp.float32)
    out = jit_render()(g, cam, bg)
    rgb, alpha, depth, stopped = reference_render(g, cam, bg)
    assert int(out.overflow) == 0
    np.testing.assert_allclose(out.rgb, rgb, atol=5e-5)
    np.testing.assert_allclose(out.alpha, alpha, atol=5e-5)
    np.testing.assert_allclose(out.depth, depth, atol=5e-5 * np.max(depth), rtol=1e-5)
    assert alpha.max() > 0.9  # the scene is not trivially transparent


def layered_scene(n=30):
    """Opaque overlapping layers: most pixels hit the transmittance stop."""
    return Gaussians(
        means=jnp.asarray(np.linspace([0.6, 0, 0.2], [-0.6, 0.1, 0.3], n), jnp.float32),
        quats=jnp.asarray(np.random.default_rng(1).normal(size=(n, 4)), jnp.float32),
        scales=jnp.asarray(np.random.default_rng(2).uniform(0.4, 0.8, size=(n, 3)), jnp.float32),
        opacities=jnp.linspace(1.0, 0.7, n),
        colors=jnp.asarray(np.random.default_rng(0).uniform(size=(n, 3)), jnp.float32),
    )


# 30 Gaussians covering all 9 tiles need more than the default 30 * 8 + 9 hits.
LAYERED_CFG = RasterConfig(intersections_per_gaussian=9)


def test_transmittance_stop_rule_is_exercised():
    cam, g, bg = make_camera(), layered_scene(), jnp.ones(3)
    assert int(jit_render()(g, cam, bg).overflow) > 0
    out = jit_render(LAYERED_CFG)(g, cam, bg)
    assert int(out.overflow) == 0
    rgb, alpha, depth, stopped = reference_render(g, cam, bg)
    np.testing.assert_allclose(out.rgb, rgb, atol=5e-5)
    np.testing.assert_allclose(out.alpha, alpha, atol=5e-5)
    np.testing.assert_allclose(out.depth, depth, rtol=1e-5, atol=1e-4)
    assert np.all(out.alpha <= 1.0) and np.mean(stopped) > 0.3


def test_chunking_and_budget_settings_agree():
    g, cam, bg = random_scene(3, 150), make_camera(), jnp.zeros(3)
    base = jit_render()(g, cam, bg)
    for cfg in [
        RasterConfig(chunk_size=8, max_gaussians_per_tile=512),
        RasterConfig(chunk_size=64, max_gaussians_per_tile=256),
        RasterConfig(custom_vjp=False),
    ]:
        out = jit_render(cfg)(g, cam, bg)
        assert int(out.overflow) == 0
        np.testing.assert_allclose(out.rgb, base.rgb, atol=2e-6)
        np.testing.assert_allclose(out.depth, base.depth, atol=2e-5)


def test_dense_jax_reference_matches_numpy():
    g, cam, bg = random_scene(4, 60), make_camera(), jnp.full(3, 0.5)
    rgb, alpha, depth = jax.jit(dense_render)(g, cam, bg)
    rgb_np, alpha_np, depth_np, _ = reference_render(g, cam, bg)
    np.testing.assert_allclose(rgb, rgb_np, atol=5e-5)
    np.testing.assert_allclose(alpha, alpha_np, atol=5e-5)
    np.testing.assert_allclose(depth, depth_np, rtol=1e-5, atol=1e-4)


# ---------------------------------------------------------------------------
# Gradients.


def _loss_fn(render, cam, seed=0):
    rng = np.random.default_rng(seed)
    target = rng.uniform(size=(cam.height, cam.width, 3))
    w_alpha = rng.uniform(size=(cam.height, cam.width))
    w_depth = rng.uniform(size=(cam.height, cam.width)) * 0.1

    def loss(params):
        g = Gaussians(**{k: params[k] for k in ("means", "quats", "scales", "opacities", "colors")})
        rgb, alpha, depth = render(g, cam, params["background"])
        return jnp.sum((rgb - target) ** 2) + jnp.sum(w_alpha * alpha) + jnp.sum(w_depth * depth)

    return loss


def _params(g: Gaussians, bg):
    return dict(dataclasses.asdict(g), background=bg)


def _ras(config):
    return lambda g, cam, bg: rasterize(g, cam, bg, config)[:3]


@pytest.mark.parametrize("scene", ["random", "layered"])
def test_custom_vjp_matches_autodiff_and_dense_reference(scene):
    g, cam = (random_scene(5, 80) if scene == "random" else layered_scene()), make_camera()
    params = _params(g, jnp.asarray([0.2, 0.5, 0.9], jnp.float32))
    cfg = LAYERED_CFG
    assert int(jax.jit(rasterize, static_argnums=3)(g, cam, params["background"], cfg).overflow) == 0
    grads = {
        name: jax.jit(jax.grad(_loss_fn(render, cam)))(params)
        for name, render in [
            ("custom", _ras(cfg)),
            ("autodiff", _ras(dataclasses.replace(cfg, custom_vjp=False))),
            ("dense", dense_render),
        ]
    }
    for key in params:
        ref = np.asarray(grads["dense"][key])
        scale = np.abs(ref).max()
        assert scale > 0, key
        for name in ("custom", "autodiff"):
            np.testing.assert_allclose(grads[name][key], ref, atol=2e-4 * scale, err_msg=f"{name} {key}")


def test_gradients_match_finite_differences_x64():
    with enable_x64():
        g = random_scene(6, 50, dtype=np.float64)
        cam = make_camera()
        params = _params(g, jnp.asarray([0.3, 0.6, 0.1], jnp.float64))
        loss = jax.jit(_loss_fn(_ras(CFG), cam, seed=1))
        grads = jax.jit(jax.grad(_loss_fn(_ras(CFG), cam, seed=1)))(params)
        rng = np.random.default_rng(7)
        eps = 1e-6
        for key, value in params.items():
            assert grads[key].dtype == jnp.float64
            assert np.all(np.isfinite(grads[key]))
            for _ in range(2):
                d = jnp.asarray(rng.normal(size=value.shape))
                d = d / jnp.linalg.norm(d)
                plus = dict(params, **{key: value + eps * d})
                minus = dict(params, **{key: value - eps * d})
                fd = (loss(plus) - loss(minus)) / (2 * eps)
                analytic = jnp.sum(grads[key] * d)
                np.testing.assert_allclose(analytic, fd, rtol=1e-4, atol=1e-6, err_msg=key)


# ---------------------------------------------------------------------------
# Geometry.


def test_projection_matches_camera_project():
    """A Gaussian's centre lands where camera.project puts it (half-pixel centres)."""
    rng = np.random.default_rng(8)
    cam = make_camera(48, 48)
    render = jit_render()
    R = np.asarray(cam.T_cam_world)[:3, :3]
    eye = np.asarray(cam.position_world)
    for _ in range(4):
        # A point at a random pixel position, depth 2 m.
        u, v = rng.uniform(12, 36, size=2)
        ray_cam = np.array([(u - float(cam.cx)) / float(cam.fx), (v - float(cam.cy)) / float(cam.fy), 1.0])
        mean = eye + R.T @ (2.0 * ray_cam)
        uv, _ = project(cam, jnp.asarray(mean, jnp.float32))
        np.testing.assert_allclose(uv, [u, v], atol=1e-3)
        sigma_px = 2.5
        g = Gaussians(
            means=jnp.asarray(mean[None], jnp.float32),
            quats=jnp.array([[1.0, 0, 0, 0]]),
            scales=jnp.full((1, 3), sigma_px * 2.0 / float(cam.fy)),
            opacities=jnp.array([0.5]),
            colors=jnp.ones((1, 3)),
        )
        alpha = np.asarray(render(g, cam, jnp.zeros(3)).alpha, np.float64)
        # log(alpha) is an exact quadratic in the pixel centre: fit it, find its peak.
        vv, uu = np.nonzero(alpha > 0.01)
        pu, pv = uu + 0.5, vv + 0.5
        A = np.stack([np.ones_like(pu), pu, pv, pu * pu, pu * pv, pv * pv], -1)
        c = np.linalg.lstsq(A, np.log(alpha[vv, uu]), rcond=None)[0]
        peak = np.linalg.solve([[2 * c[3], c[4]], [c[4], 2 * c[5]]], [-c[1], -c[2]])
        np.testing.assert_allclose(peak, np.asarray(uv), atol=2e-3)
        # A tiny Gaussian peaks in the pixel that contains its projection.
        g_tiny = dataclasses.replace(g, scales=jnp.full((1, 3), 1e-5), opacities=jnp.array([1.0]))
        a_tiny = np.asarray(render(g_tiny, cam, jnp.zeros(3)).alpha)
        assert np.unravel_index(np.argmax(a_tiny), a_tiny.shape) == (int(v), int(u))


def test_project_gaussians_matches_reference():
    g, cam = random_scene(9, 100), make_camera()
    proj = jax.jit(project_gaussians)(g, cam)
    f64 = lambda a: np.asarray(a, np.float64)
    means2d, conic, depth, valid, _ = ref_project(
        np, f64(g.means), f64(g.quats), f64(g.scales), *_np_camera(cam), W, H, CFG
    )
    np.testing.assert_array_equal(proj.valid, valid)
    v = valid
    np.testing.assert_allclose(proj.means2d[v], means2d[v], rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(proj.conics[v], conic[v], rtol=2e-4, atol=1e-6)
    np.testing.assert_allclose(proj.depths, depth, rtol=1e-5, atol=1e-6)
    R = quat_to_rotmat(g.quats)
    np.testing.assert_allclose(R @ jnp.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)


def test_occluded_gaussian_changes_nothing():
    """Behind a full-screen opaque wall, nothing shows: the second wall layer
    would take T to 0.01 * 0.01 <= 1e-4, so every pixel stops there."""
    cam = make_camera()
    eye = np.asarray(cam.position_world)
    fwd = np.asarray(cam.T_cam_world)[2, :3]
    wall = Gaussians(
        means=jnp.asarray([eye + 1.0 * fwd, eye + 1.1 * fwd], jnp.float32),
        quats=jnp.tile(jnp.array([1.0, 0, 0, 0]), (2, 1)),
        scales=jnp.full((2, 3), 30.0),
        opacities=jnp.ones(2),
        colors=jnp.array([[0.2, 0.3, 0.4], [0.9, 0.1, 0.1]]),
    )
    hidden = random_scene(10, 40, behind=0.0, near_cam=0)
    both = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), wall, hidden)
    render = jit_render()
    a = render(wall, cam, jnp.ones(3))
    b = render(both, cam, jnp.ones(3))
    np.testing.assert_allclose(a.alpha, 0.99, atol=1e-6)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.depth, b.depth)


# ---------------------------------------------------------------------------
# Budgets and overflow.


def test_tile_budget_overflow():
    rng = np.random.default_rng(11)
    cam = make_camera()
    n = 100
    # Small Gaussians crowded into the image centre: one or a few tiles.
    eye = np.asarray(cam.position_world)
    fwd = np.asarray(cam.T_cam_world)[2, :3]
    g = Gaussians(
        means=jnp.asarray(eye + 2.0 * fwd + rng.normal(size=(n, 3)) * 0.01, jnp.float32),
        quats=jnp.asarray(rng.normal(size=(n, 4)), jnp.float32),
        scales=jnp.full((n, 3), 0.005),
        opacities=jnp.full(n, 0.05),
        colors=jnp.asarray(rng.uniform(size=(n, 3)), jnp.float32),
    )
    bg = jnp.zeros(3)
    small = jit_render(RasterConfig(max_gaussians_per_tile=32))(g, cam, bg)
    exact = jit_render(RasterConfig(max_gaussians_per_tile=128))(g, cam, bg)
    assert int(small.overflow) > 0
    assert int(exact.overflow) == 0
    rgb, *_ = reference_render(g, cam, bg)
    np.testing.assert_allclose(exact.rgb, rgb, atol=5e-5)
    assert np.abs(np.asarray(small.rgb) - rgb).max() > 1e-3


def test_intersection_budget_drops_back_most():
    """With room for one full-screen Gaussian only, the front-most one is rendered."""
    cam = make_camera()
    eye = np.asarray(cam.position_world)
    fwd = np.asarray(cam.T_cam_world)[2, :3]
    n = 5
    depths = np.array([3.0, 1.0, 2.0, 5.0, 4.0])
    g = Gaussians(
        means=jnp.asarray(eye + depths[:, None] * fwd, jnp.float32),
        quats=jnp.tile(jnp.array([1.0, 0, 0, 0]), (n, 1)),
        scales=jnp.full((n, 3), 2.0),
        opacities=jnp.full(n, 0.5),
        colors=jnp.asarray(np.random.default_rng(0).uniform(size=(n, 3)), jnp.float32),
    )
    cfg = RasterConfig(intersections_per_gaussian=0)  # budget = num_tiles = 9
    out = jit_render(cfg)(g, cam, jnp.ones(3))
    front = jit_render()(subset(g, [1]), cam, jnp.ones(3))
    num_tiles = 3 * 3
    assert int(out.overflow) == n * num_tiles - num_tiles
    np.testing.assert_allclose(out.rgb, front.rgb, atol=1e-6)
    full = jit_render()(g, cam, jnp.ones(3))
    assert int(full.overflow) == 0


# ---------------------------------------------------------------------------
# Compositing, batching, robustness.


def test_background_image_and_alpha_range():
    g, cam = random_scene(12, 80, near_cam=0), make_camera()
    bg_img = jnp.asarray(np.random.default_rng(1).uniform(size=(H, W, 3)), jnp.float32)
    render = jit_render()
    out_img = render(g, cam, bg_img)
    out_black = render(g, cam, jnp.zeros(3))
    np.testing.assert_allclose(out_img.rgb, out_black.rgb + (1 - out_img.alpha)[..., None] * bg_img, atol=1e-6)
    assert np.all(out_img.alpha >= 0) and np.all(out_img.alpha <= 1)
    empty = np.asarray(out_img.alpha) == 0
    assert empty.any()
    np.testing.assert_array_equal(np.asarray(out_img.rgb)[empty], np.asarray(bg_img)[empty])
    assert np.all(np.asarray(out_img.depth)[empty] == 0)


def test_vmap_over_cameras_and_means():
    g = random_scene(13, 60)
    cams = [make_camera(eye=e) for e in [(2.5, 0.4, 0.9), (0.3, 2.4, 1.0), (-2.0, -1.0, 0.5)]]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *cams)
    bg = jnp.ones(3)
    batched = jax.jit(jax.vmap(lambda cam: rasterize(g, cam, bg)))(stacked)
    single = jit_render()
    for i, cam in enumerate(cams):
        out = single(g, cam, bg)
        np.testing.assert_allclose(batched.rgb[i], out.rgb, atol=1e-6)
        np.testing.assert_allclose(batched.depth[i], out.depth, rtol=2e-5, atol=1e-5)
    offsets = jnp.asarray(np.random.default_rng(0).normal(size=(3, 1, 3)) * 0.1, jnp.float32)

    def loss(offset):
        out = rasterize(dataclasses.replace(g, means=g.means + offset), cams[0], bg)
        return jnp.sum(out.rgb**2)

    values, grads = jax.jit(jax.vmap(jax.value_and_grad(loss)))(offsets)
    for i in range(3):
        v, gr = jax.jit(jax.value_and_grad(loss))(offsets[i])
        np.testing.assert_allclose(values[i], v, rtol=1e-5)
        np.testing.assert_allclose(grads[i], gr, rtol=1e-4, atol=1e-4 * np.abs(gr).max())


def _all_finite(tree):
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree))


def test_degenerate_inputs_are_nan_free():
    cam = make_camera()
    eye = np.asarray(cam.position_world)
    fwd = np.asarray(cam.T_cam_world)[2, :3]
    g0 = random_scene(14, 40, behind=0.0, near_cam=0)  # all in front of cam
    g = g0
    means = np.asarray(g.means).copy()
    means[0] = eye  # at the camera centre (depth 0)
    means[1] = eye - fwd  # behind
    means[2] = eye + 0.01 * fwd  # exactly at the near plane
    means[3] = eye + 0.0101 * fwd + [0.3, 0.0, 0.0]  # just past near, far off-axis
    quats = np.asarray(g.quats).copy()
    quats[4:8] = 0.0  # zero quaternions
    scales = np.asarray(g.scales).copy()
    scales[8:12] = 0.0  # zero scales (flat or point Gaussians)
    scales[12, :2] = 0.0
    opac = np.asarray(g.opacities).copy()
    opac[13] = 0.0
    g = Gaussians(jnp.asarray(means), jnp.asarray(quats), jnp.asarray(scales), jnp.asarray(opac), g.colors)
    away = look_at(eye, eye - fwd, width=W, height=H)  # every Gaussian behind the camera

    def loss(g, cam):
        out = rasterize(g, cam, jnp.full(3, 0.5))
        return jnp.sum((out.rgb - 0.3) ** 2) + jnp.sum(out.depth) + jnp.sum(out.alpha)

    vg = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
    for scene, camera in [
        (g, cam),
        (g0, away),
        (jax.tree.map(lambda a: a[:0], g), cam),  # no Gaussians at all
        (dataclasses.replace(g, opacities=jnp.zeros(40)), cam),  # all transparent
        (dataclasses.replace(g, scales=jnp.zeros((40, 3))), cam),  # all points
    ]:
        value, grads = vg(scene, camera)
        assert np.isfinite(value)
        assert _all_finite(grads)
        out = jit_render()(scene, camera, jnp.full(3, 0.5))
        assert _all_finite(out)
    out = jit_render()(g0, away, jnp.full(3, 0.5))
    np.testing.assert_array_equal(out.rgb, np.full((H, W, 3), 0.5, np.float32))
    assert float(jnp.max(out.alpha)) == 0.0


def test_one_trace_across_poses_and_intrinsics():
    traces = []

    @jax.jit
    def render(g, cam):
        traces.append(1)
        return rasterize(g, cam, jnp.zeros(3)).rgb

    g = random_scene(15, 30)
    for eye in [(2.5, 0.4, 0.9), (0.3, 2.4, 1.0)]:
        cam = make_camera(eye=eye)
        render(g, dataclasses.replace(cam, fx=cam.fx * 1.1)).block_until_ready()
    assert len(traces) == 1


def test_config_validation():
    with pytest.raises(ValueError):
        RasterConfig(max_gaussians_per_tile=100, chunk_size=32)
    with pytest.raises(ValueError):
        RasterConfig(chunk_size=0)
    hash(RasterConfig())
    # A Pallas tile program that cannot fit a GPU block is refused when the config is built, naming the limit.
    RasterConfig(compositor="pallas", tile_size=32)
    with pytest.raises(ValueError, match="227 KiB"):
        RasterConfig(compositor="pallas", tile_size=64)
    with pytest.raises(ValueError, match="power-of-two"):
        RasterConfig(compositor="pallas", tile_size=12)


def test_active_tiles_match_full_compositing_and_count_what_they_drop():
    """Compositing only the busiest tiles changes nothing while every non-empty
    tile is among them; otherwise the dropped tiles' hits are in ``overflow``."""
    cam = make_camera(width=96, height=96)  # 36 tiles
    rng = np.random.default_rng(5)
    n = 60
    eye = np.asarray(cam.position_world)
    fwd = np.asarray(cam.T_cam_world)[2, :3]
    right = np.asarray(cam.T_cam_world)[0, :3]
    # A cluster left of the centre: a few tiles of the 36.
    means = eye + 2.0 * fwd - 0.3 * right + rng.normal(size=(n, 3)) * 0.03
    g = Gaussians(
        means=jnp.asarray(means, jnp.float32),
        quats=jnp.asarray(rng.normal(size=(n, 4)), jnp.float32),
        scales=jnp.full((n, 3), 0.01),
        opacities=jnp.asarray(rng.uniform(0.2, 0.9, n), jnp.float32),
        colors=jnp.asarray(rng.uniform(size=(n, 3)), jnp.float32),
    )
    bg = jnp.asarray([0.2, 0.5, 0.9])
    full_cfg = RasterConfig(active_tile_fraction=1.0)
    half_cfg = RasterConfig(active_tile_fraction=0.5)
    full, half = jit_render(full_cfg)(g, cam, bg), jit_render(half_cfg)(g, cam, bg)
    assert int(full.overflow) == 0 and int(half.overflow) == 0
    np.testing.assert_array_equal(np.asarray(half.rgb), np.asarray(full.rgb))
    rgb, *_ = reference_render(g, cam, bg)
    np.testing.assert_allclose(half.rgb, rgb, atol=5e-5)

    def loss(g, cfg):
        return jnp.sum(jnp.square(rasterize(g, cam, bg, cfg).rgb - 0.5))

    g_full = jax.grad(loss)(g, full_cfg)
    g_half = jax.grad(loss)(g, half_cfg)
    scale = max(float(np.abs(np.asarray(a)).max()) for a in jax.tree.leaves(g_full))
    for a, b in zip(jax.tree.leaves(g_full), jax.tree.leaves(g_half)):
        # Summation order differs (tile groups of other sizes, the backward's pixel-moment products);
        # the quaternions of these round Gaussians get rounding noise only.
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6 * scale)

    # One tile only: the other non-empty tiles are dropped and counted.
    one = jit_render(RasterConfig(active_tile_fraction=1.0 / 36))(g, cam, bg)
    assert int(one.overflow) > 0
    assert np.abs(np.asarray(one.rgb) - rgb).max() > 1e-2


def test_tile_groups_change_nothing():
    """Compositing the tiles in groups, busiest first, each with its own loop
    bound, gives the single-loop image and gradient (to float rounding, as XLA
    may fuse the per-group programs differently); the groups partition the
    tiles with the busiest in the smallest groups."""
    from vrrt_jax.render.rasterize import tile_group_edges

    assert tile_group_edges(450, 5) == [0, 29, 57, 113, 225, 450]
    assert tile_group_edges(3, 5) == [0, 1, 2, 3]
    assert tile_group_edges(7, 1) == [0, 7]
    for n, k in [(1, 1), (2, 4), (36, 5), (900, 8)]:
        e = tile_group_edges(n, k)
        assert e[0] == 0 and e[-1] == n and all(a < b for a, b in zip(e, e[1:])) and len(e) <= k + 1

    g, cam, bg = random_scene(7, 120), make_camera(width=80, height=64), jnp.asarray([0.3, 0.6, 0.9])
    base_cfg = RasterConfig(tile_groups=1, chunk_size=8, max_gaussians_per_tile=64)

    def loss(g, cfg):
        return jnp.sum(jnp.square(rasterize(g, cam, bg, cfg).rgb - 0.5))

    base = jit_render(base_cfg)(g, cam, bg)
    g_base = jax.jit(jax.grad(loss), static_argnums=1)(g, base_cfg)
    for groups, fraction in [(2, 1.0), (5, 1.0), (20, 1.0), (3, 0.75)]:
        cfg = dataclasses.replace(base_cfg, tile_groups=groups, active_tile_fraction=fraction)
        out = jit_render(cfg)(g, cam, bg)
        if fraction == 1.0:
            np.testing.assert_allclose(out.rgb, base.rgb, rtol=1e-6, atol=1e-7)
            np.testing.assert_allclose(out.depth, base.depth, rtol=1e-6, atol=1e-7)
            assert int(out.overflow) == int(base.overflow)
        grads = jax.jit(jax.grad(loss), static_argnums=1)(g, cfg)
        if int(out.overflow) == int(base.overflow):  # every non-empty tile composited
            for a, b in zip(jax.tree.leaves(g_base), jax.tree.leaves(grads)):
                np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6 * float(np.abs(a).max()))  # summation order
    assert np.count_nonzero(np.asarray(base.alpha) > 0.01) > 0.3 * 80 * 64  # the scene fills many tiles


def test_fast_exponential_is_accurate():
    """``exp_neg`` (the compositor's exp for x <= 0) against float64 NumPy, and its derivative."""
    from vrrt_jax.render.rasterize import exp_neg

    x = np.concatenate([-np.geomspace(1e-8, 87.0, 200_001), [0.0, -1e-30]]).astype(np.float32)
    got = np.asarray(jax.jit(exp_neg)(jnp.asarray(x)), np.float64)
    want = np.exp(x.astype(np.float64))
    assert np.max(np.abs(got / want - 1.0)) < 4e-7
    assert float(exp_neg(jnp.float32(-200.0))) == pytest.approx(np.exp(-87.0), rel=1e-6)  # clamped, finite
    d = jax.vmap(jax.grad(exp_neg))(jnp.asarray([-3.0, -0.5, 0.0], jnp.float32))
    np.testing.assert_allclose(d, np.exp([-3.0, -0.5, 0.0]), rtol=1e-6)
