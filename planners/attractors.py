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

Beyond the paper (both off with their gains at 0, ``configs/paper.toml``):
- Opposition (:func:`opposition_bias`): the paper leaves grasp quality out of the loop, and its
  attractors only seek normals opposite to each fingertip's own pad normal, so parallel fingers
  of a four-fingered hand settle on one face. For a hull of vectors ``v_k``, ``m = sum_k lambda_k
  v_k`` is its point nearest to the origin (weights ``lambda`` on the simplex), 0 exactly when
  the origin is in the hull, and ``E = |m|^2 / 2`` is descended with ``lambda`` held at its
  optimum (the envelope theorem; gradients by autodiff). With ``opposition = "force"`` the vectors
  are the outward normals (force balance with normal forces alone): each attractor's Eq. 34 target
  normal ``-n_fin`` is biased by ``-opposition_gain dE/dn_i`` (the normals turn, the fingers follow),
  capped at half the convergence tolerance's ``sin(normal_tol)`` so that a pose whose hand cannot
  turn further still converges (the default). ``opposition = "wrench"`` adds a second hull: the
  contacts' friction-cone wrenches (``planners.quality``'s primitive wrenches, forces and torques
  about the cloud centre in object radii, cones of ``opposition_friction`` with 4 edges), whose
  hull holds the origin exactly when the contacts are in force closure at that friction. Its
  ``E`` adds to the normal bias and also slides each attractor along the surface, ``-opposition_gain
  k_tan length^2 dE/da_i`` (the lever arms: e.g. a thumb opposite the middle of the fingers rather
  than near one end of a long object), capped at a quarter of ``position_tol`` per step and scaled
  down as the fingertip lags (the attractor never runs away from a finger that cannot follow); it
  is 0 once in force closure, and a plan converges only when it is below ``opposition_tol``. The
  force hull keeps turning the normals after closure, for a margin (epsilon). Not the default yet:
  measured only on the 2-core CPU on reduced grids (16 attempts, failed-only retries; README,
  "Results: the wrench opposition"): Dora x banana, 36 poses, feasible 55.6 % (force) against
  50.0 % (wrench) and 66.7 % (the cone term alone), force closure in 11 of 14 collision-free
  converged grasps (cone alone 12 of 14; force: 11 of 20 converged); Allegro x banana, 16 poses, mean
  epsilon of feasible grasps 0.052 (force), 0.043 (wrench), 0.025 (cone alone: it stops at
  marginal closure). A 400-pose GPU comparison decides.
- Spacing (:func:`spacing_push`): attractors of different fingers closer than ``spacing`` (the
  fingertip width times ``attractor_spacing``) push each other apart along the surface.
- Follow (:func:`follow_push`, ``k_follow``): the attractors lead and the IK follows, but when a
  finger's links meet the object on the way (the link-object clearance rows of
  :mod:`planners.clearance` active on one of its bodies) the clearance rows and the fingertip task
  pull against each other and the plan stalls with the tip centimetres short (Allegro x banana:
  every pose of a 36-pose grid stopped "no progress", tips 5-45 mm from their attractors). Then the
  attractor gives way: it slides (tangentially) a share ``k_follow`` of the way toward the finger's
  tip per step, so the contact settles where the finger can reach with its links clear; Eq. 34 and
  the opposition keep acting on it, and the plan is still judged at every level. A finger that is
  not blocked, or whose tip is at its attractor, is not touched.
- Opposed start (:func:`oppose_attractors`, ``attractor_init = "opposed"``): the pad-normal rays
  put every attractor on the face in front of its finger; with the palm facing the object that is
  one face for all fingers, and the Eq. 34 drift and the opposition bias are too slow to carry one
  contact around the object (measured: contact normals within ~60 degrees of each other, no force
  closure). The finger whose pad normal most opposes the others' (the thumb; found from the
  kinematics, no hand-specific names) starts instead on the far side of the object, where the
  line from the interior point against the others' mean normal leaves the surface.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gpis_jax import gpis as gp
from gpis_jax.safe_math import clip_norm, safe_norm, safe_normalize

from .config import PlannerConfig
from .ik import damped_pinv
from .quality import primitive_wrenches

