r"""Grasp quality: the Ferrari-Canny epsilon ("largest-minimum resisted wrench", paper Sec. IV-C).

The paper scores planned grasps (Table III) by "the largest-minimum resisted wrench" of its
ref. [29] with a coefficient of friction (CoF) of 0.6: by that description the epsilon (Q1) metric of
Ferrari & Canny ("Planning optimal grasps", ICRA 1992). It states nothing else - neither the torque
scale nor the force normalisation - so its Table III values cannot be compared digit by digit with
ours. This module fixes the remaining choices as follows.

Contacts and cones
    Each contact ``i`` is a point ``p_i`` (3,) on the object, in metres, world frame, with the
    object's *inward* normal ``n_i`` (3,) there: the direction in which the finger pushes. Normals
    are normalised here; a zero normal means "this contact transmits no force" (its wrenches are
    all zero), which also lets callers pad grasps to a common number of contacts. The Coulomb cone
    of coefficient ``mu`` is linearised by ``E = num_edges`` edges

    .. math:: f_{ij} = n_i + \mu (\cos\theta_j\, t_{1,i} + \sin\theta_j\, t_{2,i}),
              \qquad \theta_j = 2\pi j / E,

    with ``(t_1, t_2)`` the tangent basis of :func:`tangent_basis`. **Every edge force has unit
    normal component** (``|f_ij| = sqrt(1 + mu^2)``; edges are not rescaled to unit length). The
    tangent basis is fixed in the world frame, so rotating a grasp rotates the edges' phases: with
    8 edges epsilon changes by at most a few per cent (the 8-gon lies between the circles of radii
    ``mu cos(pi/8)`` and ``mu``).

Wrenches
    ``w_ij = [f_ij, (p_i - c) x f_ij / L]`` (6,): force first, torque second (the paper's
    linear-then-angular order), torques about the reference point ``c`` = the centre of the object's
    point cloud, divided by the characteristic length ``L = torque_scale``. **This project uses
    L = the object's radius: the largest distance from ``c`` to the object's surface samples** (the
    caller computes and passes it). Then a unit force anywhere on the surface has torque at most 1,
    and epsilon does not change when the object and its grasp are scaled together.

Grasp wrench space and epsilon
    The unit-sum (L1) model: the sum of the contacts' normal force magnitudes is at most 1, so the
    grasp wrench space is ``GWS = conv(U_ij {w_ij})``, the convex hull of the union of all ``n * E``
    primitive wrenches, and

    .. math:: \epsilon = \min_{\|u\|=1} \max_{ij} u \cdot w_{ij}

    when the origin lies strictly inside the GWS (force closure): the radius of the largest ball
    about the origin inside the GWS = the distance from the origin to the nearest facet hyperplane.
    Otherwise ``epsilon = 0``. It is dimensionless (wrench per unit total normal force).

Implementations
    * :func:`epsilon_qhull`: exact reference on the host (Qhull via ``scipy.spatial.ConvexHull``).
    * :func:`epsilon_jax`: one grasp in pure JAX, jittable and vmappable. It evaluates the support
      function ``h(u) = max_ij u . w_ij`` on a fixed quasi-random set of unit directions in R^6
      (:func:`make_directions`, 2048 by default) and refines the best 32 of them with an exact
      vertex walk on the polar polytope ``P = {v : w_ij . v <= 1}``. Vertices of ``P`` are
      ``u_F / b_F`` for the GWS facets ``u_F . x <= b_F``; the walk pivots like the simplex method
      from vertex to vertex while ``|v|`` grows, i.e. while the facet distance ``b_F = 1 / |v|``
      shrinks. Each candidate direction ``u`` gives an upper bound ``h(u) >= epsilon``; a ray of
      ``P`` (a direction ``g`` with ``w_ij . g <= 0`` for all ij) or a sampled ``h(u) <= 0`` proves
      that the origin is not strictly inside, and the result is then exactly 0.

    Measured agreement (float64, defaults, random contacts on random spheres and ellipsoids, the
    generator of ``benchmarks/grasps.py``): on 17,600 grasps (10,000 with mu = 0.6, E = 8 and
    3 or 4 contacts, 2,000 with 5 contacts, 5,600 with mu in {0.2, 1.0} or E in {4, 16}) every value
    equals Qhull's to 1e-9 (max abs error 6e-16), with no false or missed force closure. The
    method is not exact in principle: a walk can stop at a facet that is only locally nearest,
    and then epsilon is overestimated. In development runs with 1024 directions (32 starts) about
    1 grasp in 1,000 to 10,000 was off, by up to 6 % relative; the tests therefore assert
    ``0 <= jax - qhull <= EPSILON_JAX_ABS_TOL + EPSILON_JAX_REL_TOL * qhull`` and that at least 98 %
    of the values are exact to 1e-9. In float32 (4,000 grasps) the error is at most 3e-7, except
    that an epsilon below ``64 * 2^-23 * max|w|`` (about 1e-5) is reported as 0.
"""

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from gpis_jax.errors import ConfigError, PointCloudError
from gpis_jax.precision import matmul as _mm
from gpis_jax.safe_math import safe_norm, safe_normalize

