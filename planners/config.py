"""All tunable numbers of a planning run, grouped by section, loaded strictly from TOML.

``configs/default.toml`` mirrors these defaults with a comment per key (a test keeps the two in
step). A user config may set any subset; unknown sections or keys are errors. Units: metres,
radians (angles given in degrees say so in their names).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import jax

from gpis_jax.config import check_keys, require, section_from_dict
from gpis_jax.errors import ConfigError
from gpis_jax.gpis import GPISConfig


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Gains and thresholds of the attractor planner (Sec. III-C, III-D)."""

    max_steps: int = 2000  # iteration cap per pose
    jacobian: str = "geometric"  # finger Jacobian: "geometric" (MJX joint axes) or "autodiff" (jacfwd through MJX); equal to 1e-12
    alpha: float = 0.5  # weight of the primary task, Eq. 21
    beta: float = 0.05  # weight of the null-space secondary task, Eq. 21
    damping: float = 1e-4  # lambda of the damped least-squares J^T (J J^T + lambda I)^-1
    max_palm_step: float = 0.004  # largest palm translation per step (m)
    max_palm_rotation_step: float = 0.04  # largest palm rotation per step (rad)
    max_joint_step: float = 0.05  # largest joint change per step (rad)
    joint_limit_margin: float = 1e-3  # a joint within this of a limit counts as "at the limit" (rad)
    joint_limit_rule: str = "paper"  # "paper": zero the J column of a joint at a limit; "one_sided": only if the step pushes it outward
    k_tan: float = 0.5  # tangential attractor gain, Eq. 34
    k_nml: float = 0.5  # normal (Newton) attractor gain, Eq. 36
    attractor_damping: float = 1.0  # damping of the dn/dp pseudo-inverse in Eq. 34 (1/m^2)
    max_attractor_step: float = 0.003  # largest attractor move per step (m)
    position_tol: float = 0.002  # converged: every fingertip within this of its attractor (m)
    normal_tol_deg: float = 10.0  # converged: every fingertip normal within this of -n_att (deg)
    surface_tol: float = 0.001  # converged: every attractor within this of the GPIS zero level (m)
    collision_gain: float = 0.5  # link-object clearance task: share of a violation corrected per step (0: off, the paper)
    link_clearance: float = 0.004  # clearance the non-fingertip links keep from the GPIS surface (m)
    tip_clearance: float = -0.0005  # fingertip (distal) links may sink at most this deep, the pads touching (m; negative: inside)
    clearance_weight: float = 1.0  # weight of an active clearance row against the fingertip task's rows (least squares)
    clearance_tol: float = 0.0003  # converged also needs every link-object clearance row's violation (required minus actual clearance) below this (m; inf: the paper's test alone)
    object_points: int = 256  # link-object clearance task: also keep this many object surface points (area-weighted; a cloud's own) link_clearance out of the non-fingertip link geoms (0: link points alone; planners/clearance.py)
    self_collision_gain: float = 0.5  # link-link clearance task: share of a violation corrected per step (0: off, the paper)
    self_clearance: float = 0.002  # clearance kept between links of different fingers / the palm (m)
    attractor_spacing: float = 1.0  # attractors of different fingers keep this many fingertip widths apart (0: off, the paper)
    k_spacing: float = 0.5  # share of a spacing violation corrected per step
    k_follow: float = 0.05  # a finger whose links are too close to the object pulls its attractor this share of the way toward its tip per step (0: off, the paper; planners/attractors.py)
    opposition_gain: float = 1.0  # attractors drift so that the contact normals oppose each other (0: off, the paper)
    opposition: str = "wrench"  # what the opposition term balances: "force" (the contact normals alone) or "wrench" (also the contacts' friction-cone wrenches, torques included: drives to force closure; planners/attractors.py)
    opposition_friction: float = 0.45  # "wrench": coefficient of friction of the planning cones (4 edges; 0: frictionless): 3/4 of [quality] friction, so a grasp the planner balances is in force closure with a margin
    opposition_tol: float = 0.0003  # converged also needs every attractor's opposition slide below this per step (m; "wrench" only; inf: off)
    attractor_init: str = "opposed"  # attractor start: "centre" (the paper's ray toward the interior, Fig. 4), "pad_normal" (first along the pad normal) or "opposed" (pad_normal, and the opposing finger's on the far side)
    palm_target: str = "interior"  # Eq. 23 pulls the fingertip centroid to: "centre" (the paper's cloud centre) or "interior" (the GPIS interior sample, inside even for curved objects)
    stall_steps: int = 100  # stall window: every this many steps the net motion since the last window is checked
    stall_distance: float = 1e-3  # stalled: hand and attractors moved less than this net over a window (m for positions, rad for joints)
    ray_samples: int = 48  # samples along the fingertip-to-centre ray of the attractor init
    bisection_steps: int = 30  # bisection refinements of the ray crossing
    give_up_steps: int = 300  # no-progress give-up: a pose stops (reason "no_progress") when its convergence residual has not fallen below give_up_ratio x its best for this many steps (0: off, the paper)
    give_up_ratio: float = 0.9  # progress means the residual max(position/position_tol, normal/normal_tol_deg, surface/surface_tol) fell below this share of its best so far
    compact_min_rows: int = 0  # batch compaction never re-packs below this many rows per device (0: automatic, 16 on the CPU, 1024 on a GPU/TPU: planners.planner.compaction_floor); changes times (results only at float rounding)

    def enabled(self, name: str) -> bool:
        """Whether the beyond-the-paper term ``name`` (one of :data:`SWITCHED_TERMS`) is on, i.e. its
        gain is > 0. A static Python bool even when the gains are traced values inside ``jit``: the
        on/off pattern is part of the config's pytree structure (it chooses code paths), the gain
        values are its leaves (:func:`planner_config_leaves`)."""
        switches = self.__dict__.get("_switches")
        if switches is not None:
            return switches[SWITCHED_TERMS.index(name)]
        return bool(getattr(self, name) > 0)

    def validate(self, section: str = "planner") -> None:
        require(self.jacobian in ("geometric", "autodiff"), section, f"jacobian must be 'geometric' or 'autodiff', got {self.jacobian!r}")
        require(self.joint_limit_rule in ("paper", "one_sided"), section, f"joint_limit_rule must be 'paper' or 'one_sided', got {self.joint_limit_rule!r}")
        require(self.palm_target in ("centre", "interior"), section, f"palm_target must be 'centre' or 'interior', got {self.palm_target!r}")
        require(self.opposition in ("wrench", "force"), section, f"opposition must be 'wrench' or 'force', got {self.opposition!r}")
        require(self.attractor_init in ("centre", "pad_normal", "opposed"), section, f"attractor_init must be 'centre', 'pad_normal' or 'opposed', got {self.attractor_init!r}")
        require(self.max_steps >= 1, section, "max_steps must be >= 1")
        require(self.tip_clearance <= self.link_clearance, section, "tip_clearance must be <= link_clearance")
        require(self.opposition_tol > 0, section, f"opposition_tol must be > 0 (inf: off), got {self.opposition_tol}")
        require(self.clearance_tol > 0, section, f"clearance_tol must be > 0 (inf: off), got {self.clearance_tol}")
        for name in ("alpha", "beta", "k_tan", "k_nml", "collision_gain", "link_clearance", "clearance_weight", "self_collision_gain",
                     "self_clearance", "attractor_spacing", "k_spacing", "k_follow", "opposition_gain", "opposition_friction"):
            require(getattr(self, name) >= 0, section, f"{name} must be >= 0")
        for name in ("damping", "attractor_damping", "max_palm_step", "max_palm_rotation_step",
                     "max_joint_step", "max_attractor_step", "position_tol", "normal_tol_deg",
                     "surface_tol", "stall_distance"):
            require(getattr(self, name) > 0, section, f"{name} must be > 0")
        require(self.stall_steps >= 1, section, "stall_steps must be >= 1")
        require(self.ray_samples >= 2 and self.bisection_steps >= 0, section, "ray_samples >= 2, bisection_steps >= 0")
        require(self.give_up_steps >= 0, section, "give_up_steps must be >= 0 (0: off)")
        require(0 < self.give_up_ratio <= 1, section, "give_up_ratio must be in (0, 1]")
        require(self.object_points >= 0, section, f"object_points must be >= 0 (0: off), got {self.object_points}")
        require(self.compact_min_rows >= 0, section, "compact_min_rows must be >= 0 (0: automatic)")


