"""The spherical grid of initial palm poses (Sec. IV-B, Fig. 11b).

Around the point-cloud centre ``c`` the azimuth ``theta`` takes ``num_azimuth`` even values in
``[0, 2 pi)`` (2 pi excluded) and the polar angle ``phi`` takes ``num_polar`` even values in
``[-pi/2, pi/2]`` (both ends included); the direction is
``u = (cos phi cos theta, cos phi sin theta, sin phi)``. Poses are ordered polar-major:
index ``i_polar * num_azimuth + i_azimuth``.

Orientation: the palm faces the centre (its approach axis maps to ``-u``). Its up axis (the
direction the fingers extend in) maps to, by ``[grid] up``:
- ``"polar"`` (the paper's grid): ``e_phi = (-sin phi cos theta, -sin phi sin theta, cos phi)``, the
  direction of increasing polar angle, defined at the poles too;
- ``"narrow"`` (beyond the paper): the object's narrowest direction as seen from the palm, the minor
  principal axis of the surface samples projected on the plane normal to ``u`` (signed toward
  ``e_phi``), so that the fingers close across the object's thin side and a row of parallel fingers
  lies along its long side, as a person grasps a can from the side. Where the projection is nearly
  isotropic (principal variances within ``ISOTROPY_RATIO``: spheres, a can seen end-on), the axis is
  ill-defined and ``e_phi`` is kept.
``roll`` turns the palm further about its approach axis.

Attempts (beyond the paper; ``[grid] attempts``, 1 in ``configs/paper.toml``): the planner starts
from every grid point ``attempts`` times, the palm turned about its approach axis by the A even
turns ``2 pi j / A`` (:func:`attempt_starts`; 8 by default: 45 degree steps), taken in a spread-first
order (:func:`attempt_rolls`: 0, 180, 90, 270, 45, 225, 135, 315 degrees for A = 8), so that the
first k attempts are always about evenly spread. That matters with ``[grid] retry = "failed"``
(``planners.attempts``), where attempt k runs only for the points still without a feasible grasp:
the half turn (which swaps the sides the thumb and the fingers close from) finds more new grasps
than a neighbouring 45 degree turn (measured: README). The palm position, and so the reach rule
below, is the same for every attempt; ``planners.result.best_attempts`` keeps one grasp per grid point.

Distance (the paper: "the closing fingers can just reach the object"; its rule is not given).
Ours: with the fingers in the natural posture q*, let ``d_tip`` be the largest distance of a
fingertip in front of the palm along the approach axis, and ``h(u) = max_j (p_j - c) . u`` the
support of the object's surface samples toward the palm. Then ``r = h(u) + d_tip + margin``: the
foremost fingertip just touches the plane that bounds the object on the palm's side, so the
fingers start around, not inside, the object, and the attractors are close.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpis_jax.precision import full_precision
from hands.kinematics import finger_fk
from hands.se3 import look_at_rotation, so3_exp

from .config import GridConfig
from .program_cache import cached_jit


ISOTROPY_RATIO = 1.1  # "narrow": keep e_phi where the projected principal variances differ by less

# module level, through the program cache: compiled once per hand structure, and traced once per
# structure and machine rather than once per process (a warm 2-core CPU process spent 2.4 s on it)
_finger_fk = cached_jit("finger_fk", finger_fk)


def _orientations_fn(direction, up, approach_palm, up_palm, roll):
    """(B, 3, 3) palm rotations facing ``-direction`` (B, 3) with the palm up axis toward ``up`` (B, 3),
    then turned by ``roll`` (3, 3) about the palm's own approach axis (palm frame)."""
    return jax.vmap(lambda d, u: look_at_rotation(-d, u, approach_palm, up_palm) @ roll)(direction, up)


_orientations = cached_jit("palm_orientations", _orientations_fn)


def narrow_up(surface_points, centre, direction, polar_up):
    """(B, 3) unit up axes for ``up = "narrow"`` (module docstring): per viewing direction ``u``
    (B, 3), the minor principal axis of the samples (m, 3) projected on the plane normal to ``u``,
    signed toward ``polar_up`` (B, 3); ``polar_up`` itself where the projection is nearly isotropic."""
    offsets = np.asarray(surface_points, float) - np.asarray(centre, float)
    ups = []
    for u, fallback in zip(np.asarray(direction, float), np.asarray(polar_up, float)):
        lateral = np.cross(u, fallback)
        basis = np.stack([fallback, lateral])  # (2, 3), orthonormal in the plane normal to u
        planar = offsets @ basis.T
        values, vectors = np.linalg.eigh(np.cov(planar.T))  # ascending
        if values[1] <= ISOTROPY_RATIO * max(values[0], 1e-18):
            ups.append(fallback)
            continue
        up = vectors[:, 0] @ basis
        ups.append(up if up @ fallback >= 0 else -up)
    return np.asarray(ups)