from .config import QualityConfig
from .program_cache import cached_jit

DEFAULT_MU = QualityConfig.friction
"""The paper's coefficient of friction (Sec. IV-C, Table III): ``[quality] friction``'s default."""

DEFAULT_NUM_EDGES = QualityConfig.num_edges
"""Edges of each linearised friction cone: ``[quality] num_edges``'s default."""

DEFAULT_NUM_DIRECTIONS = 2048
"""Quasi-random unit directions on S^5 used by :func:`epsilon_jax` when none are given."""

DEFAULT_NUM_STARTS = 32
"""Best sampled directions refined by the polar vertex walk in :func:`epsilon_jax`."""

DEFAULT_NUM_PIVOTS = 8
"""Vertex-to-vertex pivots per start in :func:`epsilon_jax` (after the 5 steps reaching a vertex)."""

EPSILON_JAX_ABS_TOL = 1e-9
EPSILON_JAX_REL_TOL = 0.05
"""Agreement of :func:`epsilon_jax` with :func:`epsilon_qhull` asserted by the tests:
``0 <= jax - qhull <= EPSILON_JAX_ABS_TOL + EPSILON_JAX_REL_TOL * qhull`` (float64, defaults)."""

_WRENCH_DIM = 6
_SELECTION_BLOCK = 8  # walk starts: best sampled direction of each block of 8, then the best blocks
_QHULL_RELATIVE_TOL = 1e-12  # epsilon <= this * max|w| is reported as 0 (origin on the boundary)


# --------------------------------------------------------------------------------------------------
# Cones and primitive wrenches (generic over numpy / jax.numpy so the Qhull reference stays float64)
# --------------------------------------------------------------------------------------------------


def _tangent_basis(xp, unit_normal):
    # Duff et al., "Building an orthonormal basis, revisited" (JCGT 2017): branch-free apart from
    # the sign of n_z; 1 / (s + n_z) has |s + n_z| >= 1 for unit n and = 1 for n = 0.
    x, y, z = unit_normal[..., 0], unit_normal[..., 1], unit_normal[..., 2]
    s = xp.where(z >= 0, xp.ones_like(z), -xp.ones_like(z))
    a = -1.0 / (s + z)
    b = x * y * a
    t1 = xp.stack([1.0 + s * x * x * a, s * b, -s * x], axis=-1)
    t2 = xp.stack([b, s + y * y * a, -y], axis=-1)
    return t1, t2


def tangent_basis(normal):
    """Orthonormal tangent vectors ``(t1, t2)``, each (..., 3), completing a unit ``normal`` (..., 3).

    ``(t1, t2, n)`` is a right-handed orthonormal frame for every unit ``n`` (Duff et al. 2017). The
    only branch is on the sign of ``n_z``, so values and derivatives are finite everywhere; the
    basis jumps across ``n_z = 0`` (no continuous tangent field exists on the sphere), which only
    rotates the cone edges. For ``n = 0`` it returns ``(e_x, e_y)``.
    """
    return _tangent_basis(jnp, jnp.asarray(normal))