SWITCHED_TERMS = ("collision_gain", "self_collision_gain", "attractor_spacing", "opposition_gain", "opposition_friction", "k_follow")
"""Gains whose being > 0 switches a beyond-the-paper term (a code path) on: :meth:`PlannerConfig.enabled`
(``opposition_friction``: friction cones in the wrench opposition instead of frictionless wrenches)."""
_PLANNER_TRACED = tuple(f.name for f in dataclasses.fields(PlannerConfig) if type(f.default) is float)
_PLANNER_STATIC = tuple(f.name for f in dataclasses.fields(PlannerConfig) if type(f.default) is not float)


def planner_config_leaves(config: PlannerConfig):
    """Pytree flattening of :class:`PlannerConfig`: the float fields (gains, tolerances, step limits)
    are leaves, traced under ``jit``, so changing one does not recompile; the ints (shapes, loop
    lengths), the strings (code paths) and the on/off pattern of :data:`SWITCHED_TERMS` are static
    auxiliary data (a change of those compiles anew)."""
    leaves = tuple(getattr(config, name) for name in _PLANNER_TRACED)
    static = tuple(getattr(config, name) for name in _PLANNER_STATIC)
    return leaves, (static, tuple(config.enabled(name) for name in SWITCHED_TERMS))


def _planner_config_from_leaves(aux, leaves) -> PlannerConfig:
    static, switches = aux
    config = PlannerConfig(**dict(zip(_PLANNER_TRACED, leaves)), **dict(zip(_PLANNER_STATIC, static)))
    object.__setattr__(config, "_switches", switches)  # not a field: eq, hash, asdict, replace ignore it
    return config


