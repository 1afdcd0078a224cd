"""Box obstacles: the scene a robot plans in.

A ``Scene`` is a list of oriented boxes in the world frame. It is added to a
robot's MuJoCo model as geoms of the world body named ``obstacle_<i>`` in
``OBSTACLE_GROUP``. Models are compiled with a fixed number of box *slots*;
unused slots are parked far away, so models (and MJX models built from them)
of different scenes with the same slot count have identical structure and
scenes can be swapped by writing ``geom_pos``/``geom_quat``/``geom_size``.

The generator follows the paper's supplement: ten boxes with edge lengths
drawn from a range (3-20 cm for Franka and UR5e, 5-70 cm for Fetch), the
first half placed near the links of the start pose without touching the
robot, the rest at random in the workspace.
"""

from __future__ import annotations

import dataclasses
import json

import mujoco
import numpy as np

from vrrt_jax.io import write_text_atomic
from vrrt_jax.robots import OBSTACLE_GROUP, Robot, get_robot

SCENE_FORMAT = "vrrt-scene"
SCENE_VERSION = 1
PARKED_POS = np.array([0.0, 0.0, -100.0])  # where unused box slots wait
PARKED_HALF_SIZE = 1e-3
OBSTACLE_RGBA = (0.85, 0.45, 0.2, 1.0)

# Edge-length ranges (m) from the supplement, per robot.
EDGE_RANGE = {"panda": (0.03, 0.20), "ur5e": (0.03, 0.20), "ur5e_robotiq": (0.03, 0.20), "fetch": (0.05, 0.70)}


class SceneError(ValueError):
    """A scene file or scene value is invalid."""


_SCENE_FIELDS = ("format", "version", "robot", "seed", "boxes")
_BOX_FIELDS = ("center", "half_sizes", "quat")


@dataclasses.dataclass(frozen=True)
class Box:
    """An oriented box: centre [3] (m), half sizes [3] (m), quaternion [4] (w, x, y, z)."""

    center: tuple[float, float, float]
    half_sizes: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        for field, n in (("center", 3), ("half_sizes", 3), ("quat", 4)):
            try:
                v = np.asarray(getattr(self, field), dtype=float)
            except (TypeError, ValueError):
                v = np.full(0, np.nan)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise SceneError(f"Box.{field}: expected {n} finite numbers, got {getattr(self, field)!r}")
            object.__setattr__(self, field, tuple(float(x) for x in v))
        if min(self.half_sizes) <= 0:
            raise SceneError(f"Box.half_sizes must be positive, got {self.half_sizes}")
        norm = float(np.linalg.norm(self.quat))
        if norm < 1e-9:
            raise SceneError("Box.quat must not be zero")
        object.__setattr__(self, "quat", tuple(float(x) / norm for x in self.quat))