def _cone_edges(xp, inward_normals, mu, num_edges):
    unit = safe_normalize(inward_normals, xp=xp)
    nonzero = safe_norm(inward_normals, xp=xp) > 0
    t1, t2 = _tangent_basis(xp, unit)
    theta = 2.0 * np.pi * np.arange(num_edges) / num_edges
    cos = xp.asarray(np.cos(theta)[:, None], dtype=unit.dtype)  # keep float32 inputs in float32
    sin = xp.asarray(np.sin(theta)[:, None], dtype=unit.dtype)
    edges = unit[:, None, :] + mu * (cos * t1[:, None, :] + sin * t2[:, None, :])
    return xp.where(nonzero[:, None, None], edges, xp.zeros_like(edges))


def friction_cone_edges(inward_normals, mu=DEFAULT_MU, num_edges=DEFAULT_NUM_EDGES):
    """Edge forces ``n_i + mu (cos th_j t1_i + sin th_j t2_i)`` of the linearised cones, (n, E, 3).

    ``inward_normals``: (n, 3), normalised here; a zero normal gives zero edges. Each edge has unit
    normal component and tangential length ``mu``.
    """
    return _cone_edges(jnp, jnp.asarray(inward_normals), mu, num_edges)


def _primitive_wrenches(xp, contact_points, inward_normals, centre, torque_scale, mu, num_edges):
    forces = _cone_edges(xp, inward_normals, mu, num_edges)  # (n, E, 3)
    arms = (contact_points - centre)[:, None, :] / torque_scale  # (n, 1, 3)
    arms = xp.broadcast_to(arms, forces.shape)
    torques = xp.cross(arms, forces)
    wrenches = xp.concatenate([forces, torques], axis=-1)
    return wrenches.reshape(-1, _WRENCH_DIM)


def primitive_wrenches(
    contact_points, inward_normals, centre, torque_scale, mu=DEFAULT_MU, num_edges=DEFAULT_NUM_EDGES
):
    """Primitive wrenches ``[f_ij, (p_i - c) x f_ij / L]`` of one grasp, (n * num_edges, 6).

    Args:
      contact_points: (n, 3) contact points on the object, metres, world frame.
      inward_normals: (n, 3) inward surface normals (finger push directions); normalised here.
      centre: (3,) torque reference point ``c`` (the object's point-cloud centre), metres.
      torque_scale: characteristic length ``L`` in metres (the project uses the object's radius).
      mu: Coulomb friction coefficient (>= 0).
      num_edges: edges ``E`` per linearised cone (static).

    Rows are contact-major: row ``i * E + j`` is edge ``j`` of contact ``i``. Pure ``jax.numpy``;
    accepts numpy arrays (computed in JAX's default float dtype).
    """
    return _primitive_wrenches(
        jnp,
        jnp.asarray(contact_points),
        jnp.asarray(inward_normals),
        jnp.asarray(centre),
        torque_scale,
        mu,
        num_edges,
    )


# --------------------------------------------------------------------------------------------------
# Host-side validation
# --------------------------------------------------------------------------------------------------


def _check_shapes(contact_points, inward_normals, centre):
    points_shape = np.shape(contact_points)
    normals_shape = np.shape(inward_normals)
    if len(points_shape) != 2 or points_shape[-1] != 3 or points_shape[0] < 1:
        raise PointCloudError(
            f"contact_points must have shape (n, 3) with n >= 1 for one grasp, got {points_shape}"
            " (vmap epsilon_jax over a batch of grasps)"
        )
    if normals_shape != points_shape:
        raise PointCloudError(
            f"inward_normals must have the shape of contact_points {points_shape}, got {normals_shape}"
        )
    if np.shape(centre) != (3,):
        raise PointCloudError(f"centre must have shape (3,), got {np.shape(centre)}")


