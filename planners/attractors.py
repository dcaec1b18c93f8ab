"""Attractors: points sliding on the GPIS that guide the fingertips (Sec. III-D2, Fig. 4-5).

All functions act on ONE attractor (one finger); the planner vmaps over fingers and poses.
Positions in metres, world frame; normals unit, outward.

Initialisation (Fig. 4): the ray from the fingertip to the object centre; the attractor starts
where ``l`` first changes sign along it (coarse samples + bisection). The ray ends at the GPIS's
interior training point, which is the cloud centre unless that lies outside the object (see
``gpis_jax.gpis``), so the ray always ends inside. If ``l`` never changes
sign on the ray (the fingertip already inside the object, or a GPIS artefact), the fallback is
the training surface point nearest to the ray, so the start is always a surface point.

Motion per step = tangential (Eq. 34) + normal (Eq. 36):
- ``v_tan = k_tan (dn/dp)^+ (-n_fin - n_att)``, with ``dn/dp`` the derivative of the *unit*
  surface normal in world units (Eq. 35), a damped pseudo-inverse (flat faces have
  ``dn/dp = 0``), projected on the tangent plane so it only slides.
- Eq. 36 as printed, ``-k_nml / (n^T dl/dp)``, has neither ``l`` nor a direction. We use the
  Newton step that it abbreviates: to first order ``l(p + s n) = l + s n^T dl/dp``, which is 0 at
  ``s = -l / (n^T dl/dp)``, so ``v_nml = -k_nml l / (n^T dl/dp) n``; with ``k_nml = 1`` it is a full
  Newton step onto the zero level along the normal, with ``0 < k_nml < 1`` a damped one.
The sum is clipped to ``max_attractor_step``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gpis_jax import gpis as gp
from gpis_jax.safe_math import clip_norm, safe_norm

from .config import PlannerConfig
from .ik import damped_pinv


def first_crossing(values_at, count: int, num_samples: int, bisection_steps: int, dtype):
    """First outside-to-inside sign change of ``l`` along ``count`` parametrised paths, t in [0, 1].

    ``values_at``: ``t (count,) -> l (count,)`` (path k at its own ``t[k]``). The paths are sampled
    at ``num_samples`` common ``t`` values, the first bracket with ``l > 0`` then ``l <= 0`` is
    refined by ``bisection_steps`` bisections. Returns ``(found, lo, hi, l_at_start)``, each
    (count,): ``lo`` is outside, ``hi`` on or inside the surface.
    """
    ts = jnp.linspace(0.0, 1.0, num_samples, dtype=dtype)
    values = jax.vmap(lambda t: values_at(jnp.full((count,), t, dtype)))(ts)  # (T, count)
    crossing = (values[:-1] > 0) & (values[1:] <= 0)
    first = jnp.argmax(crossing, axis=0)

    def bisect(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        outside = values_at(mid) > 0
        return jnp.where(outside, mid, lo), jnp.where(outside, hi, mid)

    lo, hi = jax.lax.fori_loop(0, bisection_steps, bisect, (ts[first], ts[first + 1]))
    return jnp.any(crossing, axis=0), lo, hi, values[0]


def init_attractor(gpis, fingertip, surface_points, config: PlannerConfig):
    """Initial attractor (3,) for a fingertip at ``fingertip`` (3,), Fig. 4.

    ``surface_points`` (m, 3): the GPIS training surface samples in metres (the fallback set).
    """
    axis = gpis.interior - fingertip
    found, lo, hi, _ = first_crossing(
        lambda t: gp.value(gpis, fingertip + t[0] * axis)[None], 1, config.ray_samples,
        config.bisection_steps, fingertip.dtype)
    on_ray = fingertip + 0.5 * (lo[0] + hi[0]) * axis
    # Fallback: the surface sample nearest to the ray segment.
    along = jnp.clip((surface_points - fingertip) @ axis / jnp.maximum(axis @ axis, 1e-30), 0.0, 1.0)
    distance = safe_norm(surface_points - (fingertip + along[:, None] * axis))
    nearest = surface_points[jnp.argmin(distance)]
    return jnp.where(found[0], on_ray, nearest)


def attractor_velocity(surface: gp.SurfaceDerivatives, fingertip_normal, config: PlannerConfig):
    """One step of the attractor (3,) in metres: Eq. 34 (tangential) + Eq. 36 (normal, Newton).

    surface: the GPIS at the attractor (world units). fingertip_normal: (3,) unit, world.
    """
    normal = surface.normal
    tangent_projector = jnp.eye(3, dtype=normal.dtype) - jnp.outer(normal, normal)
    normal_error = -fingertip_normal - normal  # drives n_att toward -n_fin
    v_tan = config.k_tan * damped_pinv(surface.dn_dp, config.attractor_damping) @ normal_error  # Eq. 34
    v_tan = tangent_projector @ v_tan
    slope = jnp.dot(normal, surface.dl_dp)
    slope = jnp.where(jnp.abs(slope) > 1e-9, slope, 1e-9)
    v_nml = -config.k_nml * surface.l / slope * normal  # Eq. 36 (Newton form, module docstring)
    return clip_norm(v_tan + v_nml, config.max_attractor_step)


def surface_distance(surface: gp.SurfaceDerivatives):
    """Unsigned first-order distance (m) from a point to the GPIS zero level: ``|l| / |dl/dp|``."""
    return jnp.abs(gp.first_order_distance(surface.l, surface.dl_dp))