jax.tree_util.register_pytree_node(PlannerConfig, planner_config_leaves, _planner_config_from_leaves)


@dataclasses.dataclass(frozen=True)
class EvaluationConfig:
    """How a finished plan is judged (not used by the planning step itself)."""

    penetration_tol: float = 0.003  # collision_free: deepest link penetration below this (m)
    object_points: int = 1024  # collision_free also checks this many random object surface points (area-weighted; a cloud's own) against the non-tip link geoms (0: off; hands/geom_depth.py)

    def validate(self, section: str = "evaluation") -> None:
        require(self.penetration_tol >= 0, section, "penetration_tol must be >= 0")
        require(self.object_points >= 0, section, f"object_points must be >= 0, got {self.object_points}")


RETRY_MODES = ("auto", "all", "failed")  # [grid] retry (planners/attempts.py)
KEEP_RULES = ("converged", "quality")  # [grid] keep (planners/result.py, best_attempts)


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """The spherical grid of initial palm poses (Sec. IV-B)."""

    num_azimuth: int = 20  # azimuth samples in [0, 2 pi), 2 pi excluded
    num_polar: int = 20  # polar samples in [-pi/2, pi/2], both ends included
    up: str = "narrow"  # palm up axis (the fingers' direction): "polar" (the paper: along e_phi) or "narrow" (across the object's narrowest extent seen from the palm)
    roll: float = 0.0  # extra rotation of the palm about its approach axis (rad)
    standoff_margin: float = 0.0  # added to the reach rule's palm distance (m)
    attempts: int = 16  # starts per grid point, the palm turned about its approach axis in 360/attempts deg steps, spread-first order (planners/grid.py); the best grasp is kept (1: the paper)
    retry: str = "auto"  # which attempts plan: "all" (every attempt of every point, one batch), "failed" (attempt k only where attempts 0..k-1 found no grasp of the kind kept first; rounds), "auto" ("failed" on a CPU, "all" on a GPU/TPU); planners/attempts.py
    keep: str = "converged"  # which attempt's grasp a point keeps: "converged" (a feasible grasp whose plan converged, of the largest epsilon; else a feasible one of the largest epsilon) or "quality" (the feasible grasp of the largest epsilon); planners/result.py

    def validate(self, section: str = "grid") -> None:
        require(self.num_azimuth >= 1 and self.num_polar >= 1, section, "num_azimuth and num_polar must be >= 1")
        require(self.up in ("polar", "narrow"), section, f"up must be 'polar' or 'narrow', got {self.up!r}")
        require(self.attempts >= 1, section, f"attempts must be >= 1, got {self.attempts}")
        require(self.retry in RETRY_MODES, section, f"retry must be 'auto', 'all' or 'failed', got {self.retry!r}")
        require(self.keep in KEEP_RULES, section, f"keep must be 'converged' or 'quality', got {self.keep!r}")