HULL_UNROLL = 8  # hull solver iterations per XLA loop step: the same arithmetic, fewer GPU launches (min_norm_weights)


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


def _ray_crossing(gpis, start, axis, config: PlannerConfig):
    """``(found, point)``: the first outside-to-inside crossing of the zero level on ``start + t axis``, t in [0, 1]."""
    found, lo, hi, _ = first_crossing(
        lambda t: gp.value(gpis, start + t[0] * axis)[None], 1, config.ray_samples,
        config.bisection_steps, start.dtype)
    return found[0], start + 0.5 * (lo[0] + hi[0]) * axis


def init_attractor(gpis, fingertip, surface_points, config: PlannerConfig, pad_normal=None):
    """Initial attractor (3,) for a fingertip at ``fingertip`` (3,), Fig. 4.

    ``surface_points`` (m, 3): the GPIS training surface samples in metres (the fallback set).
    ``pad_normal`` (3,) (``[planner] attractor_init = "pad_normal"``, beyond the paper): first try the
    ray from the fingertip along its own pad normal (length p_max), so that parallel fingers start on
    parallel, not converging, rays and their attractors start as far apart as the fingers; where that
    ray misses the object, the paper's ray toward the interior point is used.
    """
    axis = gpis.interior - fingertip
    found, on_ray = _ray_crossing(gpis, fingertip, axis, config)
    # Fallback: the surface sample nearest to the ray segment.
    along = jnp.clip((surface_points - fingertip) @ axis / jnp.maximum(axis @ axis, 1e-30), 0.0, 1.0)
    distance = safe_norm(surface_points - (fingertip + along[:, None] * axis))
    nearest = surface_points[jnp.argmin(distance)]
    start = jnp.where(found, on_ray, nearest)
    if pad_normal is None:
        return start
    found_pad, on_pad = _ray_crossing(gpis, fingertip, pad_normal * gpis.scale, config)
    return jnp.where(found_pad, on_pad, start)


def opposing_finger(pad_normals):
    """Index of the finger whose pad normal (n, 3) most opposes the mean of the others' (the thumb)."""
    n = pad_normals.shape[0]
    others = (jnp.sum(pad_normals, axis=0)[None, :] - pad_normals) / max(n - 1, 1)
    return jnp.argmin(jnp.sum(pad_normals * others, axis=1))


def oppose_attractors(gpis, attractors, pad_normals, config: PlannerConfig):
    """Move the opposing finger's attractor (:func:`opposing_finger`) to the far side of the object
    from the others: the first zero crossing on the ray from ``interior + p_max d`` toward the interior,
    ``d`` minus the others' mean outward normal; unchanged if that ray finds no crossing."""
    k = opposing_finger(pad_normals)
    normals = jax.vmap(lambda p: gp.surface(gpis, p)[1])(attractors)
    mask = (jnp.arange(attractors.shape[0]) != k)[:, None]
    direction = -safe_normalize(jnp.sum(jnp.where(mask, normals, 0.0), axis=0))
    start = gpis.interior + 2.0 * gpis.scale * direction
    found, point = _ray_crossing(gpis, start, gpis.interior - start, config)
    return attractors.at[k].set(jnp.where(found, point, attractors[k]))


def project_to_simplex(v):
    """Euclidean projection of ``v`` (n,) onto the probability simplex: ``max(v - theta, 0)`` with
    ``theta = max_k (sum of the k largest entries - 1) / k`` (the sort-based rule of Held et al. 1974 /
    Duchi et al. 2008 takes the k where the sorted entries stop exceeding that average, and there the
    average is largest). Computed without a sort: entry i's candidate sums the entries >= v_i, an
    (n, n) comparison, which fuses into one kernel on a GPU where a sort inside the planner's loop
    could not (the hull solvers below call it every iteration)."""
    at_least = v[None, :] >= v[:, None]  # (i, j): v_j >= v_i
    # elementwise sums (no matrix product: exact whatever the matmul precision, and no 0 * inf)
    top = jnp.sum(jnp.where(at_least, v[None, :], 0.0), axis=1)
    theta = jnp.max((top - 1.0) / jnp.sum(at_least, axis=1).astype(v.dtype))
    return jnp.maximum(v - theta, 0.0)


