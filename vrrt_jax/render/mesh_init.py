"""Initial robot Gaussians from the visual geoms (host side, NumPy).

``init_from_meshes`` samples points area-weighted on the visual geoms (group 2:
meshes and primitives), makes flat discs in the tangent plane, colours them
from the geom's material or rgba with MuJoCo's rule, and bakes the headlight's
shading into the degree-1 harmonics (exact on the lit hemisphere for the
sampled normal). The result is a ``RobotGaussians`` that the fitter
(``render.fit``) refines against MuJoCo's images.

The stages are separate so tests can check each one: ``visual_meshes`` (one
``SurfaceMesh`` per drawn geom, primitives tessellated by ``primitive_mesh``),
``sample_surfaces`` (area-weighted points with normals and colours) and
``shading_sh`` (harmonics for the headlight).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import mujoco
import numpy as np

from vrrt_jax.render.gaussians import SH_C0, SH_C1, VIEW_DIRS, RobotGaussians, num_sh_bases
from vrrt_jax.robots import VISUAL_GROUP, Robot


def _rotmat_to_quat_np(R: np.ndarray) -> np.ndarray:
    """Quaternions [n, 4] (w, x, y, z), w >= 0, from rotation matrices [n, 3, 3]
    (NumPy, vectorised; the largest of the four candidate pivots is used)."""
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    tr = m00 + m11 + m22
    cands = np.stack([tr, m00, m11, m22], axis=-1)
    k = np.argmax(cands, axis=-1)
    q = np.zeros((R.shape[0], 4))
    # One formula per pivot; each row uses the one of its largest pivot.
    s = np.sqrt(np.maximum(1.0 + 2.0 * cands[np.arange(len(k)), k] - tr, 1e-30)) * 2.0  # 4 * |pivot component|
    r = lambda i, j: R[:, i, j]  # noqa: E731
    forms = [
        np.stack([0.25 * s, (r(2, 1) - r(1, 2)) / s, (r(0, 2) - r(2, 0)) / s, (r(1, 0) - r(0, 1)) / s], -1),
        np.stack([(r(2, 1) - r(1, 2)) / s, 0.25 * s, (r(0, 1) + r(1, 0)) / s, (r(0, 2) + r(2, 0)) / s], -1),
        np.stack([(r(0, 2) - r(2, 0)) / s, (r(0, 1) + r(1, 0)) / s, 0.25 * s, (r(1, 2) + r(2, 1)) / s], -1),
        np.stack([(r(1, 0) - r(0, 1)) / s, (r(0, 2) + r(2, 0)) / s, (r(1, 2) + r(2, 1)) / s, 0.25 * s], -1),
    ]
    for i in range(4):
        q = np.where((k == i)[:, None], forms[i], q)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)

@dataclasses.dataclass(frozen=True)
class SurfaceMesh:
    """One visual geom as a triangle mesh in its body's frame.

    verts: [V, 3] metres (body frame). faces: [F, 3] int. normals: [V, 3]
    per-vertex (smooth) normals, body frame. rgba: [4] MuJoCo's colour of the
    geom. body: MuJoCo body id. geom: MuJoCo geom id.
    """

    verts: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    rgba: np.ndarray
    body: int
    geom: int

    @property
    def face_areas(self) -> np.ndarray:
        a, b, c = (self.verts[self.faces[:, i]] for i in range(3))
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=-1)


_DEFAULT_GEOM_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)


def geom_rgba(model: mujoco.MjModel, geom: int) -> np.ndarray:
    """The colour MuJoCo draws a geom with: its own rgba, unless it has a
    material and its rgba is the internal default (0.5 0.5 0.5 1)."""
    rgba = np.asarray(model.geom_rgba[geom], dtype=np.float32)
    mat = int(model.geom_matid[geom])
    if mat >= 0 and np.allclose(rgba, _DEFAULT_GEOM_RGBA):
        return np.asarray(model.mat_rgba[mat], dtype=np.float32)
    return rgba


def _uv_sphere(n_lon: int = 24, n_lat: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere vertices [V, 3] and outward faces [F, 3]."""
    theta = np.linspace(0, np.pi, n_lat + 1)
    phi = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    verts = [np.array([0.0, 0.0, 1.0])]
    for t in theta[1:-1]:
        for p in phi:
            verts.append(np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)]))
    verts.append(np.array([0.0, 0.0, -1.0]))
    verts = np.stack(verts)
    faces = []
    ring = lambda i, j: 1 + i * n_lon + (j % n_lon)  # noqa: E731
    for j in range(n_lon):
        faces.append([0, ring(0, j), ring(0, j + 1)])
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b, c, d = ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1)
            faces += [[a, c, b], [b, c, d]]
    last = len(verts) - 1
    for j in range(n_lon):
        faces.append([last, ring(n_lat - 2, j + 1), ring(n_lat - 2, j)])
    return verts, np.asarray(faces)