@dataclasses.dataclass(frozen=True)
class Scene:
    """Box obstacles for one robot."""

    robot: str
    boxes: tuple[Box, ...] = ()
    seed: int | None = None

    def __post_init__(self):
        if not isinstance(self.robot, str) or not self.robot:
            raise SceneError(f"Scene.robot: expected a robot name, got {self.robot!r}")
        if isinstance(self.boxes, (str, bytes, dict)) or not hasattr(self.boxes, "__iter__"):
            raise SceneError(f"Scene.boxes: expected a list of boxes, got {self.boxes!r}")
        object.__setattr__(self, "boxes", tuple(self.boxes))
        if not all(isinstance(b, Box) for b in self.boxes):
            raise SceneError("Scene.boxes: expected Box objects")
        if self.seed is not None:
            if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
                raise SceneError(f"Scene.seed: expected an integer or None, got {self.seed!r}")
            object.__setattr__(self, "seed", int(self.seed))

    # ---- arrays for JAX
    def arrays(self, n_slots: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centres [n, 3], half sizes [n, 3], quaternions [n, 4], padded to ``n_slots``."""
        n_slots = len(self.boxes) if n_slots is None else n_slots
        if len(self.boxes) > n_slots:
            raise SceneError(f"scene has {len(self.boxes)} boxes but the model has {n_slots} slots")
        pos = np.tile(PARKED_POS, (n_slots, 1))
        size = np.full((n_slots, 3), PARKED_HALF_SIZE)
        quat = np.tile([1.0, 0.0, 0.0, 0.0], (n_slots, 1))
        for i, b in enumerate(self.boxes):
            pos[i], size[i], quat[i] = b.center, b.half_sizes, b.quat
        return pos, size, quat

    # ---- JSON
    def to_json(self) -> dict:
        return {
            "format": SCENE_FORMAT,
            "version": SCENE_VERSION,
            "robot": self.robot,
            "seed": self.seed,
            "boxes": [dataclasses.asdict(b) for b in self.boxes],
        }

    @staticmethod
    def from_json(d) -> "Scene":
        """The scene ``to_json`` wrote. Unknown fields are refused, at the top level as in a box (a
        misspelt field would otherwise be silently dropped)."""
        if not isinstance(d, dict) or d.get("format") != SCENE_FORMAT:
            raise SceneError(f"not a vrrt scene (expected a JSON object with format={SCENE_FORMAT!r})")
        if d.get("version") != SCENE_VERSION:
            raise SceneError(f"scene version {d.get('version')!r} is not supported (expected {SCENE_VERSION})")
        unknown = sorted(set(d) - set(_SCENE_FIELDS))
        if unknown:
            raise SceneError(f"invalid scene: unknown field {unknown[0]!r} (known: {', '.join(_SCENE_FIELDS)})")
        if "robot" not in d:
            raise SceneError("invalid scene: missing 'robot'")
        if "boxes" in d and not isinstance(d["boxes"], list):
            raise SceneError(f"invalid scene: boxes: expected a list of boxes, got {d['boxes']!r}")
        seed = d.get("seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise SceneError(f"invalid scene: seed: expected an integer or null, got {seed!r}")
        boxes = []
        for i, b in enumerate(d.get("boxes", [])):
            if not isinstance(b, dict):
                raise SceneError(f"invalid scene: boxes[{i}]: expected an object with {', '.join(_BOX_FIELDS)}, got {b!r}")
            unknown = sorted(set(b) - set(_BOX_FIELDS))
            missing = [k for k in ("center", "half_sizes") if k not in b]
            if unknown or missing:
                raise SceneError(f"invalid scene: boxes[{i}]: " + (f"unknown field {unknown[0]!r}" if unknown else
                                 f"missing {missing[0]!r}") + f" (known: {', '.join(_BOX_FIELDS)})")
            boxes.append(Box(**b))
        return Scene(robot=str(d["robot"]), boxes=tuple(boxes), seed=seed)

    def save(self, path: str) -> None:
        """Write JSON atomically (write to a temporary file, then rename)."""
        write_text_atomic(path, json.dumps(self.to_json(), indent=2) + "\n")

    @staticmethod
    def load(path: str) -> "Scene":
        try:
            with open(path) as f:
                d = json.load(f)
        except OSError as e:
            raise SceneError(f"cannot read scene file {path!r}: {e.strerror}") from e
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise SceneError(f"scene file {path!r} is not valid JSON: {e}") from e
        return Scene.from_json(d)


# --------------------------------------------------------------------- models


def add_box_slots(spec: mujoco.MjSpec, n_slots: int, *, parent=None, contype: int = 1, conaffinity: int = 1,
                  condim: int | None = None) -> None:
    """Add ``n_slots`` parked box geoms ``obstacle_<i>`` to ``parent`` (default:
    the world body), with the given contact bits (and ``condim`` if given)."""
    parent = spec.worldbody if parent is None else parent
    for i in range(n_slots):
        g = parent.add_geom()
        g.name = f"obstacle_{i}"
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = [PARKED_HALF_SIZE] * 3
        g.pos = PARKED_POS.tolist()
        g.group = OBSTACLE_GROUP
        g.rgba = list(OBSTACLE_RGBA)
        g.contype = contype
        g.conaffinity = conaffinity
        if condim is not None:
            g.condim = condim
        g.margin = 0.0


def obstacle_geom_ids(model: mujoco.MjModel) -> np.ndarray:
    """[n_slots] ids of the ``obstacle_<i>`` geoms, in slot order."""
    ids = []
    while True:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"obstacle_{len(ids)}")
        if gid < 0:
            return np.asarray(ids, dtype=np.int64)
        ids.append(gid)


def set_obstacles(model: mujoco.MjModel, scene: Scene) -> None:
    """Write ``scene``'s boxes into the box slots of ``model`` (in place).

    Enough for kinematics, rendering and ``mj_geomDistance``; ``mj_collision``
    still uses the world body's bounding volumes from compile time, so models
    for C MuJoCo collision come from ``compile_scene``, which places the boxes
    before compiling.
    """
    ids = obstacle_geom_ids(model)
    model.geom_sameframe[ids] = 0  # parked slots compiled as aligned with the world
    pos, size, quat = scene.arrays(len(ids))
    model.geom_pos[ids] = pos
    model.geom_size[ids] = size
    model.geom_quat[ids] = quat
    model.geom_rbound[ids] = np.linalg.norm(size, axis=1)
    model.geom_aabb[ids] = np.concatenate([np.zeros_like(size), size], axis=1)


FLOOR_GROUP = 4  # the optional floor plane of rendering models
FLOOR_HALF_SIZE = 4.0  # m


def add_floor(spec: mujoco.MjSpec) -> None:
    """A textured floor plane at z = 0 (a grey checkerboard of 10 cm squares) in ``FLOOR_GROUP``.

    It collides with nothing and belongs to the world body, so it is never
    part of the robot's mask. For rendering "photos" with a background that
    is not a flat colour.
    """
    tex = spec.add_texture()
    tex.name = "vrrt_floor"
    tex.type = mujoco.mjtTexture.mjTEXTURE_2D
    tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_CHECKER
    tex.rgb1, tex.rgb2 = [0.62, 0.58, 0.52], [0.42, 0.40, 0.37]
    tex.width = tex.height = 256
    mat = spec.add_material()
    mat.name = "vrrt_floor"
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "vrrt_floor"
    mat.texrepeat = [FLOOR_HALF_SIZE * 10, FLOOR_HALF_SIZE * 10]  # a texture tile: 2 x 2 squares of 10 cm
    g = spec.worldbody.add_geom()
    g.name = "vrrt_floor"
    g.type = mujoco.mjtGeom.mjGEOM_PLANE
    g.size = [FLOOR_HALF_SIZE, FLOOR_HALF_SIZE, 0.05]
    g.material = "vrrt_floor"
    g.group = FLOOR_GROUP
    g.contype = g.conaffinity = 0


def compile_scene(robot: Robot, scene: Scene | None = None, n_slots: int | None = None, *,
                  floor: bool = False) -> mujoco.MjModel:
    """The robot's MuJoCo model with box slots holding ``scene`` (and, with ``floor``, ``add_floor``'s plane).

    ``n_slots`` defaults to the number of boxes in the scene (at least one, so
    every scene model has obstacles to show).
    """
    scene = Scene(robot.name) if scene is None else scene
    if scene.robot != robot.name:
        raise SceneError(f"the scene is for robot {scene.robot!r}, not {robot.name!r}")
    n_slots = max(len(scene.boxes), 1) if n_slots is None else n_slots
    spec = robot.spec()
    add_box_slots(spec, n_slots)
    pos, size, quat = scene.arrays(n_slots)
    for i in range(n_slots):
        g = spec.geom(f"obstacle_{i}")
        g.pos, g.size, g.quat = pos[i].tolist(), size[i].tolist(), quat[i].tolist()
    if floor:
        add_floor(spec)
    return spec.compile()


# ------------------------------------------------------------------ generator


def _random_quat(rng: np.random.Generator) -> np.ndarray:
    """A rotation about the world z axis: boxes stand upright as on a shelf."""
    yaw = rng.uniform(-np.pi, np.pi)
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _robot_geoms(model: mujoco.MjModel) -> np.ndarray:
    colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    robot_body = model.geom_bodyid > 0
    return np.flatnonzero(colliding & robot_body)


def box_clear_of_robot(
    model: mujoco.MjModel, data: mujoco.MjData, slot_geom: int, robot_geoms: np.ndarray, clearance: float
) -> bool:
    """Whether the box in ``slot_geom`` is at least ``clearance`` from every
    robot geom at the configuration in ``data`` (C MuJoCo, original meshes)."""
    mujoco.mj_kinematics(model, data)
    for g in robot_geoms:
        d = mujoco.mj_geomDistance(model, data, int(slot_geom), int(g), clearance, None)
        if d < clearance:
            return False
    return True


def generate_scene(
    robot: Robot | str,
    seed: int,
    n_boxes: int = 10,
    *,
    edge_range: tuple[float, float] | None = None,
    clearance: float = 0.06,
    near_fraction: float = 0.5,
    max_tries: int = 2000,
    accept=None,
) -> Scene:
    """A seeded scene of ``n_boxes`` boxes around ``robot`` at its start pose.

    The first ``round(near_fraction * n_boxes)`` boxes are centred near a
    random robot body (within 5-25 cm of its origin), the rest uniformly in the
    workspace (a cylinder of the arm's reach around its base). No box comes
    within ``clearance`` metres of the robot at the start pose (checked with C
    MuJoCo on the original geometry). ``accept(scene) -> bool``, if given, must
    also hold for the boxes placed so far (e.g. the planner's conservative
    collision checker finding the start pose free).
    """
    robot = get_robot(robot) if isinstance(robot, str) else robot
    if isinstance(n_boxes, bool) or not isinstance(n_boxes, (int, np.integer)) or n_boxes < 0:
        raise SceneError(f"n_boxes: expected an integer >= 0, got {n_boxes!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise SceneError(f"seed: expected an integer, got {seed!r}")
    lo, hi = edge_range or EDGE_RANGE.get(robot.name, (0.03, 0.20))
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
        raise SceneError(f"edge_range: expected 0 < low <= high (m), got {edge_range!r}")
    if not (np.isfinite(clearance) and clearance >= 0):
        raise SceneError(f"clearance: expected a finite number >= 0 (m), got {clearance!r}")
    if not 0.0 <= near_fraction <= 1.0:
        raise SceneError(f"near_fraction: expected a number in [0, 1], got {near_fraction!r}")
    rng = np.random.default_rng(seed)
    model = compile_scene(robot, Scene(robot.name), n_slots=1)
    data = mujoco.MjData(model)
    data.qpos[:] = robot.qpos(robot.q_start, model)
    mujoco.mj_kinematics(model, data)
    slot = int(obstacle_geom_ids(model)[0])
    robot_geoms = _robot_geoms(model)
    body_pos = data.xpos[1:].copy()
    base = data.xpos[1].copy()
    reach = float(np.max(np.linalg.norm(body_pos - base, axis=1))) + 0.1
    n_near = int(round(near_fraction * n_boxes))
    boxes: list[Box] = []
    for i in range(n_boxes):
        for _ in range(max_tries):
            half = 0.5 * rng.uniform(lo, hi, size=3)
            if i < n_near:
                anchor = body_pos[rng.integers(len(body_pos))]
                direction = rng.normal(size=3)
                direction /= np.linalg.norm(direction)
                center = anchor + direction * (rng.uniform(0.05, 0.25) + np.max(half))
            else:
                r = reach * np.sqrt(rng.uniform(0.04, 1.0))
                phi = rng.uniform(-np.pi, np.pi)
                center = base + np.array([r * np.cos(phi), r * np.sin(phi), rng.uniform(0.0, reach)])
            center[2] = max(center[2], half[2])  # nothing below the floor plane z = 0
            box = Box(tuple(center), tuple(half), tuple(_random_quat(rng)))
            set_obstacles(model, Scene(robot.name, (box,)))
            if box_clear_of_robot(model, data, slot, robot_geoms, clearance) and (
                accept is None or accept(Scene(robot.name, tuple(boxes) + (box,)))
            ):
                boxes.append(box)
                break
        else:
            raise SceneError(f"could not place box {i} clear of {robot.name} in {max_tries} tries")
    return Scene(robot.name, tuple(boxes), seed=int(seed))
