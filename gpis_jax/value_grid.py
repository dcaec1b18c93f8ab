"""A lattice of the GPIS value ``l``, looked up by trilinear interpolation: which of many points lie deepest.

Why: the planner's link-object clearance task (``planners.clearance``) needs, every step, the point of
each hand body that lies deepest toward the object; the exact posterior mean at a point costs one
kernel term per training input (Eq. 5), and the hand carries hundreds of clearance points (Allegro: 564
points x 75 training inputs per pose per step: about 70 % of a planning step on the 2-core CPU, measured
2026-12-25). ``l`` is a smooth field (the thin-plate kernel is C^2) fitted once, so a lattice of its
values computed once per object ranks the points for eight lookups each; the clearance task then takes
the exact mean at the one point it picked per body, so the row it builds (distance, normal, target)
is the GP's own and only the choice of the point comes from the lattice.

The lattice: ``resolution`` nodes per axis over the box of the surface training samples widened by
``margin_m`` on every side (normalised coordinates of Eq. 9; one shape for every object, so the
lattices of objects stack like their GPIS). Trilinear interpolation of a field with bounded second
derivatives errs by at most ``h^2 / 8`` times the sum of its three second derivatives along the axes
(``h`` the node spacing, ``(extent + 2 margin) / (resolution - 1)``: 3.4 mm for a 10 cm object): near a
surface of curvature radii ``R1``, ``R2`` that is about ``h^2 / 8 (1/R1 + 1/R2)`` in metres, 0.2 mm for ``h``
= 3.4 mm and ``R1 = R2`` = 15 mm (``tests/test_value_grid.py`` measures it against the exact mean: under
0.5 mm, median under 0.1 mm, within 2 cm of the teacan). Outside the box
a point gets the value at the nearest box point plus its distance beyond the box (normalised units,
which is what ``l`` grows by per unit length near the surface), so points far from the object rank far.
Frames and units: world points in metres in, ``l`` (dimensionless, normalised GP units) out.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .errors import OptionError
from .gpis import GPIS, to_normalized, value

RESOLUTION = 48  # lattice nodes per axis
MARGIN_M = 0.03  # the lattice reaches this far (m) beyond the surface samples' box on every side
_CHUNK = 8192  # nodes evaluated per call while building (one compiled program per training size)


class ValueGrid(NamedTuple):
    """``l`` at the nodes of a lattice (a pytree; stacks along a leading axis like :class:`~gpis_jax.gpis.GPIS`).

    lower: (3,) the first node, normalised coordinates (Eq. 9). spacing: (3,) node spacing per axis,
    normalised. values: (R, R, R) the posterior mean ``l`` (Eq. 5) at node ``lower + (i, j, k) * spacing``.
    """

    lower: jax.Array
    spacing: jax.Array
    values: jax.Array


_node_values = jax.jit(jax.vmap(value, in_axes=(None, 0)))


def value_grid(gpis: GPIS, resolution: int = RESOLUTION, margin_m: float = MARGIN_M) -> ValueGrid:
    """The lattice of ``gpis`` (module docstring), computed in the model's dtype (host arrays)."""
    if int(resolution) < 2:
        raise OptionError(f"value_grid: resolution must be >= 2, got {resolution}")
    surface = gpis.surface_x
    margin = float(margin_m) / float(gpis.scale)
    lower = surface.min(axis=0) - margin
    spacing = (surface.max(axis=0) + margin - lower) / (int(resolution) - 1)
    axes = [lower[d] + spacing[d] * np.arange(resolution) for d in range(3)]
    nodes_x = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    dtype = np.asarray(gpis.train_x).dtype
    nodes = (nodes_x * float(gpis.scale) + np.asarray(gpis.centre)).astype(dtype)  # world, metres
    padded = np.concatenate([nodes, np.repeat(nodes[:1], -len(nodes) % _CHUNK, axis=0)])
    values = np.concatenate([np.asarray(_node_values(gpis, jnp.asarray(padded[i:i + _CHUNK])))
                             for i in range(0, len(padded), _CHUNK)])[: len(nodes)]
    return ValueGrid(lower=lower.astype(dtype), spacing=spacing.astype(dtype),
                     values=values.reshape((int(resolution),) * 3).astype(dtype))


def grid_value(grid: ValueGrid, gpis: GPIS, point):
    """``l`` at a world point (3,) in metres, interpolated from ``grid`` (the lattice of ``gpis``;
    outside it: the nearest box point's value plus the normalised distance beyond the box)."""
    x = to_normalized(gpis, point)
    resolution = grid.values.shape[0]
    cell = (x - grid.lower) / grid.spacing  # lattice coordinates
    inside = jnp.clip(cell, 0.0, resolution - 1.0)
    beyond = jnp.sqrt(jnp.sum(jnp.square((cell - inside) * grid.spacing)))
    base = jnp.clip(jnp.floor(inside), 0, resolution - 2).astype(jnp.int32)
    t = inside - base
    corners = jax.lax.dynamic_slice(grid.values, (base[0], base[1], base[2]), (2, 2, 2))
    along_x = corners[0] * (1.0 - t[0]) + corners[1] * t[0]
    along_y = along_x[0] * (1.0 - t[1]) + along_x[1] * t[1]
    return along_y[0] * (1.0 - t[2]) + along_y[1] * t[2] + beyond