def min_norm_weights(vectors, iterations: int = 64, accelerated: bool = False):
    """Weights ``lambda`` (n,) on the simplex minimising ``|sum_i lambda_i v_i|`` for ``vectors`` (n, d):
    the nearest point of their convex hull to the origin (projected gradient, fixed iterations).

    The fixed iterations run ``HULL_UNROLL`` to a loop step (``fori_loop(unroll=...)``): on the lent
    H200 (allegro x teacan, 6,400 rows, 2026-12-25) a planning iteration took 4.10 instead of 4.65 ms
    with 8; no change on the 2-core CPU.

    ``accelerated``: Nesterov momentum (FISTA) with the step ``1 / max_i sum_j |G_ij|`` (a bound on
    the Gram matrix's largest eigenvalue) instead of ``1 / trace G``: needed for the dozens of
    friction-cone wrenches of :func:`opposition_vectors`, where the plain step crawls.
    """
    n = vectors.shape[0]
    gram = vectors @ vectors.T

    weights = jnp.full((n,), 1.0 / n, vectors.dtype)
    if not accelerated:
        step = 1.0 / jnp.maximum(jnp.trace(gram), 1e-9)
        return jax.lax.fori_loop(0, iterations, lambda _, w: project_to_simplex(w - step * (gram @ w)), weights, unroll=HULL_UNROLL)
    step = 1.0 / jnp.maximum(jnp.max(jnp.sum(jnp.abs(gram), axis=1)), 1e-9)

    def fista(_, carry):
        w, z, t = carry
        w_next = project_to_simplex(z - step * (gram @ z))
        t_next = 0.5 * (1.0 + jnp.sqrt(1.0 + 4.0 * t * t))
        return w_next, w_next + ((t - 1.0) / t_next) * (w_next - w), t_next

    return jax.lax.fori_loop(0, iterations, fista, (weights, weights, jnp.ones((), vectors.dtype)), unroll=HULL_UNROLL)[0]


def opposition_vectors(attractors, attractor_normals, centre, length, config: PlannerConfig):
    """The contact wrenches of ``opposition = "wrench"`` (module docstring): their hull holds the origin
    exactly when the contacts at the attractors are in force closure at ``opposition_friction``.

    The primitive wrenches of ``planners.quality`` (the Ferrari-Canny ones, force then torque), pushing
    along the inward normals, torques about ``centre`` in units of ``length`` (m), with friction cones
    of ``opposition_friction`` linearised by 4 edges (n * 4, 6) or, with ``opposition_friction = 0``,
    one frictionless wrench per contact (n, 6).
    """
    frictionless = not config.enabled("opposition_friction")
    return primitive_wrenches(attractors, -attractor_normals, centre, length,
                              0.0 if frictionless else config.opposition_friction, 1 if frictionless else 4)


def _hull_descent(vectors_at, attractors, attractor_normals, accelerated: bool):
    """``(dE/da, dE/dn)``, each (n, 3), of ``E = |m|^2 / 2``, ``m`` the point of the hull of
    ``vectors_at(attractors, attractor_normals)`` nearest to the origin, ``lambda`` held at its optimum."""
    weights = jax.lax.stop_gradient(min_norm_weights(vectors_at(attractors, attractor_normals), accelerated=accelerated))

    def energy(points, normals):
        return 0.5 * jnp.sum(jnp.square(weights @ vectors_at(points, normals)))

    return jax.grad(energy, argnums=(0, 1))(attractors, attractor_normals)