def _concrete_value(x):
    """``x`` as a numpy array, or None when it is a traced value (checked by the caller of jit)."""
    try:
        return np.asarray(x, dtype=np.float64)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def _check_parameters(torque_scale, mu, num_edges):
    if not isinstance(num_edges, (int, np.integer)) or isinstance(num_edges, bool) or num_edges < 3:
        raise ConfigError(f"num_edges must be an integer >= 3 (edges per friction cone), got {num_edges!r}")
    mu_value = _concrete_value(mu)
    if mu_value is not None:
        if mu_value.shape != () or not np.isfinite(mu_value) or mu_value < 0:
            raise ConfigError(f"mu must be a finite scalar >= 0 (Coulomb friction coefficient), got {mu!r}")
    scale_value = _concrete_value(torque_scale)
    if scale_value is not None:
        if scale_value.shape != () or not np.isfinite(scale_value) or scale_value <= 0:
            raise ConfigError(
                "torque_scale must be a finite length > 0 in metres (the object's radius), "
                f"got {torque_scale!r}"
            )


# --------------------------------------------------------------------------------------------------
# Exact reference: Qhull
# --------------------------------------------------------------------------------------------------


def epsilon_qhull(
    contact_points, inward_normals, centre, torque_scale, mu=DEFAULT_MU, num_edges=DEFAULT_NUM_EDGES
):
    """Exact Ferrari-Canny epsilon of one grasp with Qhull (host, float64). Returns a Python float.

    The convex hull of the ``n * num_edges`` primitive wrenches (:func:`primitive_wrenches`, same
    arguments) is built with ``scipy.spatial.ConvexHull``; epsilon is the distance from the origin to
    the nearest facet hyperplane if the origin is strictly inside the hull (every facet offset below
    ``-1e-12 * max|w|``), else 0.

    Never raises on degenerate grasps: a hull that is not full-dimensional (fewer than 3 distinct
    contacts, coincident contacts, two antipodal contacts, all-zero normals) or a ``QhullError``
    gives 0.0. Non-finite contact points, normals or centre also give 0.0 (a grasp that cannot be
    evaluated has no certified force closure). Raises :class:`PointCloudError` on bad shapes and
    :class:`ConfigError` on a bad ``mu``, ``num_edges`` or ``torque_scale``.
    """
    from scipy.spatial import ConvexHull, QhullError

    _check_shapes(contact_points, inward_normals, centre)
    _check_parameters(torque_scale, mu, num_edges)
    points = np.asarray(contact_points, dtype=np.float64)
    normals = np.asarray(inward_normals, dtype=np.float64)
    centre = np.asarray(centre, dtype=np.float64)
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals)) and np.all(np.isfinite(centre))):
        return 0.0
    wrenches = _primitive_wrenches(np, points, normals, centre, float(torque_scale), float(mu), num_edges)
    scale = float(np.max(np.linalg.norm(wrenches, axis=-1))) if len(wrenches) else 0.0
    if len(wrenches) <= _WRENCH_DIM or scale == 0.0:
        return 0.0
    spread = wrenches - wrenches.mean(axis=0)
    singular_values = np.linalg.svd(spread, compute_uv=False)
    if singular_values[_WRENCH_DIM - 1] <= 1e-10 * scale:
        return 0.0
    try:
        hull = ConvexHull(wrenches)
    except (QhullError, ValueError):
        return 0.0
    offsets = hull.equations[:, -1]  # facet: normal . x + offset <= 0 inside, |normal| = 1
    distance = float(np.min(-offsets))
    return distance if distance > _QHULL_RELATIVE_TOL * scale else 0.0


# --------------------------------------------------------------------------------------------------
# JAX: sampled support function + polar vertex walk
# --------------------------------------------------------------------------------------------------


def make_directions(count=DEFAULT_NUM_DIRECTIONS, seed=0):
    """``count`` well-spread unit directions in R^6, (count, 6) float64 numpy, deterministic in ``seed``.

    A scrambled Halton sequence in [0, 1)^6 mapped through the normal quantile function and
    normalised (quasi-random points on S^5). Compute once and pass to :func:`epsilon_jax`.
    """
    from scipy.stats import norm, qmc

    if not isinstance(count, (int, np.integer)) or count < 1:
        raise ConfigError(f"count must be a positive integer number of directions, got {count!r}")
    sample = qmc.Halton(d=_WRENCH_DIM, scramble=True, seed=seed).random(int(count))
    gaussian = norm.ppf(np.clip(sample, 1e-12, 1.0 - 1e-12))
    return gaussian / np.linalg.norm(gaussian, axis=-1, keepdims=True)