@dataclasses.dataclass(frozen=True)
class QualityConfig:
    """Ferrari-Canny grasp quality (Sec. IV-C)."""

    friction: float = 0.6  # Coulomb coefficient of friction (the paper's CoF)
    num_edges: int = 8  # edges of each linearised friction cone

    def validate(self, section: str = "quality") -> None:
        require(self.friction >= 0, section, "friction must be >= 0")
        require(self.num_edges >= 3, section, "num_edges must be >= 3")


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    """The joint-space-searching baseline (Sec. IV-C; the two modes are in ``planners/baseline.py``)."""

    approach: str = "search"  # "fixed": the palm stays at the grid pose, fingertip-only contacts (the paper's words; the previous baseline exactly); "search": the palm approaches to contact, the fingers open then close, links checked
    num_directions: int = 128  # joint-space closing directions tried per pose (per depth in "search")
    closing_steps: int = 60  # samples along each closing direction
    bisection_steps: int = 20  # bisection refinements of each finger's first surface crossing (and of the palm's contact)
    seed: int = 0  # seed of the random closing directions
    approach_steps: int = 6  # "search": palm depths tried, evenly from the grid pose to the palm's contact (1: the grid pose only)
    approach_depth: float = 1.0  # "search": farthest palm advance, a share of the fingertip standoff d_tip of the grid's reach rule (1: the palm origin at the plane bounding the object)
    balance_weight: float = 0.5  # "search": fingers after the first choose by (1 - w) normal error (rad) + w |sum of unit inward normals| (0: the normal error alone, as "fixed")
    penetration_tol: float = 0.002  # "search": a link point deeper than this in the GPIS rejects a contact, and a palm point stops the approach (m)

    def validate(self, section: str = "baseline") -> None:
        require(self.approach in ("fixed", "search"), section, f"approach must be 'fixed' or 'search', got {self.approach!r}")
        require(self.num_directions >= 1 and self.closing_steps >= 2 and self.bisection_steps >= 0, section,
                "num_directions >= 1, closing_steps >= 2, bisection_steps >= 0")
        require(self.approach_steps >= 1, section, f"approach_steps must be >= 1 (1: the grid pose only), got {self.approach_steps}")
        require(0 <= self.balance_weight <= 1, section, f"balance_weight must be in [0, 1], got {self.balance_weight}")
        for name in ("approach_depth", "penetration_tol"):
            require(getattr(self, name) >= 0, section, f"{name} must be >= 0, got {getattr(self, name)}")


