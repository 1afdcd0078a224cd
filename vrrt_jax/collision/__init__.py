"""Collision checking for planning: fitted primitives, MJX kinematics and collision.

The robot's collision geometry (meshes, boxes, capsules; C MuJoCo collides a
mesh as its convex hull) is replaced, body by body, by primitives that contain
it. Each kind of primitive meets only what it is exact against:

* **spheres** on moving bodies against the obstacle boxes (MJX
  ``sphere_convex``, exact);
* **capsules** on moving bodies against each other (MJX ``capsule_capsule``,
  exact) and against world-welded bodies;
* world-welded bodies (a robot's base; Fetch's base, torso and head) keep
  their hulls: a padded outer polytope (the hull's support along K
  directions) against the moving capsules, and the exact hull in a
  separating-axis test against the obstacle boxes. They never move, so this is
  hand-written JAX on fixed arrays; against the boxes it does not depend on q
  (it is not batched under a vmap over q).

Not capsules against boxes: MJX's ``capsule_convex`` misses real penetrations
(``benchmarks/BENCHMARKS.md``, section 12), while its
sphere-box and box-box agree with C MuJoCo. MJX has no cylinder-box and is far
too slow for meshes.

The stages, one module each:

* ``geometry``: host geometry of the geoms (hull points, slabs, outer polytopes);
* ``fitting``: the conservative primitives of each body (``fit_primitives``);
* ``pairs``: which body pairs are checked (C MuJoCo's filters, adjacent,
  structural and user exclusions) and ``PairInfo``, one row each;
* ``spec``: the planning model (``planning_spec``: the primitives as the only
  geoms, obstacle box slots) and the world-welded geometry;
* ``checker``: ``make_checker`` and the ``CollisionChecker`` pytree;
* ``distances``: the hand-written distance formulas (JAX, on arrays);
* ``queries``: the pure functions of q (``forward``, ``pair_distances``,
  ``signed_distance``, ``is_free``, ``edge_is_free``, ``path_is_free``);
* ``reference``: the oracle, C MuJoCo on the original meshes (``MujocoReference``,
  ``contact_along_path``).

All functions of q are pure, jit- and vmap-able, MJX style ``fn(checker, q,
boxes)``; the obstacle boxes are traced arrays ``(pos [n,3], half_sizes
[n,3], quat [n,4])`` as ``Scene.arrays(n_slots)`` returns them.
"""

from vrrt_jax.collision.checker import BACKENDS as BACKENDS
from vrrt_jax.collision.checker import CheckerInfo as CheckerInfo
from vrrt_jax.collision.checker import CollisionChecker as CollisionChecker
from vrrt_jax.collision.checker import make_checker as make_checker
from vrrt_jax.collision.fitting import Capsule as Capsule
from vrrt_jax.collision.fitting import PlaneSet as PlaneSet
from vrrt_jax.collision.fitting import Primitives as Primitives
from vrrt_jax.collision.fitting import Sphere as Sphere
from vrrt_jax.collision.fitting import containment_depth as containment_depth
from vrrt_jax.collision.fitting import fit_primitives as fit_primitives
from vrrt_jax.collision.geometry import CollisionError as CollisionError
from vrrt_jax.collision.geometry import clip_slab as clip_slab
from vrrt_jax.collision.geometry import colliding_geoms as colliding_geoms
from vrrt_jax.collision.geometry import geom_surface_points as geom_surface_points
from vrrt_jax.collision.pairs import ROBOT_EXCLUDES as ROBOT_EXCLUDES
from vrrt_jax.collision.pairs import PairInfo as PairInfo
from vrrt_jax.collision.pairs import candidate_self_pairs as candidate_self_pairs
from vrrt_jax.collision.queries import edge_is_free as edge_is_free
from vrrt_jax.collision.queries import forward as forward
from vrrt_jax.collision.queries import is_free as is_free
from vrrt_jax.collision.queries import pair_distances as pair_distances
from vrrt_jax.collision.queries import path_is_free as path_is_free
from vrrt_jax.collision.queries import signed_distance as signed_distance
from vrrt_jax.collision.queries import with_boxes as with_boxes
from vrrt_jax.collision.reference import MujocoReference as MujocoReference
from vrrt_jax.collision.reference import contact_along_path as contact_along_path
from vrrt_jax.collision.spec import planning_spec as planning_spec

__all__ = [
    "BACKENDS",
    "Capsule",
    "CheckerInfo",
    "CollisionChecker",
    "CollisionError",
    "MujocoReference",
    "PairInfo",
    "PlaneSet",
    "Primitives",
    "ROBOT_EXCLUDES",
    "Sphere",
    "candidate_self_pairs",
    "clip_slab",
    "colliding_geoms",
    "contact_along_path",
    "containment_depth",
    "edge_is_free",
    "fit_primitives",
    "forward",
    "geom_surface_points",
    "is_free",
    "make_checker",
    "pair_distances",
    "path_is_free",
    "planning_spec",
    "signed_distance",
    "with_boxes",
]