def _cylinder_side(radius: float, half: float, n: int = 24):
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(phi), radius * np.sin(phi)], axis=-1)
    top = np.concatenate([ring, np.full((n, 1), half)], axis=1)
    bot = np.concatenate([ring, np.full((n, 1), -half)], axis=1)
    verts = np.concatenate([bot, top])
    normals = np.concatenate([np.stack([np.cos(phi), np.sin(phi), 0 * phi], -1)] * 2)
    faces = []
    for j in range(n):
        a, b, c, d = j, (j + 1) % n, n + j, n + (j + 1) % n
        faces += [[a, b, d], [a, d, c]]
    return verts, np.asarray(faces), normals


def _disc(radius: float, z: float, up: bool, n: int = 24):
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    verts = np.concatenate([[[0.0, 0.0, z]], np.stack([radius * np.cos(phi), radius * np.sin(phi), np.full(n, z)], -1)])
    faces = np.asarray([[0, 1 + j, 1 + (j + 1) % n] for j in range(n)])
    if not up:
        faces = faces[:, ::-1]
    normals = np.tile([0.0, 0.0, 1.0 if up else -1.0], (n + 1, 1))
    return verts, faces, normals


def _merge(parts):
    verts, faces, normals, off = [], [], [], 0
    for v, f, nrm in parts:
        verts.append(v)
        faces.append(f + off)
        normals.append(nrm)
        off += len(v)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(normals)


def primitive_mesh(geom_type: int, size: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """A triangle mesh (verts, faces, normals) of a primitive in its geom frame,
    or None for types that have no closed surface to sample (plane, hfield)."""
    t = mujoco.mjtGeom
    s = np.asarray(size, dtype=float)
    if geom_type in (int(t.mjGEOM_SPHERE), int(t.mjGEOM_ELLIPSOID)):
        radii = np.full(3, s[0]) if geom_type == int(t.mjGEOM_SPHERE) else s[:3]
        v, f = _uv_sphere()
        n = v / np.maximum(radii, 1e-9) ** 2
        return v * radii, f, n / np.linalg.norm(n, axis=-1, keepdims=True)
    if geom_type == int(t.mjGEOM_BOX):
        parts = []
        for axis in range(3):
            for sign in (1.0, -1.0):
                u, w = [a for a in range(3) if a != axis]
                corners = []
                for cu, cw in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                    p = np.zeros(3)
                    p[axis], p[u], p[w] = sign * s[axis], cu * s[u], cw * s[w]
                    corners.append(p)
                corners = np.stack(corners)
                f = np.array([[0, 1, 2], [0, 2, 3]])
                nrm = np.zeros(3)
                nrm[axis] = sign
                if np.dot(np.cross(corners[1] - corners[0], corners[2] - corners[0]), nrm) < 0:
                    f = f[:, ::-1]
                parts.append((corners, f, np.tile(nrm, (4, 1))))
        return _merge(parts)
    if geom_type == int(t.mjGEOM_CYLINDER):
        r, h = s[0], s[1]
        return _merge([_cylinder_side(r, h), _disc(r, h, True), _disc(r, -h, False)])
    if geom_type == int(t.mjGEOM_CAPSULE):
        r, h = s[0], s[1]
        v, f = _uv_sphere()
        top = v[:, 2] >= -1e-9
        parts = [_cylinder_side(r, h)]
        for sign, keep in ((1.0, top), (-1.0, v[:, 2] <= 1e-9)):
            idx = np.nonzero(keep)[0]
            remap = -np.ones(len(v), dtype=int)
            remap[idx] = np.arange(len(idx))
            ff = f[np.all(keep[f], axis=1)]
            parts.append((v[idx] * r + np.array([0, 0, sign * h]), remap[ff], v[idx]))
        return _merge(parts)
    return None


def _quat_rotate_np(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, dtype=np.float64))
    return v @ R.reshape(3, 3).T