def attempt_rolls(attempts: int) -> np.ndarray:
    """(attempts,) rad: the turn of each attempt about the palm's approach axis: the A turns
    ``2 pi j / A`` ordered by the bit-reversed j (the van der Corput order: 0, 1/2, 1/4, 3/4, 1/8, ...
    of a full turn for A a power of two), so every prefix is spread about evenly round the circle."""
    attempts = int(attempts)
    bits = max(attempts - 1, 0).bit_length()
    reverse = lambda j: int(format(j, f"0{bits}b")[::-1], 2) if bits else 0  # noqa: E731
    order = sorted(range(attempts), key=reverse)
    return 2.0 * np.pi * np.asarray(order, float) / attempts


class PalmGrid(NamedTuple):
    """Initial palm poses, world frame: palm_pos (B, 3) m, palm_rot (B, 3, 3), azimuth/polar (B,) rad,
    radius (B,) m (palm distance from the centre)."""

    palm_pos: np.ndarray
    palm_rot: np.ndarray
    azimuth: np.ndarray
    polar: np.ndarray
    radius: np.ndarray


def grid_angles(config: GridConfig):
    """Azimuth and polar angles (B,) of the grid, polar-major order."""
    azimuth = np.arange(config.num_azimuth) * (2.0 * np.pi / config.num_azimuth)
    polar = np.linspace(-np.pi / 2, np.pi / 2, config.num_polar) if config.num_polar > 1 else np.zeros(1)
    polar_grid, azimuth_grid = np.meshgrid(polar, azimuth, indexing="ij")
    return azimuth_grid.reshape(-1), polar_grid.reshape(-1)


@full_precision
def fingertip_standoff(hand) -> float:
    """``d_tip``: the largest fingertip distance in front of the palm along the approach axis at q* (m)."""
    tip_pos, _ = _finger_fk(hand, jnp.asarray(hand.q_star))
    return float(jnp.max(tip_pos @ jnp.asarray(hand.approach_axis)))


@full_precision
def palm_grid(hand, surface_points, centre, config: GridConfig = GridConfig()) -> PalmGrid:
    """The grid of initial palm poses for ``hand`` around an object given by its surface samples.

    surface_points: (m, 3) metres; centre: (3,) the point-cloud centre (the GPIS centre).
    """
    azimuth, polar = grid_angles(config)
    direction = np.stack([np.cos(polar) * np.cos(azimuth), np.cos(polar) * np.sin(azimuth), np.sin(polar)], 1)
    up = np.stack([-np.sin(polar) * np.cos(azimuth), -np.sin(polar) * np.sin(azimuth), np.cos(polar)], 1)
    if config.up == "narrow":
        up = narrow_up(surface_points, centre, direction, up)
    support = np.max((np.asarray(surface_points) - centre) @ direction.T, axis=0)
    radius = support + fingertip_standoff(hand) + config.standoff_margin
    palm_pos = np.asarray(centre) + radius[:, None] * direction
    approach_palm = jnp.asarray(hand.approach_axis, dtype=jnp.float64 if jax.config.x64_enabled else jnp.float32)
    up_palm = jnp.asarray(hand.up_axis, dtype=approach_palm.dtype)
    roll = so3_exp(approach_palm * config.roll)  # turn about the palm's own approach axis
    palm_rot = np.asarray(_orientations(jnp.asarray(direction, approach_palm.dtype), jnp.asarray(up, approach_palm.dtype),
                                        approach_palm, up_palm, roll))
    return PalmGrid(palm_pos=palm_pos, palm_rot=palm_rot, azimuth=azimuth, polar=polar, radius=radius)


def attempt_rows(attempt, points: int, which=None) -> np.ndarray:
    """Row indices into :func:`attempt_starts` of attempt(s) ``attempt`` (int or (n,) ints) of the grid
    points ``which`` ((n,) ints; None: all ``points`` of them): ``attempt * points + which``."""
    which = np.arange(points) if which is None else np.asarray(which, int)
    return np.asarray(attempt, int) * int(points) + which


@full_precision
def attempt_starts(hand, grid: PalmGrid, attempts: int) -> PalmGrid:
    """The planner's start poses: the grid repeated ``attempts`` times, attempt-major (row
    ``k * B + i`` is grid pose i turned by :func:`attempt_rolls` ``[k]`` about the palm's own approach
    axis; the palm positions and grid angles repeat). ``attempts = 1`` returns ``grid`` itself."""
    if attempts == 1:
        return grid
    approach_palm = np.asarray(hand.approach_axis, float)
    turns = np.stack([np.asarray(so3_exp(jnp.asarray(approach_palm * roll))) for roll in attempt_rolls(attempts)])
    palm_rot = np.einsum("bij,kjl->kbil", np.asarray(grid.palm_rot), turns).astype(np.asarray(grid.palm_rot).dtype)
    repeat = lambda values: np.tile(np.asarray(values), (attempts,) + (1,) * (np.ndim(values) - 1))  # noqa: E731
    return PalmGrid(palm_pos=repeat(grid.palm_pos), palm_rot=palm_rot.reshape((-1, 3, 3)), azimuth=repeat(grid.azimuth),
                    polar=repeat(grid.polar), radius=repeat(grid.radius))