@lru_cache(maxsize=4)
def _default_directions(count):
    return make_directions(count, seed=0)


def _row_norms(x):
    return jnp.sqrt(jnp.sum(x * x, axis=-1))


def _best_directions(values, count):
    """Indices of ``count`` small entries of ``values`` (D,): the smallest of each block of
    ``_SELECTION_BLOCK`` consecutive entries, then the ``count`` smallest of those (XLA's CPU
    ``top_k`` sorts, and sorting D/8 block minima is 8x cheaper than sorting all D)."""
    size = values.shape[0]
    blocks = -(-size // _SELECTION_BLOCK)
    padded = jnp.concatenate([values, jnp.full(blocks * _SELECTION_BLOCK - size, jnp.inf, values.dtype)])
    padded = padded.reshape(blocks, _SELECTION_BLOCK)
    block_best = jnp.argmin(padded, axis=1) + _SELECTION_BLOCK * jnp.arange(blocks)
    _, chosen = jax.lax.top_k(-jnp.min(padded, axis=1), count)
    return block_best[chosen]


def _support_tolerance(wrenches):
    """Support values at or below this count as "not positive": ``max(1e-12, 64 ulp) * max|w|``."""
    scale = jnp.max(_row_norms(wrenches))
    relative = max(_QHULL_RELATIVE_TOL, 64 * float(jnp.finfo(wrenches.dtype).eps))
    return relative * jnp.where(scale > 0, scale, 1.0)


def _polar_walk(wrenches, start, num_pivots):
    """Vertex walk on the polar polytope ``P = {v : W v <= 1}`` from the unit direction ``start``.

    ``wrenches`` W: (m, 6), stop-gradient. The walk starts at the boundary point
    ``v = start / h(start)``, where the row ``k0`` attaining ``h`` is tight, completed to a basis by 5
    *virtual* rows ``c_j = v / |v|^2 + beta q_j`` (``q_j`` orthonormal, orthogonal to ``v``; all
    tight at ``v``). Each step is a simplex pivot on the tableau ``T = W A^-1`` (``A``: the 6 basis rows):
    it leaves one basis row along the edge ``e_j = -A^-1[:, j]`` until a row of W blocks, and that
    row enters. While virtual rows remain, one of them leaves (in the direction in which ``|v|``
    grows), so after 5 steps ``v`` is a vertex of ``P``; afterwards the edge whose far end has the
    largest norm is followed while that norm grows. An edge with no blocking row is a ray of ``P``,
    a direction ``g`` with ``W g <= 0``: a certificate that the origin is not strictly inside the GWS.

    Returns ``(direction, indices, at_vertex, certificate, has_certificate)``: the unit direction
    ``v / |v|`` of the last point, its 6 basis rows (int32) and whether they are all rows of W (a
    vertex), and a unit ray direction with whether one was found. The caller evaluates the support
    function at the directions exactly, so tableau round-off can only cost optimality.
    """
    dtype = wrenches.dtype
    m = wrenches.shape[0]
    machine_eps = float(jnp.finfo(dtype).eps)
    inverse_tol = 1e-6 if machine_eps < 1e-10 else 1e-2  # max |A A^-1 - I| accepted
    tol = _support_tolerance(wrenches)
    big = jnp.asarray(jnp.finfo(dtype).max / 16, dtype)
    eye = jnp.eye(_WRENCH_DIM, dtype=dtype)

    support = _mm(wrenches, start)
    h0 = jnp.max(support)
    started = h0 > tol
    v = start / jnp.where(started, h0, 1.0)
    first = jnp.argmax(support).astype(jnp.int32)

    # Virtual rows c_j = v / |v|^2 + beta q_j with q_j the columns 2..6 of the Householder
    # reflection taking e_1 to start. In the frame (start, q), A = [[a, w_perp], [a 1, beta I]]
    # with det = a beta^4 (beta - sum w_perp), so beta > sqrt(5) |w_perp| keeps A nonsingular.
    w0 = wrenches[first]
    flip = jnp.where(start[0] > 0, -1.0, 1.0)  # reflect e_1 to -start when that is better conditioned
    reflector = eye[0] - flip * start
    reflector = reflector / _row_norms(reflector)  # |e_1 - flip start| >= sqrt(2)
    householder = eye - 2.0 * reflector[:, None] * reflector[None, :]  # column 0 = flip * start
    w_perp = w0 - jnp.sum(w0 * start) * start
    beta = 3.0 * _row_norms(w_perp) + 1.0
    virtual_rows = (v / jnp.sum(v * v))[None, :] + beta * householder[:, 1:].T  # (5, 6), c_j . v = 1
    basis_rows = jnp.concatenate([w0[None, :], virtual_rows], axis=0)
    inverse = jnp.linalg.inv(basis_rows)
    valid = (
        started
        & jnp.all(jnp.isfinite(inverse))
        & (jnp.max(jnp.abs(_mm(basis_rows, jnp.where(jnp.isfinite(inverse), inverse, 0.0)) - eye)) < inverse_tol)
    )
    inverse = jnp.where(valid, inverse, 0.0)
    tableau = _mm(wrenches, inverse)  # (m, 6); column j = -W e_j for the edge e_j = -inverse[:, j]
    slack = jnp.maximum(1.0 - _mm(wrenches, v), 0.0)
    indices = jnp.full(_WRENCH_DIM, m, jnp.int32).at[0].set(first)  # m marks a virtual row

    def pivot(_, state):
        v, inverse, tableau, slack, indices, certificate, found, moving = state
        virtual = indices == m
        in_phase1 = jnp.any(virtual)
        in_set = jnp.any(jnp.arange(m, dtype=jnp.int32)[:, None] == indices[None, :], axis=1)
        # A virtual row may be left in either direction: take the one in which |v| grows.
        signs = jnp.where(virtual & (_mm(v, inverse) > 0), 1.0, -1.0)
        edges = inverse * signs[None, :]
        edge_norms = _row_norms(edges.T)  # (6,)
        s = tableau * signs[None, :]  # (m, 6): W e_j
        blocking = (~in_set)[:, None] & (s > tol * edge_norms[None, :])
        ratio = jnp.where(blocking, slack[:, None] / jnp.where(blocking, s, 1.0), big)
        entering = jnp.argmin(ratio, axis=0).astype(jnp.int32)  # (6,)
        step = jnp.min(ratio, axis=0)
        eligible = jnp.where(in_phase1, virtual, True) & (edge_norms > 0)
        open_edge = (step >= big) & eligible  # no blocking row
        ray = moving & jnp.any(open_edge) & ~found
        ray_edge = jnp.argmax(open_edge)
        certificate = jnp.where(ray, edges[:, ray_edge] / jnp.where(ray, edge_norms[ray_edge], 1.0), certificate)
        found = found | ray
        neighbours = v[:, None] + jnp.where(open_edge, 0.0, step)[None, :] * edges  # (6, 6): columns
        neighbour_norms = jnp.where(eligible & ~open_edge, _row_norms(neighbours.T), -1.0)
        leaving = jnp.argmax(neighbour_norms)
        k = entering[leaving]
        grows = neighbour_norms[leaving] > _row_norms(v) * (1.0 + 1e3 * machine_eps)
        improve = moving & ~found & (neighbour_norms[leaving] >= 0) & (in_phase1 | grows)
        # Simplex pivot on element (k, leaving): A' = A with row `leaving` replaced by w_k, so
        # A'^-1 = A^-1 - A^-1[:, leaving] (T[k] - e_leaving) / T[k, leaving] and T' = W A'^-1.
        pivot_row = tableau[k] - eye[leaving]
        update = jnp.where(improve, 1.0, 0.0) / jnp.where(improve, tableau[k, leaving], 1.0)
        inverse = inverse - update * inverse[:, leaving][:, None] * pivot_row[None, :]
        tableau = tableau - update * tableau[:, leaving][:, None] * pivot_row[None, :]
        slack = jnp.where(improve, jnp.maximum(slack - step[leaving] * s[:, leaving], 0.0), slack)
        v = jnp.where(improve, neighbours[:, leaving], v)
        indices = jnp.where(improve, indices.at[leaving].set(k), indices)
        return v, inverse, tableau, slack, indices, certificate, found, improve

    certificate = jnp.zeros(_WRENCH_DIM, dtype)
    state = (v, inverse, tableau, slack, indices, certificate, ~started, valid)
    v, _, _, _, indices, certificate, found, _ = jax.lax.fori_loop(0, _WRENCH_DIM - 1 + num_pivots, pivot, state)
    found = found & started
    at_vertex = valid & ~found & jnp.all(indices < m)
    v_norm = _row_norms(v)
    direction = jnp.where(v_norm > 0, v / jnp.where(v_norm > 0, v_norm, 1.0), start)
    return direction, jnp.minimum(indices, m - 1), at_vertex, certificate, found


def epsilon_jax(
    contact_points,
    inward_normals,
    centre,
    torque_scale,
    mu=DEFAULT_MU,
    num_edges=DEFAULT_NUM_EDGES,
    directions=None,
    num_starts=DEFAULT_NUM_STARTS,
    num_pivots=DEFAULT_NUM_PIVOTS,
):
    """Ferrari-Canny epsilon of ONE grasp in pure JAX (jittable, vmappable). Returns a scalar.

    Same arguments and conventions as :func:`epsilon_qhull`; additionally

    Args:
      directions: (D, 6) unit directions in wrench space (:func:`make_directions`); default
        ``make_directions(DEFAULT_NUM_DIRECTIONS, seed=0)``, built once on the host.
      num_starts: how many of the best sampled directions are refined by the polar vertex walk
        (static; the best of each block of 8 directions competes, so at most ceil(D / 8)).
      num_pivots: vertex pivots per start (static).

    Algorithm: ``h(u) = max_ij u . w_ij`` on all directions; ``num_starts`` of the smallest are
    refined by an exact vertex walk on the polar polytope (module docstring). The result is the
    minimum of ``h`` over all candidate unit directions (sampled, walk vertices, rays), reported as
    exactly 0 when it is at most ``1e-12 * max|w|`` (float64; ``64 * 2^-23 * max|w|`` in float32),
    i.e. when some direction certifies that the origin is not strictly inside the GWS. Each
    candidate is a true upper bound, so errors can only overestimate epsilon (when no walk reaches
    the nearest facet); agreement with Qhull: ``EPSILON_JAX_ABS_TOL``, ``EPSILON_JAX_REL_TOL``.
    Non-finite inputs give 0, and degenerate grasps (1-2 contacts, coincident contacts, zero
    normals) give 0 without NaN. Cost: ``D * m`` support evaluations plus ``num_starts * (5 +
    num_pivots)`` pivots of ``O(m * 6)`` each, ``m = n * num_edges``.

    Gradients: where the nearest facet is unique and found by a walk, the value is computed as
    that facet's distance ``1 / |A^-1 1|`` (A: its 6 primitive wrenches), so ``jax.grad`` gives the
    derivative of epsilon (checked against finite differences of Qhull); the walk itself carries no
    gradient, and without force closure the gradient is 0.
    """
    _check_shapes(contact_points, inward_normals, centre)
    _check_parameters(torque_scale, mu, num_edges)
    if directions is None:
        directions = _default_directions(DEFAULT_NUM_DIRECTIONS)
    if np.ndim(directions) != 2 or np.shape(directions)[-1] != _WRENCH_DIM:
        raise ConfigError(f"directions must have shape (D, 6), got {np.shape(directions)}")

    points = jnp.asarray(contact_points)
    normals = jnp.asarray(inward_normals)
    centre = jnp.asarray(centre)
    dtype = jnp.result_type(points.dtype, normals.dtype, centre.dtype, jnp.float32)
    points, normals, centre = points.astype(dtype), normals.astype(dtype), centre.astype(dtype)
    torque_scale = jnp.asarray(torque_scale, dtype)
    finite = (
        jnp.all(jnp.isfinite(points))
        & jnp.all(jnp.isfinite(normals))
        & jnp.all(jnp.isfinite(centre))
        & jnp.isfinite(torque_scale)
        & (torque_scale > 0)
    )
    points = jnp.where(finite, points, 0.0)
    normals = jnp.where(finite, normals, 0.0)
    centre = jnp.where(finite, centre, 0.0)
    torque_scale = jnp.where(finite, torque_scale, 1.0)

    wrenches = _primitive_wrenches(jnp, points, normals, centre, torque_scale, mu, num_edges)
    directions = jnp.asarray(directions, dtype)
    # h(u) for all directions, one wrench at a time: (D,) memory instead of (D, m) per grasp.
    sampled = jax.lax.fori_loop(
        1, wrenches.shape[0], lambda i, h: jnp.maximum(h, _mm(directions, wrenches[i])), _mm(directions, wrenches[0])
    )

    frozen = jax.lax.stop_gradient(wrenches)
    starts = min(int(num_starts), -(-directions.shape[0] // _SELECTION_BLOCK))
    best = _best_directions(jax.lax.stop_gradient(sampled), starts)
    walk = jax.vmap(lambda d: _polar_walk(frozen, d, int(num_pivots)))
    vertex_dirs, vertex_rows, at_vertex, certificates, certified = walk(directions[best])
    vertex_values = jnp.max(_mm(jax.lax.stop_gradient(vertex_dirs), wrenches.T), axis=-1)  # (starts,)
    certificate_values = jnp.max(_mm(certificates, frozen.T), axis=-1)
    certificate_values = jnp.where(certified, certificate_values, jnp.inf)

    # Facet distance b = 1 / |A^-1 1| of the best vertex (A: its 6 wrenches): same value as the
    # support there, but its gradient is the right one, sum_k lambda_k u . dw_k with lambda the
    # barycentric coordinates of the foot point b u in the facet (a max over the 6 tied
    # wrenches would pick one of them).
    best_vertex = jnp.argmin(vertex_values)
    facet = wrenches[vertex_rows[best_vertex]]
    use_facet = at_vertex[best_vertex]
    facet = jnp.where(use_facet, facet, jnp.eye(_WRENCH_DIM, dtype=dtype))
    foot = jnp.linalg.solve(facet, jnp.ones(_WRENCH_DIM, dtype))
    facet_distance = 1.0 / jnp.sqrt(jnp.sum(foot * foot))
    # Forward: the exactly evaluated support value; backward: the facet distance's derivative.
    facet_value = facet_distance + jax.lax.stop_gradient(vertex_values[best_vertex] - facet_distance)
    vertex_best = jnp.where(use_facet, facet_value, vertex_values[best_vertex])

    epsilon = jnp.minimum(jnp.min(sampled), jnp.minimum(vertex_best, jnp.min(certificate_values)))
    closure = finite & (epsilon > _support_tolerance(frozen))
    return jnp.where(closure, epsilon, 0.0)


_epsilon_batch = cached_jit(
    "epsilon",
    jax.vmap(lambda p, n, c, s, d, mu, edges: epsilon_jax(p, n, c, s, mu=mu, num_edges=edges, directions=d),
             in_axes=(0, 0, None, None, None, None, None)),
    static_argnums=(6,),
)


def epsilon_batch(contact_points, inward_normals, centre, torque_scale, config: QualityConfig = QualityConfig()):
    """Ferrari-Canny epsilon (B,) of a batch of grasps: contact_points, inward_normals (B, n, 3),
    centre (3,), torque_scale () in metres; ``[quality]`` friction and edges from ``config``.

    One module-level jitted function, in the dtype of ``contact_points``: compiled once per shape and
    number of cone edges (static: it sets the wrench count); the friction coefficient is traced, so
    another ``friction`` does not recompile.
    """
    _check_parameters(torque_scale, config.friction, config.num_edges)
    points = jnp.asarray(contact_points)
    dtype = points.dtype
    directions = jnp.asarray(_default_directions(DEFAULT_NUM_DIRECTIONS), dtype)
    return _epsilon_batch(points, jnp.asarray(inward_normals, dtype), jnp.asarray(centre, dtype),
                          jnp.asarray(torque_scale, dtype), directions, jnp.asarray(config.friction, dtype),
                          int(config.num_edges))
