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
    tip_clearance: float = -0.0015  # fingertip (distal) links may sink at most this deep, the pads touching (m; negative: inside)
    clearance_weight: float = 1.0  # weight of an active clearance row against the fingertip task's rows (least squares)
    self_collision_gain: float = 0.5  # link-link clearance task: share of a violation corrected per step (0: off, the paper)
    self_clearance: float = 0.002  # clearance kept between links of different fingers / the palm (m)
    attractor_spacing: float = 1.0  # attractors of different fingers keep this many fingertip widths apart (0: off, the paper)
    k_spacing: float = 0.5  # share of a spacing violation corrected per step
    opposition_gain: float = 1.0  # attractors drift so that the contact normals oppose each other (0: off, the paper)
    attractor_init: str = "pad_normal"  # attractor start: "centre" (the paper's ray toward the interior, Fig. 4) or "pad_normal" (first along the pad normal)
    palm_target: str = "interior"  # Eq. 23 pulls the fingertip centroid to: "centre" (the paper's cloud centre) or "interior" (the GPIS interior sample, inside even for curved objects)
    stall_steps: int = 100  # stall window: every this many steps the net motion since the last window is checked
    stall_distance: float = 1e-3  # stalled: hand and attractors moved less than this net over a window (m for positions, rad for joints)
    ray_samples: int = 48  # samples along the fingertip-to-centre ray of the attractor init
    bisection_steps: int = 30  # bisection refinements of the ray crossing

    def validate(self, section: str = "planner") -> None:
        require(self.jacobian in ("geometric", "autodiff"), section, f"jacobian must be 'geometric' or 'autodiff', got {self.jacobian!r}")
        require(self.joint_limit_rule in ("paper", "one_sided"), section, f"joint_limit_rule must be 'paper' or 'one_sided', got {self.joint_limit_rule!r}")
        require(self.palm_target in ("centre", "interior"), section, f"palm_target must be 'centre' or 'interior', got {self.palm_target!r}")
        require(self.attractor_init in ("centre", "pad_normal"), section, f"attractor_init must be 'centre' or 'pad_normal', got {self.attractor_init!r}")
        require(self.max_steps >= 1, section, "max_steps must be >= 1")
        require(self.tip_clearance <= self.link_clearance, section, "tip_clearance must be <= link_clearance")
        for name in ("alpha", "beta", "k_tan", "k_nml", "collision_gain", "link_clearance", "clearance_weight", "self_collision_gain",
                     "self_clearance", "attractor_spacing", "k_spacing", "opposition_gain"):
            require(getattr(self, name) >= 0, section, f"{name} must be >= 0")
        for name in ("damping", "attractor_damping", "max_palm_step", "max_palm_rotation_step",
                     "max_joint_step", "max_attractor_step", "position_tol", "normal_tol_deg",
                     "surface_tol", "stall_distance"):
            require(getattr(self, name) > 0, section, f"{name} must be > 0")
        require(self.stall_steps >= 1, section, "stall_steps must be >= 1")
        require(self.ray_samples >= 2 and self.bisection_steps >= 0, section, "ray_samples >= 2, bisection_steps >= 0")


@dataclasses.dataclass(frozen=True)
class EvaluationConfig:
    """How a finished plan is judged (not used by the planning step itself)."""

    penetration_tol: float = 0.003  # collision_free: deepest link penetration below this (m)

    def validate(self, section: str = "evaluation") -> None:
        require(self.penetration_tol >= 0, section, "penetration_tol must be >= 0")


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """The spherical grid of initial palm poses (Sec. IV-B)."""

    num_azimuth: int = 20  # azimuth samples in [0, 2 pi), 2 pi excluded
    num_polar: int = 20  # polar samples in [-pi/2, pi/2], both ends included
    roll: float = 0.0  # extra rotation of the palm about its approach axis (rad)
    standoff_margin: float = 0.0  # added to the reach rule's palm distance (m)

    def validate(self, section: str = "grid") -> None:
        require(self.num_azimuth >= 1 and self.num_polar >= 1, section, "num_azimuth and num_polar must be >= 1")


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
    """The joint-space-searching baseline (Sec. IV-C)."""

    num_directions: int = 64  # joint-space closing directions tried per pose
    closing_steps: int = 60  # samples along each closing direction
    bisection_steps: int = 20  # bisection refinements of each finger's first surface crossing
    seed: int = 0  # seed of the random closing directions

    def validate(self, section: str = "baseline") -> None:
        require(self.num_directions >= 1 and self.closing_steps >= 2 and self.bisection_steps >= 0, section,
                "num_directions >= 1, closing_steps >= 2, bisection_steps >= 0")


@dataclasses.dataclass(frozen=True)
class Config:
    """A whole run's configuration."""

    gpis: GPISConfig = GPISConfig()
    planner: PlannerConfig = PlannerConfig()
    evaluation: EvaluationConfig = EvaluationConfig()
    grid: GridConfig = GridConfig()
    quality: QualityConfig = QualityConfig()
    baseline: BaselineConfig = BaselineConfig()

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **sections) -> "Config":
        return dataclasses.replace(self, **sections)


SECTIONS = {f.name: f.type for f in dataclasses.fields(Config)}


def config_from_dict(data: dict, where: str = "config") -> Config:
    """Build a :class:`Config` from a nested dict (a parsed TOML file), strictly."""
    types = {f.name: type(f.default) for f in dataclasses.fields(Config)}
    check_keys(data, list(types), where, noun="section")
    return Config(**{name: section_from_dict(types[name], table, name) for name, table in data.items()})


def _replace_section(config: Config, name: str, **values) -> Config:
    section = dataclasses.replace(getattr(config, name), **values)
    section.validate(name)
    return config.replace(**{name: section})


def apply_overrides(config: Config, *, poses: int | None = None, max_steps: int | None = None,
                    seed: int | None = None, samples: int | None = None) -> Config:
    """``config`` with the command-line overrides applied and validated (None keeps a value).

    poses: a square grid of that many initial palm poses (``--poses``, a perfect square);
    max_steps: ``[planner] max_steps``; seed: ``[gpis] sample_seed``; samples: ``[gpis] num_samples``.
    The CLI, the tables and the notebook all go through here, so an override means the same everywhere.
    """
    if poses is not None:
        side = math.isqrt(poses) if poses > 0 else 0
        if poses < 1 or side * side != poses:
            raise ConfigError(f"--poses {poses}: must be a perfect square (azimuth x polar grid), "
                              f"e.g. {max(side, 1) ** 2} or {(side + 1) ** 2}")
        config = _replace_section(config, "grid", num_azimuth=side, num_polar=side)
    if max_steps is not None:
        config = _replace_section(config, "planner", max_steps=max_steps)
    if seed is not None:
        config = _replace_section(config, "gpis", sample_seed=seed)
    if samples is not None:
        config = _replace_section(config, "gpis", num_samples=samples)
    return config


PAPER_METHOD = dict(collision_gain=0.0, self_collision_gain=0.0, attractor_spacing=0.0, opposition_gain=0.0,
                    attractor_init="centre", palm_target="centre")
"""The ``[planner]`` switches that turn the improvements off: the paper's method (``configs/paper.toml``)."""


def paper_method(config: Config) -> Config:
    """``config`` with the paper's unmodified planning method (every beyond-the-paper term off)."""
    return _replace_section(config, "planner", **PAPER_METHOD)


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
    """The defaults, updated from the TOML file at ``path`` (if given)."""
    if path is None:
        return Config()
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None
    return config_from_dict(data, where=str(path))