@dataclasses.dataclass(frozen=True)
class ValidationConfig:
    """Physics validation of planned grasps in MuJoCo (issue 10): the scene (``planners/physics.py``)
    and the protocol (``planners/validate.py``): test A, the paper's lift (Sec. IV-D), and test B,
    the field's six-direction disturbance test."""

    tests: str = "lift,push"  # tests per grasp, comma-separated: "lift" (A: lift 10 cm under gravity, hold) and/or "push" (B: six forces, gravity off)
    grasps: str = "feasible_or_converged"  # sweep poses validated: "feasible", "converged", "feasible_or_converged" or "all"
    backend: str = "rollout"  # "rollout" (mujoco.rollout: threaded C++ rollouts), "loop" (a plain Python loop over mj_step) or "mjx" (MuJoCo MJX on JAX's default device)
    threads: int = 0  # rollout threads (0: every CPU core)
    batch: int = 16  # grasps simulated together (each runs 1 + 7 rollouts)
    timestep: float = 0.002  # simulation step (s; the hand MJCFs' own)
    impratio: float = 10.0  # frictional-to-normal constraint impedance ratio of the elliptic friction cones
    friction: float = 0.6  # sliding coefficient of friction of every contact (the paper's CoF)
    torsional_friction: float = 0.02  # torsional friction of every contact (m): resists spinning about the normal
    rolling_friction: float = 0.0  # rolling friction (m; acts only with condim 6)
    condim: int = 4  # contact dimensionality: 4 (sliding + torsional) or 6 (+ rolling)
    weld_timeconst: float = 0.01  # solref time constant of the weld that carries the palm (s)
    servo_kp: float = 2.0  # position gain of a servo added to a hand joint whose MJCF has none (N m/rad)
    servo_force: float = 1.0  # force limit of such an added servo (N m)
    object_mass: float = 0.1  # object mass (kg)
    object_density: float = 0.0  # if > 0, the mass is the mesh volume times this (kg/m^3) instead of object_mass
    convex_tolerance: float = 0.02  # an object whose volume is within this share of its hull's collides as the hull; else CoACD pieces
    coacd_threshold: float = 0.05  # CoACD concavity threshold (the package default)
    coacd_max_hulls: int = 16  # most convex pieces CoACD may return (-1: no limit)
    coacd_seed: int = 0  # CoACD seed
    zero_level_resolution: int = 48  # marching-cubes grid of the GPIS zero level that stands in for a point-cloud object's mesh
    pregrasp_distance: float = 0.03  # pre-grasp: the palm backed off this far along the approach axis (m)
    open_distance: float = 0.015  # pre-grasp: each fingertip moved this far back along its pad normal, plus what backing the palm off pushes it in (m; also the 'ready' opening the fingers close from)
    pregrasp_penetration: float = 0.01  # reject a grasp when, at pre-grasp, a hand geom is deeper in the object or two links overlap more (m)
    approach_s: float = 0.3  # the palm moves from pre-grasp to the planned pose (s)
    close_s: float = 0.4  # then the finger targets move from pre-grasp to planned + squeeze (s)
    settle_s: float = 0.2  # then everything is held still before the tests (s)
    squeeze_deg: float = 4.0  # added to the last joint of each finger, closing (deg; the paper's 4, Sec. IV-D)
    squeeze_distance: float = 0.01  # and each finger's targets moved to push its fingertip this far into the object along the pad normal (m; the field's squeeze; 0: the paper's alone)
    lift_height: float = 0.1  # test A: the palm is lifted this far along +z (m; the paper's 10 cm)
    lift_s: float = 1.0  # test A: duration of the lift (s)
    hold_s: float = 2.0  # test A: then held in the air (s)
    gravity: float = 9.81  # test A: gravity along -z of the world frame (m/s^2); the grasp closes without gravity
    push_s: float = 2.0  # test B: each of the six forces (+x, -x, +y, -y, +z, -z) lasts this long, from a fresh grasp (s)
    push_force_per_kg: float = 10.0  # test B: force on the object's centre per kg of its mass (N/kg; 1 N for 0.1 kg)
    move_tol: float = 0.05  # held: the object's centre moved less than this against its pre-grasp pose in the palm frame (m)
    rotation_tol_deg: float = 15.0  # held: and the object rotated less than this (deg)
    unstable_depth: float = 0.02  # a contact deeper than this at a check marks the rollout "unstable" (m)
    check_s: float = 0.25  # rollouts are checked (finite, depth, dropped) every this long (s)

    def validate(self, section: str = "validation") -> None:
        tests = [t.strip() for t in self.tests.split(",") if t.strip()]
        require(bool(tests) and set(tests) <= {"lift", "push"}, section,
                f"tests must name 'lift' and/or 'push' (comma-separated), got {self.tests!r}")
        require(self.grasps in ("feasible", "converged", "feasible_or_converged", "all"), section,
                f"grasps must be 'feasible', 'converged', 'feasible_or_converged' or 'all', got {self.grasps!r}")
        require(self.backend in ("rollout", "loop", "mjx"), section,
                f"backend must be 'rollout', 'loop' or 'mjx', got {self.backend!r}")
        require(self.condim in (4, 6), section, f"condim must be 4 or 6, got {self.condim}")
        require(self.threads >= 0 and self.batch >= 1, section, "threads must be >= 0 and batch >= 1")
        require(self.coacd_max_hulls == -1 or self.coacd_max_hulls >= 1, section, "coacd_max_hulls must be -1 or >= 1")
        require(self.zero_level_resolution >= 8, section, "zero_level_resolution must be >= 8")
        for name in ("timestep", "impratio", "weld_timeconst", "servo_kp", "servo_force", "object_mass", "coacd_threshold",
                     "approach_s", "close_s", "lift_s", "hold_s", "push_s", "move_tol", "rotation_tol_deg",
                     "unstable_depth", "check_s"):
            require(getattr(self, name) > 0, section, f"{name} must be > 0")
        for name in ("friction", "torsional_friction", "rolling_friction", "object_density", "convex_tolerance",
                     "pregrasp_distance", "open_distance", "pregrasp_penetration", "settle_s", "squeeze_deg", "squeeze_distance",
                     "lift_height", "gravity", "push_force_per_kg"):
            require(getattr(self, name) >= 0, section, f"{name} must be >= 0")
        require(self.check_s >= self.timestep, section, "check_s must be >= timestep")

    @property
    def test_names(self) -> tuple[str, ...]:
        """The tests to run, in protocol order ("lift" before "push")."""
        chosen = {t.strip() for t in self.tests.split(",")}
        return tuple(t for t in ("lift", "push") if t in chosen)