def opposition_bias(attractors, attractor_normals, centre, length, config: PlannerConfig):
    """Opposition terms of the attractors (module docstring): ``(normal_bias, slide)``, each (n, 3);
    ``slide`` is zero for ``opposition = "force"``.

    attractors, attractor_normals: (n, 3) positions (m, world) and outward unit GPIS normals there.
    centre (3,), length (): the torque reference point and lever-arm unit (m; ``"wrench"`` only).
    The normal bias ``-opposition_gain dE/dn_i`` over the hull of the normals (``"wrench"``: plus that
    over the hull of :func:`opposition_vectors`), capped at half ``sin(normal_tol)``; the slide
    (``"wrench"``) ``-opposition_gain k_tan length^2 dE/da_i`` (m) over the wrench hull, which the
    planner projects on the tangent plane, capped at a quarter of ``position_tol`` per step. The slide
    vanishes once the contacts are in force closure at ``opposition_friction``.
    """
    _, toward_normals = _hull_descent(lambda points, normals: normals, attractors, attractor_normals, False)
    slide = jnp.zeros_like(attractors)
    if config.opposition == "wrench":  # the normal term keeps turning the normals after closure (its margin)
        toward_points, cone_toward_normals = _hull_descent(
            lambda points, normals: opposition_vectors(points, normals, centre, length, config),
            attractors, attractor_normals, True)
        toward_normals = toward_normals + cone_toward_normals
        slide = clip_norm(-config.opposition_gain * config.k_tan * length ** 2 * toward_points, 0.25 * config.position_tol)
    cap = 0.5 * jnp.sin(jnp.deg2rad(config.normal_tol_deg))
    return clip_norm(-config.opposition_gain * toward_normals, cap), slide


def spacing_push(attractors, spacing):
    """(n, 3) displacement pushing apart attractors closer than ``spacing`` (m), before tangent projection."""
    offset = attractors[:, None, :] - attractors[None, :, :]  # (n, n, 3): from j to i
    distance = safe_norm(offset)
    overlap = jnp.maximum(spacing - distance, 0.0) * (1.0 - jnp.eye(attractors.shape[0], dtype=attractors.dtype))
    direction = offset / jnp.where(distance > 0, distance, 1.0)[..., None]
    return jnp.sum(overlap[..., None] * direction, axis=1)


def follow_push(tip_pos, attractors, blocked, lagging):
    """(n, 3) displacement of each attractor toward its fingertip, before tangent projection: ``tip -
    attractor`` for a finger that is ``blocked`` (n,) (some link of it too close to the object:
    :class:`planners.clearance.ClearanceRows`) and ``lagging`` (n,) (its tip not yet at the attractor), 0
    otherwise. Times ``k_follow`` it is the share of the lag the attractor gives way per step (module
    docstring, "Follow")."""
    moving = (blocked & lagging)[:, None]
    return jnp.where(moving, tip_pos - attractors, 0.0)


def attractor_velocity(surface: gp.SurfaceDerivatives, fingertip_normal, config: PlannerConfig,
                       normal_bias=None, push=None):
    """One step of the attractor (3,) in metres: Eq. 34 (tangential) + Eq. 36 (normal, Newton).

    surface: the GPIS at the attractor (world units). fingertip_normal: (3,) unit, world.
    normal_bias (3,): added to Eq. 34's target normal ``-n_fin`` (:func:`opposition_bias`);
    push (3,): a further tangential displacement (:func:`spacing_push` times ``k_spacing``, plus
    :func:`follow_push` times ``k_follow``).
    """
    normal = surface.normal
    tangent_projector = jnp.eye(3, dtype=normal.dtype) - jnp.outer(normal, normal)
    target = -fingertip_normal if normal_bias is None else -fingertip_normal + normal_bias
    normal_error = target - normal  # drives n_att toward -n_fin (+ bias)
    v_tan = config.k_tan * damped_pinv(surface.dn_dp, config.attractor_damping) @ normal_error  # Eq. 34
    if push is not None:
        v_tan = v_tan + push
    v_tan = tangent_projector @ v_tan
    slope = jnp.dot(normal, surface.dl_dp)
    slope = jnp.where(jnp.abs(slope) > 1e-9, slope, 1e-9)
    v_nml = -config.k_nml * surface.l / slope * normal  # Eq. 36 (Newton form, module docstring)
    return clip_norm(v_tan + v_nml, config.max_attractor_step)


def surface_distance(surface: gp.SurfaceDerivatives):
    """Unsigned first-order distance (m) from a point to the GPIS zero level: ``|l| / |dl/dp|``."""
    return jnp.abs(gp.first_order_distance(surface.l, surface.dl_dp))