def visual_meshes(robot: Robot) -> list[SurfaceMesh]:
    """The robot's drawn geoms (group ``VISUAL_GROUP``, visible) as triangle
    meshes in their bodies' frames."""
    model = robot.model
    out = []
    for g in range(model.ngeom):
        if int(model.geom_group[g]) != VISUAL_GROUP:
            continue
        rgba = geom_rgba(model, g)
        if rgba[3] <= 0:
            continue
        gtype = int(model.geom_type[g])
        if gtype == int(mujoco.mjtGeom.mjGEOM_MESH):
            mid = int(model.geom_dataid[g])
            va, vn = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
            fa, fn = model.mesh_faceadr[mid], model.mesh_facenum[mid]
            na, nn = model.mesh_normaladr[mid], model.mesh_normalnum[mid]
            verts = np.asarray(model.mesh_vert[va : va + vn], dtype=np.float64)
            faces = np.asarray(model.mesh_face[fa : fa + fn], dtype=np.int64)
            # Smooth normals live in their own table, indexed per face corner.
            nrm_table = np.asarray(model.mesh_normal[na : na + nn], dtype=np.float64)
            face_nrm = np.asarray(model.mesh_facenormal[fa : fa + fn], dtype=np.int64)
            # Expand to per-corner vertices so every corner has its own normal.
            corner_v = verts[faces.reshape(-1)]
            corner_n = nrm_table[face_nrm.reshape(-1)]
            verts, normals = corner_v, corner_n
            faces = np.arange(len(corner_v)).reshape(-1, 3)
        else:
            prim = primitive_mesh(gtype, model.geom_size[g])
            if prim is None:
                continue
            verts, faces, normals = prim
        q = np.asarray(model.geom_quat[g], dtype=np.float64)
        verts = _quat_rotate_np(q, verts) + np.asarray(model.geom_pos[g], dtype=np.float64)
        normals = _quat_rotate_np(q, normals)
        out.append(
            SurfaceMesh(verts=verts, faces=faces, normals=normals, rgba=rgba, body=int(model.geom_bodyid[g]), geom=g)
        )
    if not out:
        raise ValueError(f"{robot.name}: no visible geoms in group {VISUAL_GROUP} to put Gaussians on")
    return out


def _allocate(weights: np.ndarray, n: int) -> np.ndarray:
    """Integer counts summing to ``n``, proportional to ``weights`` (largest
    remainder), at least one each while ``n`` allows."""
    w = np.asarray(weights, dtype=float)
    w = w / w.sum()
    base = np.zeros(len(w), dtype=int)
    if n >= len(w):
        base[:] = 1
    rest = n - base.sum()
    raw = w * rest
    counts = base + np.floor(raw).astype(int)
    short = n - counts.sum()
    if short > 0:
        order = np.argsort(-(raw - np.floor(raw)))
        counts[order[:short]] += 1
    return counts


@dataclasses.dataclass(frozen=True)
class SurfaceSamples:
    """Points sampled on the visual surfaces (NumPy, body frames).

    points, normals (unit, face), shade_normals (interpolated vertex normals,
    as Gouraud shading interpolates them): [N, 3]. rgba: [N, 4]. body,
    geom: [N] MuJoCo ids. spacing: [N] mean distance between neighbouring
    samples on that geom, m.
    """

    points: np.ndarray
    normals: np.ndarray
    shade_normals: np.ndarray
    rgba: np.ndarray
    body: np.ndarray
    geom: np.ndarray
    spacing: np.ndarray


def sample_surfaces(meshes: list[SurfaceMesh], n: int, rng: np.random.Generator) -> SurfaceSamples:
    """``n`` points area-weighted on ``meshes`` (allocated per geom by area)."""
    areas = [m.face_areas for m in meshes]
    totals = np.array([a.sum() for a in areas])
    keep = totals > 0
    counts = np.zeros(len(meshes), dtype=int)
    counts[keep] = _allocate(totals[keep], n)
    pts, nrm, snrm, rgba, body, geom, spacing = [], [], [], [], [], [], []
    for m, a, total, k in zip(meshes, areas, totals, counts):
        if k == 0:
            continue
        tri = rng.choice(len(a), size=k, p=a / total)
        r1, r2 = rng.random(k), rng.random(k)
        s = np.sqrt(r1)
        bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=-1)  # uniform on the triangle
        f = m.faces[tri]
        p = np.einsum("ki,kij->kj", bary, m.verts[f])
        e1 = m.verts[f[:, 1]] - m.verts[f[:, 0]]
        e2 = m.verts[f[:, 2]] - m.verts[f[:, 0]]
        fn = np.cross(e1, e2)
        fn /= np.maximum(np.linalg.norm(fn, axis=-1, keepdims=True), 1e-30)
        sn = np.einsum("ki,kij->kj", bary, m.normals[f])
        # Orient face normals like the smooth normals (meshes may wind either way).
        flip = np.sum(fn * sn, axis=-1) < 0
        fn[flip] *= -1
        pts.append(p)
        nrm.append(fn)
        snrm.append(sn)
        rgba.append(np.tile(m.rgba, (k, 1)))
        body.append(np.full(k, m.body))
        geom.append(np.full(k, m.geom))
        spacing.append(np.full(k, math.sqrt(total / k)))
    return SurfaceSamples(*(np.concatenate(x) for x in (pts, nrm, snrm, rgba, body, geom, spacing)))


def _tangent_frames(normals: np.ndarray) -> np.ndarray:
    """Rotation matrices [N, 3, 3] whose third column is the normal."""
    n = normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-30)
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(n, t1)
    return np.stack([t1, t2, n], axis=-1)


