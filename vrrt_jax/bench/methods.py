"""Named planner settings for the benchmark: the paper's methods and ablations.

A ``Method`` is a planner *kind* plus overrides of ``PlannerConfig`` (static
fields: a change recompiles), ``PlannerParams`` (traced: methods that differ
only here share one compiled planner), ``DescentParams`` (the gradient-descent
baselines) and the explicit-goal RRT* stage. The runner records the resolved
settings of every task, and the report builds its tables from method names.

Kinds (``bench.kinds.KINDS``): ``vrrt``, ``dr_robot``, ``prof_robot``,
``dr_robot_rrt_star``, ``rrt_star`` and ``rrt_star_to``; each says which setting
groups it reads.

The ablations of the paper (all on top of ``vrrt``):

* exploration ratio r (Fig. 6a): ``vrrt_r0.1`` ... ``vrrt_r0.9``;
* frontier ratio eta (Fig. 6b): ``vrrt_eta0.0`` ... ``vrrt_eta1.0``;
* frontier strategies (Tab. S1): ``vrrt_kappa0.7``, ``vrrt_kappa0.5``,
  ``vrrt_uniform``, ``vrrt_topk`` (kappa = 0.9 is ``vrrt``);
* inherited optimizer states (Tab. S2): ``vrrt_sgd``, ``vrrt_momentum0.5`` ...
  ``vrrt_momentum0.95``, ``vrrt_adagrad``, ``vrrt_rmsprop``, ``vrrt_lion``
  (Adam is ``vrrt``). The paper's momentum is the moving average
  u <- mu u + (1 - mu) g; ``optax.trace`` keeps u <- mu u + g, which is the
  same direction scaled by 1 / (1 - mu), so these methods use
  ``alpha = 0.04 (1 - mu)`` and step exactly as the paper's Eq. (S1);
* Adam moments (Tab. 4): ``vrrt_b1_0.5_b2_0.9`` ... ``vrrt_b1_0.9_b2_0.999``;
* noisy goal hint (Tab. 5): ``vrrt_hint0.05`` ... ``vrrt_hint0.20``: the
  hint is q_goal + N(0, sigma^2 I) drawn per task from the task id and seed,
  and a share ``hint_ratio = 0.1`` of the exploiting slots steers a frontier
  node toward it (the paper gives no ratio; 0.1 is RRT's usual goal bias).

Our extensions, reported as their own rows and never mixed with the paper's
method: ``vrrt_polish2x``, vRRT searching at the run's image size and then
polishing on the goal at twice that size (``planning.refine.refine_plan``, as
``vrrt demo`` does on the CPU); ``vrrt_jumps``, vRRT with two of its 32 slots
per iteration jumping one joint of a frontier node (``PlannerConfig.joint_jumps``);
``vrrt_jumps_polish2x``, both.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any, Mapping

from vrrt_jax.bench.kinds import KINDS
from vrrt_jax.planning.baselines import DescentParams, rrt_star_params
from vrrt_jax.planning.refine import RefineConfig
from vrrt_jax.planning.vrrt import PlannerConfig, PlannerParams

# The benchmark's base settings: the paper's (Sec. 4 and supplement), with a
# tree large enough for the iteration limit (PlannerParams.max_iterations, 1000)
# at 32 expansions per iteration, and an anytime record of every iteration.
BASE_CONFIG = dict(capacity=32768, batch_size=32, frontier_size=200, history_length=2048)
BASE_PARAMS: dict[str, Any] = {}
BASE_DESCENT: dict[str, Any] = {}
BASE_RRT: dict[str, Any] = {}
HINT_RATIO = 0.1
JOINT_JUMPS = 2  # jumping slots of the 32 per iteration in the extension rows (PlannerConfig.joint_jumps)
# PlannerConfig fields that change memory use, not results (tests/test_planning.py plans the same
# tree with and without them): left out of the recorded settings and their hash, so a run can be
# resumed with another value (``vrrt bench run --set config.render_chunk=8``).
MEMORY_ONLY_CONFIG = ("render_chunk",)
# Extensions that are off at these values run the code path they were added beside, node for node
# (tests/test_planning.py): recorded only when on, so adding one leaves earlier runs resumable.
# shortcut_chunks 1 is the shortcut before 2026-12-23: runs made before it resume with
# ``--set config.shortcut_chunks=1``.
NEUTRAL_WHEN = {"config": {"frontier_candidates": 0, "joint_jumps": 0, "shortcut_chunks": 1},
                "params": {"frontier_separation": 0.0}}
# Fields read only while a PlannerConfig extension is on (they name it): recorded only then.
USED_ONLY_WITH = {"config": {"jump_points": "joint_jumps"}, "params": {"jump_radius": "joint_jumps"}}

_CONFIG_FIELDS = {f.name for f in dataclasses.fields(PlannerConfig)}
_PARAM_FIELDS = {f.name for f in dataclasses.fields(PlannerParams)}
_DESCENT_FIELDS = {f.name for f in dataclasses.fields(DescentParams)}


@dataclasses.dataclass(frozen=True)
class Method:
    """One named benchmark setting.

    name: identifier used in result files and reports.
    kind: one of ``bench.kinds.KINDS``.
    config, params, descent, rrt: overrides of ``PlannerConfig``,
      ``PlannerParams`` (vRRT), ``DescentParams`` and the RRT* stage's
      ``PlannerParams`` (``rrt_star_params``).
    hint_noise: std (rad) of the noisy goal hint, or None for no hint.
    source: for ``rrt_star_to``, the method whose recovered goals are used.
    refine_factor: vRRT only: polish the result on the goal at this multiple
      of the run's image size (``refine_plan``); None: no polish.
    refine: overrides of ``RefineConfig`` for the polish.
    label: how reports name it.
    """

    name: str
    kind: str
    config: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    params: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    descent: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    rrt: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    hint_noise: float | None = None
    source: str | None = None
    refine_factor: int | None = None
    refine: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    label: str = ""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"method {self.name!r}: kind {self.kind!r} is not one of {tuple(KINDS)}")
        for field, allowed in (("config", _CONFIG_FIELDS), ("params", _PARAM_FIELDS), ("descent", _DESCENT_FIELDS),
                               ("rrt", _PARAM_FIELDS)):
            bad = sorted(set(getattr(self, field)) - allowed)
            if bad:
                raise ValueError(f"method {self.name!r}: unknown {field} field(s) {bad}")
        kind = KINDS[self.kind]
        if (kind.target == "source") != (self.source is not None):
            sourced = " or ".join(k.name for k in KINDS.values() if k.target == "source")
            raise ValueError(f"method {self.name!r}: 'source' is required by kind {sourced} and only by it")
        if self.refine_factor is not None and (not kind.polish or int(self.refine_factor) < 2):
            polished = " or ".join(k.name for k in KINDS.values() if k.polish)
            raise ValueError(f"method {self.name!r}: refine_factor needs kind {polished} and a factor of at least 2")
        if self.refine and self.refine_factor is None:
            raise ValueError(f"method {self.name!r}: refine settings without a refine_factor")
        RefineConfig(**self.refine)  # raises on unknown or bad fields

    # ------------------------------------------------------------ resolved
    def planner_config(self) -> PlannerConfig:
        return PlannerConfig(**{**BASE_CONFIG, **self.config})

    def planner_params(self) -> PlannerParams:
        return PlannerParams(**{**BASE_PARAMS, **self.params})

    def descent_params(self) -> DescentParams:
        return DescentParams(**{**KINDS[self.kind].descent_defaults, **BASE_DESCENT, **self.descent})

    def rrt_params(self) -> PlannerParams:
        return rrt_star_params(**{**BASE_RRT, **self.rrt})

    def refine_config(self) -> RefineConfig | None:
        return None if self.refine_factor is None else RefineConfig(**self.refine)

    def settings(self) -> dict:
        """Every resolved setting (JSON-able), as recorded with each result."""
        out: dict[str, Any] = {"kind": self.kind}
        groups = self.groups()
        if "config" in groups:
            config = dataclasses.asdict(self.planner_config())
            for name in MEMORY_ONLY_CONFIG:  # how much is evaluated at once, not what: the same results
                config.pop(name)
            out["config"] = self._recorded("config", config)
        if "params" in groups:
            out["params"] = self._recorded("params", _plain(dataclasses.asdict(self.planner_params())))
        if "descent" in groups:
            out["descent"] = _plain(dataclasses.asdict(self.descent_params()))
        if "rrt" in groups:
            out["rrt"] = self._recorded("params", _plain(dataclasses.asdict(self.rrt_params())))
        if self.hint_noise is not None:
            out["hint_noise"] = self.hint_noise
        if self.source is not None:
            out["source"] = self.source
        if self.refine_factor is not None:
            out["refine"] = {"factor": int(self.refine_factor), **dataclasses.asdict(self.refine_config())}
        return out

    def _recorded(self, group: str, settings: dict) -> dict:
        """``settings`` of ``group`` ("config" or "params") as recorded: without extensions at their off
        values and without the fields of an extension that is off."""
        config = self.planner_config()
        off = {name for name, value in NEUTRAL_WHEN["config"].items() if getattr(config, name) == value}
        return {k: v for k, v in _without_neutral(settings, NEUTRAL_WHEN[group]).items()
                if USED_ONLY_WITH[group].get(k) not in off}

    def settings_hash(self) -> str:
        return hashlib.sha1(json.dumps(self.settings(), sort_keys=True).encode()).hexdigest()[:12]

    def groups(self) -> tuple[str, ...]:
        """The setting groups this kind uses."""
        return KINDS[self.kind].groups

    def with_overrides(self, overrides: Mapping[str, Any]) -> "Method":
        """This method with ``--set`` style overrides routed to its groups.

        A key names a field of PlannerConfig, PlannerParams or DescentParams,
        optionally prefixed ``config.``, ``params.``, ``descent.`` or ``rrt.``
        to pick one group. A bare key goes to every group of this kind that has
        the field (``max_iterations`` to vRRT's params, the descent and the
        RRT* stage) and is ignored by kinds without one, so one ``--set``
        serves a list of methods; a key no group knows is an error.
        """
        fields = {"config": _CONFIG_FIELDS, "params": _PARAM_FIELDS, "descent": _DESCENT_FIELDS, "rrt": _PARAM_FIELDS}
        groups = {g: dict(getattr(self, g)) for g in fields}
        for key, value in overrides.items():
            if "." in key:
                group, field = key.split(".", 1)
                if group not in fields or field not in fields[group]:
                    raise ValueError(f"--set: unknown setting {key!r}")
                targets = [group] if group in self.groups() else []
            else:
                if not any(key in f for f in fields.values()):
                    raise ValueError(f"--set: unknown setting {key!r} (not a field of PlannerConfig, PlannerParams "
                                     "or DescentParams)")
                targets = [g for g in self.groups() if key in fields[g]]
            for g in targets:
                groups[g][key.split(".", 1)[-1]] = value
        return dataclasses.replace(self, **groups)


def _plain(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        try:
            out[k] = float(v) if not isinstance(v, (bool, int)) else v
        except (TypeError, ValueError):
            out[k] = str(v)
    return out


def _registry() -> dict[str, Method]:
    methods = [
        Method("vrrt", "vrrt", label="Ours (vRRT)"),
        Method("dr_robot", "dr_robot", label="Dr.Robot"),
        Method("prof_robot", "prof_robot", label="Prof.Robot"),
        Method("dr_robot_rrt_star", "dr_robot_rrt_star", label="Dr.Robot + RRT*"),
        Method("rrt_star", "rrt_star", label="RRT* to the true goal"),
        Method("rrt_star_to_vrrt", "rrt_star_to", source="vrrt", label="RRT* w/ vRRT goal"),
        Method("rrt_star_to_dr_robot", "rrt_star_to", source="dr_robot", label="RRT* w/ Dr.Robot goal"),
        Method("vrrt_polish2x", "vrrt", refine_factor=2, label="vRRT + polish at 2x size (ours, not the paper's)"),
        Method("vrrt_jumps", "vrrt", config={"joint_jumps": JOINT_JUMPS},
               label="vRRT + joint jumps (ours, not the paper's)"),
        Method("vrrt_jumps_polish2x", "vrrt", config={"joint_jumps": JOINT_JUMPS}, refine_factor=2,
               label="vRRT + joint jumps + polish at 2x size (ours)"),
    ]
    for r in (0.1, 0.5, 0.7, 0.9):  # r = 0.3 is vrrt
        methods.append(Method(f"vrrt_r{r:g}", "vrrt", params={"explore_ratio": r}, label=f"r = {r:g}"))
    for eta in (0.0, 0.2, 0.4, 0.6, 0.8, 1.0):
        methods.append(Method(f"vrrt_eta{eta:.1f}", "vrrt", params={"frontier_ratio": eta}, label=f"eta = {eta:.1f}"))
    for kappa in (0.7, 0.5):
        methods.append(Method(f"vrrt_kappa{kappa:g}", "vrrt", params={"kappa": kappa},
                              label=f"Trunc. geometric (kappa={kappa:g})"))
    methods.append(Method("vrrt_uniform", "vrrt", config={"frontier_strategy": "uniform"}, label="Uniform"))
    methods.append(Method("vrrt_topk", "vrrt", config={"frontier_strategy": "topk"}, label="Top-K"))
    methods.append(Method("vrrt_sgd", "vrrt", config={"optimizer": "sgd"}, label="Naive GD"))
    for mu in (0.5, 0.7, 0.8, 0.85, 0.9, 0.95):
        methods.append(Method(f"vrrt_momentum{mu:g}", "vrrt", config={"optimizer": "momentum"},
                              params={"momentum": mu, "alpha": round(0.04 * (1.0 - mu), 10)},
                              label=f"Momentum (mu={mu:g})"))
    methods.append(Method("vrrt_adagrad", "vrrt", config={"optimizer": "adagrad"}, label="Adaptive gradient"))
    methods.append(Method("vrrt_rmsprop", "vrrt", config={"optimizer": "rmsprop"}, label="RMSProp"))
    methods.append(Method("vrrt_lion", "vrrt", config={"optimizer": "lion"}, label="Lion"))
    for b1, b2 in ((0.5, 0.9), (0.7, 0.9), (0.99, 0.9), (0.9, 0.99), (0.9, 0.999)):  # (0.9, 0.9) is vrrt
        methods.append(Method(f"vrrt_b1_{b1:g}_b2_{b2:g}", "vrrt", params={"beta1": b1, "beta2": b2},
                              label=f"beta1={b1:g}, beta2={b2:g}"))
    for sigma in (0.05, 0.10, 0.15, 0.20):
        methods.append(Method(f"vrrt_hint{sigma:.2f}", "vrrt", params={"hint_ratio": HINT_RATIO}, hint_noise=sigma,
                              label=f"noise std {sigma:.2f}"))
    return {m.name: m for m in methods}


METHODS: dict[str, Method] = _registry()

# The rows of the report's tables, in the paper's order: (method, row label).
# The default vRRT (r = 0.3, eta = 0.7, kappa = 0.9, Adam with beta1 = beta2 = 0.9)
# is the row "vrrt" wherever an ablation includes the default setting.
TABLE1_METHODS = ("dr_robot", "prof_robot", "dr_robot_rrt_star", "vrrt")
TABLE2_METHODS = ("dr_robot", "vrrt")
R_ROWS = (("vrrt_r0.1", "r = 0.1"), ("vrrt", "r = 0.3 (default)"), ("vrrt_r0.5", "r = 0.5"),
          ("vrrt_r0.7", "r = 0.7"), ("vrrt_r0.9", "r = 0.9"))
ETA_ROWS = (("vrrt_eta0.0", "eta = 0.0"), ("vrrt_eta0.2", "eta = 0.2"), ("vrrt_eta0.4", "eta = 0.4"),
            ("vrrt_eta0.6", "eta = 0.6"), ("vrrt", "eta = 0.7 (default)"), ("vrrt_eta0.8", "eta = 0.8"),
            ("vrrt_eta1.0", "eta = 1.0"))
S1_ROWS = (("vrrt", "(a) Trunc. geometric (kappa=0.9)"), ("vrrt_kappa0.7", "(b) Trunc. geometric (kappa=0.7)"),
           ("vrrt_kappa0.5", "(c) Trunc. geometric (kappa=0.5)"), ("vrrt_uniform", "(d) Uniform"),
           ("vrrt_topk", "(e) Top-K"))
S2_ROWS = (("vrrt_sgd", "(a) Naive GD"),) + tuple(
    (f"vrrt_momentum{m:g}", f"({c}) Momentum (mu={m:g})") for c, m in zip("bcdefg", (0.5, 0.7, 0.8, 0.85, 0.9, 0.95))
) + (("vrrt_adagrad", "(h) Adaptive gradient"), ("vrrt_rmsprop", "(i) RMSProp"), ("vrrt_lion", "(j) Lion"),
     ("vrrt", "(k) Adam"))
BETA_ROWS = tuple(
    ("vrrt" if (a, b) == (0.9, 0.9) else f"vrrt_b1_{a:g}_b2_{b:g}", f"beta1 = {a:g}, beta2 = {b:g}")
    for a, b in ((0.5, 0.9), (0.7, 0.9), (0.9, 0.9), (0.99, 0.9), (0.9, 0.99), (0.9, 0.999)))
HINT_ROWS = tuple((f"vrrt_hint{s:.2f}", f"{s:.2f}") for s in (0.05, 0.10, 0.15, 0.20))
S3_ROWS = (("dr_robot_rrt_star", "w/ Dr.Robot goal"), ("rrt_star_to_vrrt", "w/ vRRT goal"))


def _names(rows) -> tuple[str, ...]:
    return tuple(dict.fromkeys(m for m, _ in rows))


# Method groups for ``--methods`` (what to run for each table).
EXTENSION_METHODS = ("vrrt_polish2x", "vrrt_jumps", "vrrt_jumps_polish2x")  # our rows, reported beside the paper's method, never as it

GROUPS = {
    "table1": TABLE1_METHODS,
    "table2": TABLE2_METHODS,
    "ours": EXTENSION_METHODS,
    "r": _names(R_ROWS),
    "eta": _names(ETA_ROWS),
    "s1": _names(S1_ROWS),
    "s2": _names(S2_ROWS),
    "beta": _names(BETA_ROWS),
    "hint": _names(HINT_ROWS),
    "s3": ("vrrt", "dr_robot_rrt_star", "rrt_star_to_vrrt"),
    "ablations": tuple(dict.fromkeys(_names(R_ROWS) + _names(ETA_ROWS) + _names(S1_ROWS) + _names(S2_ROWS)
                                     + _names(BETA_ROWS) + _names(HINT_ROWS))),
}


def get_method(name: str) -> Method:
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"--methods: unknown method {name!r}; known: {', '.join(METHODS)} "
                         f"(or a group: {', '.join(GROUPS)})") from None


def resolve_methods(spec: str) -> list[Method]:
    """Comma-separated method names and/or group names -> methods (order kept, no repeats)."""
    names: list[str] = []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        for n in GROUPS.get(item, (item,)):
            if n not in names:
                names.append(n)
    if not names:
        raise ValueError("--methods: no method given")
    return [get_method(n) for n in names]


def _without_neutral(settings: dict, neutral: Mapping[str, Any]) -> dict:
    return {k: v for k, v in settings.items() if not (k in neutral and v == neutral[k])}


def parse_overrides(items) -> dict[str, Any]:
    """``["capacity=8192", "max_iterations=600", "frontier_strategy=topk"]`` -> dict."""
    out: dict[str, Any] = {}
    for item in items or ():
        if "=" not in item:
            raise ValueError(f"--set: expected KEY=VALUE, got {item!r}")
        key, text = item.split("=", 1)
        key = key.strip()
        try:
            value: Any = json.loads(text)
        except json.JSONDecodeError:
            value = text
        out[key] = value
    return out