@dataclasses.dataclass(frozen=True)
class Config:
    """A whole run's configuration."""

    gpis: GPISConfig = GPISConfig()
    planner: PlannerConfig = PlannerConfig()
    evaluation: EvaluationConfig = EvaluationConfig()
    grid: GridConfig = GridConfig()
    quality: QualityConfig = QualityConfig()
    baseline: BaselineConfig = BaselineConfig()
    validation: ValidationConfig = ValidationConfig()

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **sections) -> "Config":
        return dataclasses.replace(self, **sections)


SECTIONS = {f.name: f.type for f in dataclasses.fields(Config)}


def config_from_dict(data: dict, where: str = "config") -> Config:
    """Build a :class:`Config` from a nested dict (a parsed TOML file), strictly."""
    types = {f.name: type(f.default) for f in dataclasses.fields(Config)}
    check_keys(data, list(types), where, noun="section")
    try:
        return Config(**{name: section_from_dict(types[name], table, name) for name, table in data.items()})
    except ConfigError as error:  # say which file the bad key or value is in
        raise ConfigError(f"{where}: {error}") from None


def _replace_section(config: Config, name: str, **values) -> Config:
    section = dataclasses.replace(getattr(config, name), **values)
    section.validate(name)
    return config.replace(**{name: section})