def shading_sh(rgba: np.ndarray, shade_normals: np.ndarray, ambient, diffuse, degree: int) -> np.ndarray:
    """SH coefficients [N, K, 3] reproducing ``rgb * (ambient - diffuse * n . d)``
    for view directions ``d`` (body frame), MuJoCo's headlight shading on the
    lit hemisphere (exact there, degree >= 1); degree 0 keeps the mean colour."""
    k = num_sh_bases(degree)
    rgb = np.asarray(rgba[:, :3], dtype=np.float64)
    ambient = np.asarray(ambient, dtype=np.float64)
    diffuse = np.asarray(diffuse, dtype=np.float64)
    sh = np.zeros((len(rgb), k, 3))
    if degree == 0:
        # The headlight's average over the lit hemisphere: cos averages 1/2.
        sh[:, 0] = (rgb * (ambient + 0.5 * diffuse) - 0.5) / SH_C0
        return sh
    sh[:, 0] = (rgb * ambient - 0.5) / SH_C0
    g = -(rgb * diffuse)[:, None, :] * shade_normals[:, :, None]  # [N, xyz, rgb]: colour += g . d
    sh[:, 1] = -g[:, 1] / SH_C1
    sh[:, 2] = g[:, 2] / SH_C1
    sh[:, 3] = -g[:, 0] / SH_C1
    return sh


@dataclasses.dataclass(frozen=True)
class InitConfig:
    """Initial shapes.

    tangent_scale: disc std-dev along the surface as a fraction of the mean
      sample spacing on the geom (sqrt(area / count)).
    normal_ratio: std-dev along the normal as a fraction of the tangent one.
    min_scale, max_scale: clamp of the tangent std-dev, metres.
    opacity: initial opacity in (0, 1).
    """

    tangent_scale: float = 0.4
    normal_ratio: float = 0.1
    min_scale: float = 1e-4
    max_scale: float = 0.05
    opacity: float = 0.8


def init_from_meshes(
    robot: Robot,
    n_gaussians: int,
    rng: np.random.Generator | int = 0,
    *,
    sh_degree: int = 1,
    view_dir: str = "axis",
    antialiased: bool = False,
    config: InitConfig = InitConfig(),
) -> RobotGaussians:
    """``n_gaussians`` Gaussians sampled on the robot's visual geoms.

    Points are area-weighted on every drawn geom (meshes and primitives),
    allocated to geoms by area (at least one each while ``n_gaussians``
    allows), flat along the surface normal, coloured from the geom's material
    or rgba with the headlight's shading in the degree-1 harmonics.

    Args:
      robot: the robot (``robot.model`` is read).
      n_gaussians: N.
      rng: NumPy generator or seed.
      sh_degree: 0..3.
      view_dir: ``"axis"`` or ``"ray"`` (see the module docstring).
      antialiased: opacity compensation of the dilation (``RobotGaussians``).

    Returns:
      ``RobotGaussians`` with float32 arrays.
    """
    if not isinstance(n_gaussians, (int, np.integer)) or n_gaussians < 1:
        raise ValueError(f"n_gaussians must be a positive integer, got {n_gaussians!r}")
    if view_dir not in VIEW_DIRS:
        raise ValueError(f"view_dir must be one of {VIEW_DIRS}, got {view_dir!r}")
    num_sh_bases(sh_degree)
    rng = np.random.default_rng(rng) if not isinstance(rng, np.random.Generator) else rng
    meshes = visual_meshes(robot)
    s = sample_surfaces(meshes, int(n_gaussians), rng)
    sigma_t = np.clip(config.tangent_scale * s.spacing, config.min_scale, config.max_scale)
    sigma_n = np.maximum(config.normal_ratio * sigma_t, 1e-5)
    log_scales = np.log(np.stack([sigma_t, sigma_t, sigma_n], axis=-1))
    quats = _rotmat_to_quat_np(_tangent_frames(s.normals))
    hl = robot.model.vis.headlight
    sh = shading_sh(s.rgba, s.shade_normals, hl.ambient, hl.diffuse, sh_degree)
    p = float(np.clip(config.opacity, 1e-4, 1 - 1e-4))
    f32 = lambda x: jnp.asarray(x, dtype=jnp.float32)  # noqa: E731
    return RobotGaussians(
        body=jnp.asarray(s.body, dtype=jnp.int32),
        means=f32(s.points),
        quats=f32(quats),
        log_scales=f32(log_scales),
        opacity_logits=f32(np.full(len(s.points), math.log(p / (1 - p)))),
        sh=f32(sh),
        robot_name=robot.name,
        sh_degree=int(sh_degree),
        view_dir=view_dir,
        antialiased=bool(antialiased),
    )