def apply_overrides(config: Config, *, poses: int | None = None, max_steps: int | None = None,
                    seed: int | None = None, samples: int | None = None, attempts: int | None = None,
                    retry: str | None = None) -> Config:
    """``config`` with the command-line overrides applied and validated (None keeps a value).

    poses: a square grid of that many initial palm poses (``--poses``, a perfect square);
    max_steps: ``[planner] max_steps``; seed: ``[gpis] sample_seed``; samples: ``[gpis] num_samples``;
    attempts, retry: ``[grid] attempts`` and ``[grid] retry``.
    The CLI, the tables and the notebook all go through here, so an override means the same everywhere.
    """
    if poses is not None:
        side = math.isqrt(poses) if poses > 0 else 0
        if poses < 1:
            raise ConfigError(f"--poses {poses}: must be a positive perfect square (azimuth x polar grid), e.g. 1, 4, 9 or 400")
        if side * side != poses:
            raise ConfigError(f"--poses {poses}: must be a perfect square (azimuth x polar grid), "
                              f"e.g. {side ** 2} or {(side + 1) ** 2}")
        config = _replace_section(config, "grid", num_azimuth=side, num_polar=side)
    if max_steps is not None:
        config = _replace_section(config, "planner", max_steps=max_steps)
    if seed is not None:
        config = _replace_section(config, "gpis", sample_seed=seed)
    if samples is not None:
        config = _replace_section(config, "gpis", num_samples=samples)
    if attempts is not None:
        config = _replace_section(config, "grid", attempts=attempts)
    if retry is not None:
        config = _replace_section(config, "grid", retry=retry)
    return config


PAPER_METHOD = dict(collision_gain=0.0, self_collision_gain=0.0, attractor_spacing=0.0, k_follow=0.0, opposition_gain=0.0, give_up_steps=0,
                    attractor_init="centre", palm_target="centre", object_points=0)
"""The ``[planner]`` switches that turn the improvements off: the paper's method (``configs/paper.toml``)."""
PAPER_GRID = dict(up="polar", attempts=1)
"""The ``[grid]`` switches of the paper's method: the palm's up axis along e_phi (Sec. IV-B)."""
PAPER_BASELINE = dict(approach="fixed", num_directions=64)
"""The ``[baseline]`` of the paper's method: the palm fixed at the grid pose (Sec. IV-C), as before the search."""
PAPER_GPIS = dict(interior="deepest", num_samples=60, sampling="farthest")
"""The ``[gpis]`` of the paper's method as its tables were run here: 60 samples spread evenly (Sec. III-B2),
the interior sample at the centre when inside, else at a deep point by the samples, target -1 (Eq. 11; the
default ``"medial"`` came later). The sample count and rule are pinned so that the paper's method stays
itself whatever the defaults become."""


def paper_method(config: Config) -> Config:
    """``config`` with the paper's unmodified planning method (every beyond-the-paper term off)."""
    config = _replace_section(_replace_section(config, "planner", **PAPER_METHOD), "grid", **PAPER_GRID)
    return _replace_section(_replace_section(config, "baseline", **PAPER_BASELINE), "gpis", **PAPER_GPIS)


def shipped_config(name: str) -> Path:
    """Path of a shipped config (``configs/NAME.toml`` in a checkout; installed as the data package
    ``planners.configs``). A missing one is a :class:`ConfigError` naming the ones that exist."""
    import importlib.resources

    try:
        folder = Path(str(importlib.resources.files("planners.configs")))
    except ModuleNotFoundError:  # not installed as a package: a plain checkout on sys.path
        folder = Path(__file__).resolve().parents[1] / "configs"
    path = folder / f"{name}.toml"
    if not path.is_file():
        found = ", ".join(sorted(p.stem for p in folder.glob("*.toml"))) or "none"
        raise ConfigError(f"shipped config {name!r} not found in {folder} (broken install?); shipped: {found}")
    return path


def load_config(path: str | Path | None = None) -> Config:
    """The defaults, updated from the TOML file at ``path`` (if given). A bare name that is not a file
    (no folder, no suffix: ``paper``, ``thin_walls``) is a shipped config (:func:`shipped_config`)."""
    if path is None:
        return Config()
    path = Path(path)
    if not path.is_file() and path.parent == Path(".") and not path.suffix:
        path = shipped_config(path.name)  # a missing one is a ConfigError naming the shipped ones
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None
    return config_from_dict(data, where=str(path))
