"""A paper-faithful NumPy (float64) implementation of ONE plan: the JAX planner's oracle and race partner.

Independent of the product code: no JAX, and nothing of ``gpis_jax``, ``hands`` or ``planners`` is
imported here; the formulas are written again from the paper (Sec. III). It plans for ONE initial
palm pose with the paper's method (``planners.config.paper_method``, ``configs/paper.toml``: every
beyond-the-paper term off) and makes the same choices as the JAX planner (``planners.planner.plan_step``)
where the paper leaves them open (the Newton form of Eq. 36, the damping and its floor, the step
clips, the ray-rule start, the termination test), so that the two trajectories agree to float rounding:

- GPIS (Eq. 5, 41-48): ``E(y) = K_* w`` with the thin-plate block kernel with derivative observations,
  ``w = [K + sigma^2 I]^-1 Y`` read from the fitted model; ``dE/dx`` from the analytic x-derivatives
  of the blocks (Eq. 28-32, with ``D = 0`` at ``r = 0``); world-unit derivatives ``dl/dp`` (Eq. 37) and
  the derivative of the UNIT normal ``dn/dp = (I - n n^T) / |g| dg/dx / p_max`` (Eq. 35).
- Hand kinematics (Eq. 49-50): MuJoCo's C API on the hand's host ``MjModel`` (``mj_kinematics``,
  ``mj_comPos``, ``mj_jacSite``) in the palm frame, then the palm pose: ``J_k`` rows per finger
  ``[[I, -[p_i]_x, R J_p], [0, I, R J_r]]``.
- IK (Eq. 16-23): ``dO_i = [p*_i - p_i, 1 - n_i . n*_i]``, ``n* = -n_att``, ``J = J_task J_k``;
  joints within ``joint_limit_margin`` of a limit lose their column (Sec. III-C3, the "paper" rule);
  ``J^+ = J^T (J J^T + (lambda + 10 eps tr(J J^T)) I)^-1`` by Cholesky;
  ``U = alpha J^+ dO + beta (U* - J^+ J U*)``, ``U* = [c - mean(p_i), 0, q* - q]``; the palm step,
  palm turn and joint steps clipped to their maxima.
- Attractors (Eq. 34, 36, Newton form): ``v = P k_tan (dn/dp)^+ (-n_fin - n_att) - k_nml l / (n^T dl/dp) n``
  with ``P = I - n n^T`` and the damped 3x3 pseudo-inverse; clipped to ``max_attractor_step``.
  Start (Fig. 4): the first outside-to-inside zero crossing on the ray from the fingertip to the
  GPIS interior point (``ray_samples`` samples, ``bisection_steps`` bisections), else the training
  surface sample nearest to the ray.
- Palm on SE(3): ``p += v``, ``R = expm([w]_x) R`` (Rodrigues, Taylor below 1e-4 rad), then
  Gram-Schmidt; ``q = clip(q + dq, q_lower, q_upper)``.
- Termination as ``plan_step``: converged (every finger within ``position_tol``, ``normal_tol_deg``
  and ``surface_tol``: the state freezes), stalled (net motion below ``stall_distance`` over a window
  of ``stall_steps``), ``max_steps``; a non-finite step is discarded (numerical failure).

Inputs are plain arrays: :func:`reference_problem` reads the fitted GPIS's arrays (``train_x``,
``weights``, ``centre``, ``scale``, ``interior``, the kernel's ``psi``) and the hand's host MjModel,
joint order, limits, q* and tip normal axes into numpy; the config is read by attribute.

    traj = reference_plan(reference_problem(hand, gpis, surface_points), palm_pos, palm_rot, config, 100)
    time_reference(problem, palm_pos, palm_rot, config, steps=100)  # -> us per pose-step

Product code never imports this module (``tests/test_imports.py``).
"""

from __future__ import annotations

import math
import statistics
import time
from typing import NamedTuple

import mujoco
import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

RUNNING, CONVERGED, STALLED, MAX_STEPS, NUMERICAL = 0, 1, 2, 3, 4  # as planners.planner
EPS = np.finfo(np.float64).eps
GRADIENT_FLOOR = 1e-6  # per metre: |dl/dp| floor of the first-order distance (as gpis_jax.gpis)


def _norm(v, axis=-1):
    """Euclidean norm along ``axis`` (cheaper than ``np.linalg.norm`` on these small arrays)."""
    return np.sqrt(np.sum(v * v, axis=axis))


def _cross(a, b):
    """``a x b`` along the last axis (..., 3) (cheaper than ``np.cross`` on these small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _clip(x, lower, upper):
    return np.minimum(np.maximum(x, lower), upper)


# ----------------------------------------------------------------------------------- inputs


class ReferenceGPIS(NamedTuple):
    """The fitted GPIS as float64 numpy: train_x (N, 3) normalised inputs; w_value (N,) and
    w_normal (N, 3): the weights ``[K + sigma^2 I]^-1 Y`` of each sample's ``l`` and ``n``
    observations; centre (3,) m; scale: p_max (m); psi: the thin-plate kernel's (normalised units);
    interior (3,) m: the interior training sample (the ray's end)."""

    train_x: np.ndarray
    w_value: np.ndarray
    w_normal: np.ndarray
    centre: np.ndarray
    scale: float
    psi: float
    interior: np.ndarray


class ReferenceHand(NamedTuple):
    """The hand for MuJoCo C: model (host ``MjModel``), data (its ``MjData``, overwritten each call),
    qpos_adr (dof,) and dof_adr (dof,) of each hand joint (hand-q order), sites (n,) tip site ids,
    tip_normal_axes (n, 3) in the site frames, q_lower/q_upper/q_star (dof,) rad, finger_mask
    (n, dof) True where joint k belongs to finger i (the block structure of Eq. 49), approach_axis
    and up_axis (3,) unit palm-frame axes (the start pose, :func:`grid_start`); jac_buffers: the
    (n, 3, nv) position and rotation Jacobian buffers ``mj_jacSite`` writes into."""

    model: mujoco.MjModel
    data: mujoco.MjData
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    sites: list
    tip_normal_axes: np.ndarray
    q_lower: np.ndarray
    q_upper: np.ndarray
    q_star: np.ndarray
    finger_mask: np.ndarray
    approach_axis: np.ndarray
    up_axis: np.ndarray
    jac_buffers: tuple


class ReferenceProblem(NamedTuple):
    """What one plan is about: gpis (:class:`ReferenceGPIS`), hand (:class:`ReferenceHand`),
    surface_points (m, 3) the GPIS's training surface samples in metres (the attractor fallback)."""

    gpis: ReferenceGPIS
    hand: ReferenceHand
    surface_points: np.ndarray


def reference_gpis(gpis) -> ReferenceGPIS:
    """Read a fitted thin-plate ``gpis_jax.gpis.GPIS``'s arrays into numpy float64."""
    if not hasattr(gpis.kernel, "psi"):
        raise ValueError(f"the NumPy reference implements the paper's thin-plate kernel (Eq. 41) only; "
                         f"this GPIS has {type(gpis.kernel).__name__}")
    train_x = np.asarray(gpis.train_x, np.float64)
    weights = np.asarray(gpis.weights, np.float64).reshape(len(train_x), 4)  # sample-major [l, n] blocks
    return ReferenceGPIS(train_x=train_x, w_value=weights[:, 0].copy(), w_normal=weights[:, 1:].copy(),
                         centre=np.asarray(gpis.centre, np.float64), scale=float(gpis.scale),
                         psi=float(gpis.kernel.psi), interior=np.asarray(gpis.interior, np.float64))


def reference_hand(hand) -> ReferenceHand:
    """Read a ``hands.kinematics.Hand`` into MuJoCo C terms (limits from the MjModel, float64)."""
    model = hand.mj_model
    joints = np.asarray(hand.joint_ids)
    mask = np.zeros((len(hand.finger_dof), len(joints)), bool)
    for i, (start, count) in enumerate(zip(np.cumsum((0,) + tuple(hand.finger_dof))[:-1], hand.finger_dof)):
        mask[i, start:start + count] = True
    return ReferenceHand(
        model=model, data=mujoco.MjData(model), qpos_adr=model.jnt_qposadr[joints].copy(),
        dof_adr=model.jnt_dofadr[joints].copy(), sites=[int(site) for site in hand.tip_site_ids],
        tip_normal_axes=np.asarray(hand.tip_normal_axes, np.float64),
        q_lower=model.jnt_range[joints, 0].astype(np.float64), q_upper=model.jnt_range[joints, 1].astype(np.float64),
        q_star=np.asarray(hand.q_star, np.float64), finger_mask=mask,
        approach_axis=np.asarray(hand.approach_axis, np.float64), up_axis=np.asarray(hand.up_axis, np.float64),
        jac_buffers=(np.zeros((mask.shape[0], 3, model.nv)), np.zeros((mask.shape[0], 3, model.nv))))


def reference_problem(hand, gpis, surface_points) -> ReferenceProblem:
    """A :class:`ReferenceProblem` from a loaded hand, a fitted GPIS and its surface samples (m, 3) m."""
    return ReferenceProblem(reference_gpis(gpis), reference_hand(hand), np.asarray(surface_points, np.float64))


PAPER_OFF = ("collision_gain", "self_collision_gain", "attractor_spacing", "opposition_gain", "give_up_steps")


def check_paper_config(config) -> None:
    """Refuse a planner config with a term the reference does not implement (host side)."""
    wrong = [f"{name} = {getattr(config, name)!r} (must be 0)" for name in PAPER_OFF if getattr(config, name) > 0]
    for name, value in (("attractor_init", "centre"), ("palm_target", "centre"), ("joint_limit_rule", "paper")):
        if getattr(config, name) != value:
            wrong.append(f"{name} = {getattr(config, name)!r} (must be {value!r})")
    if wrong:
        raise ValueError("the NumPy reference implements the paper's method only (planners.config.paper_method); "
                         "unsupported: " + ", ".join(wrong))


# ------------------------------------------------------------------------------------ GPIS


def _differences(gpis: ReferenceGPIS, x):
    """delta (P, N, 3) = x - x_b, r (P, N), D (P, N, 3) = delta / r (0 at r = 0) for points x (P, 3)."""
    delta = x[:, None, :] - gpis.train_x[None, :, :]
    r = np.sqrt(np.sum(delta * delta, axis=2))
    direction = delta / np.where(r > 0, r, 1.0)[..., None]
    return delta, r, direction


def _value(gpis: ReferenceGPIS, delta, r):
    """``l`` (P,): ``sum_b (2 r^3 - 3 psi r^2 + psi^3) w_b^l - 6 (r - psi) delta . w_b^n`` (Eq. 5, 41, 46)."""
    psi = gpis.psi
    value = (2.0 * r - 3.0 * psi) * r * r + psi**3
    return value @ gpis.w_value - 6.0 * np.sum((r - psi) * np.sum(delta * gpis.w_normal, axis=2), axis=1)


def gpis_value(gpis: ReferenceGPIS, points):
    """``l`` (P,) at world points (P, 3) m (the first row of Eq. 5)."""
    delta, r, _ = _differences(gpis, (points - gpis.centre) / gpis.scale)
    return _value(gpis, delta, r)


def gpis_mean_and_jacobian(gpis: ReferenceGPIS, x):
    """Eq. 5 and its x-derivative at normalised points x (P, 3): ``y (P, 4) = [l, n]``, ``dy/dx (P, 4, 3)``.

    Blocks (Eq. 41, 45-48): ``cov(n_a, l_b) = 6 delta (r - psi)``, ``cov(l_a, n_b) = -cov(n_a, l_b)^T``,
    ``cov(n_a, n_b) = 6 (psi - r) I - 6 delta delta^T / r``. Summed against the weights:

        n_i     = sum_b 6 (r - psi) w^l delta_i - 6 (delta . w^n) D_i - 6 (r - psi) w^n_i,   D = delta / r

    and, from the derivatives of the blocks (Eq. 28-32: ``d cov(l,l)/dx_k = 6 (r - psi) delta_k``,
    ``d cov(n_i,l)/dx_k = 6 delta_i D_k + 6 delta_ik (r - psi)``,
    ``d cov(n_i,n_j)/dx_k = 6 D_i D_j D_k - 6 (delta_ij D_k + delta_ik D_j + delta_jk D_i)``),
    ``dl/dx = n`` (the normal output is the gradient of the value output, Eq. 42-44) and

        dn_i/dx_k = sum_b 6 (w^l r + D . w^n) D_i D_k + 6 delta_ik ((r - psi) w^l - D . w^n)
                          - 6 w^n_i D_k - 6 D_i w^n_k,

    with ``D = 0`` at ``r = 0`` (the limit the gradient-safe kernel takes there).
    """
    delta, r, d = _differences(gpis, x)
    psi, w0, wn = gpis.psi, gpis.w_value, gpis.w_normal
    rp = r - psi  # (P, N)
    dw = np.sum(delta * wn, axis=2)  # delta . w^n
    big_dw = np.sum(d * wn, axis=2)  # D . w^n
    l = _value(gpis, delta, r)
    n = 6.0 * np.einsum("pb,pbi->pi", rp * w0 * r - dw, d) - 6.0 * (rp @ wn)
    cross = np.matmul(wn.T, d)  # (P, 3, 3): sum_b w^n_i D_k
    dn = (6.0 * np.matmul(np.swapaxes(d * (w0 * r + big_dw)[..., None], 1, 2), d)
          + 6.0 * np.sum(rp * w0 - big_dw, axis=1)[:, None, None] * np.eye(3)
          - 6.0 * (cross + np.swapaxes(cross, 1, 2)))
    return np.concatenate([l[:, None], n], axis=1), np.concatenate([n[:, None, :], dn], axis=1)


class Surface(NamedTuple):
    """GPIS at world points, world units (Eq. 35, 37): l (P,), normal (P, 3) unit outward,
    dl_dp (P, 3) per metre, dn_dp (P, 3, 3) derivative of the unit normal per metre."""

    l: np.ndarray
    normal: np.ndarray
    dl_dp: np.ndarray
    dn_dp: np.ndarray


def surface_derivatives(gpis: ReferenceGPIS, points) -> Surface:
    """:class:`Surface` at world points (P, 3) m."""
    y, dy_dx = gpis_mean_and_jacobian(gpis, (points - gpis.centre) / gpis.scale)
    gradient = y[:, 1:]
    norm = np.sqrt(np.sum(gradient * gradient, axis=1))
    normal = gradient / np.where(norm > 0, norm, 1.0)[:, None]
    length = np.maximum(norm, 1e-12)
    projector = (np.eye(3) - normal[:, :, None] * normal[:, None, :]) / length[:, None, None]
    dn_dx = projector @ dy_dx[:, 1:]  # Eq. 35: the derivative of the unit normal
    return Surface(l=y[:, 0], normal=normal, dl_dp=dy_dx[:, 0] / gpis.scale, dn_dp=dn_dx / gpis.scale)


# ---------------------------------------------------------------------------------- attractors


def init_attractors(problem: ReferenceProblem, tip_pos, config):
    """Initial attractors (n, 3) for fingertips (n, 3), Fig. 4: the first outside-to-inside crossing of
    ``l = 0`` on ``tip + t (interior - tip)``, t in [0, 1] (``ray_samples`` samples then
    ``bisection_steps`` bisections, the midpoint of the last bracket); else the surface sample nearest
    to the ray segment."""
    gpis = problem.gpis
    axis = gpis.interior[None, :] - tip_pos  # (n, 3)
    count = len(tip_pos)

    def l_at(t):  # t (n, k) -> l (n, k)
        points = tip_pos[:, None, :] + t[..., None] * axis[:, None, :]
        return gpis_value(gpis, points.reshape(-1, 3)).reshape(t.shape)

    ts = np.linspace(0.0, 1.0, config.ray_samples)
    values = l_at(np.broadcast_to(ts, (count, len(ts))))
    crossing = (values[:, :-1] > 0) & (values[:, 1:] <= 0)
    first = np.argmax(crossing, axis=1)
    lo, hi = ts[first], ts[first + 1]
    for _ in range(config.bisection_steps):
        mid = 0.5 * (lo + hi)
        outside = l_at(mid[:, None])[:, 0] > 0
        lo, hi = np.where(outside, mid, lo), np.where(outside, hi, mid)
    on_ray = tip_pos + (0.5 * (lo + hi))[:, None] * axis
    points = problem.surface_points
    along = np.clip(np.einsum("nmi,ni->nm", points[None] - tip_pos[:, None], axis)
                    / np.maximum(np.einsum("ni,ni->n", axis, axis), 1e-30)[:, None], 0.0, 1.0)
    distance = np.linalg.norm(points[None] - (tip_pos[:, None] + along[..., None] * axis[:, None]), axis=2)
    nearest = points[np.argmin(distance, axis=1)]
    return np.where(crossing.any(axis=1)[:, None], on_ray, nearest)


def damped_solve(matrix, damping, rhs):
    """``(J J^T + (damping + 10 eps tr(J J^T)) I)^-1 rhs`` by Cholesky (LAPACK potrf/potrs), for
    J (r, c) and rhs (r, k): with ``J^T`` in front, the damped least-squares inverse of
    ``planners.ik.damped_pinv`` applied to rhs."""
    gram = matrix @ matrix.T
    gram[np.diag_indices_from(gram)] += damping + 10.0 * EPS * np.trace(gram)
    factor, info = dpotrf(gram, lower=1, clean=0)
    if info:
        raise np.linalg.LinAlgError(f"Cholesky failed (info {info})")
    return dpotrs(factor, rhs, lower=1)[0]


def clip_norm(vector, max_norm):
    """``vector`` (..., k) scaled down (never up) to norm at most ``max_norm``."""
    norm = np.sqrt(np.sum(vector * vector, axis=-1, keepdims=True))
    return vector * np.minimum(1.0, max_norm / np.maximum(norm, 1e-30))


def attractor_steps(surface: Surface, tip_normal, config):
    """Attractor moves (n, 3) m: Eq. 34 (tangential) + Eq. 36 (Newton form), clipped.

    ``v_tan = (I - n n^T) k_tan (dn/dp)^T (dn/dp (dn/dp)^T + (lambda + 10 eps tr) I)^-1 (-n_fin - n_att)``;
    ``v_nml = -k_nml l / (n^T dl/dp) n`` (the slope floored at 1e-9 in magnitude, as printed in
    ``planners.attractors``, i.e. a slope in (-1e-9, 1e-9] becomes +1e-9).
    """
    normal, dn = surface.normal, surface.dn_dp
    gram = dn @ np.swapaxes(dn, 1, 2)
    trace = np.trace(gram, axis1=1, axis2=2)
    gram = gram + (config.attractor_damping + 10.0 * EPS * trace)[:, None, None] * np.eye(3)
    error = -tip_normal - normal  # drives n_att toward -n_fin
    solved = np.stack([dpotrs(dpotrf(g, lower=1, clean=0)[0], e, lower=1)[0] for g, e in zip(gram, error)])
    v_tan = config.k_tan * np.einsum("nji,nj->ni", dn, solved)  # Eq. 34
    v_tan = v_tan - normal * np.sum(normal * v_tan, axis=1, keepdims=True)
    slope = np.sum(normal * surface.dl_dp, axis=1)
    slope = np.where(np.abs(slope) > 1e-9, slope, 1e-9)
    return clip_norm(v_tan - (config.k_nml * surface.l / slope)[:, None] * normal, config.max_attractor_step)


# ---------------------------------------------------------------------------------- kinematics


def skew(v):
    """``[v]_x`` (..., 3, 3) of v (..., 3)."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def fingertip_frames_and_jacobian(hand: ReferenceHand, palm_pos, palm_rot, q):
    """MuJoCo C kinematics: ``(tip_pos (n, 3) m, tip_normal (n, 3), J_k (n, 6, 6 + dof))``, world frame
    (``J_k.reshape(6 n, 6 + dof)`` is Eq. 49's matrix).

    The hand model's world is the palm frame (its root sits at the origin); ``mj_jacSite`` gives each
    tip's palm-frame ``[J_p; J_r]`` (3, nv) after ``mj_kinematics`` + ``mj_comPos``. Palm block Eq. 50:
    ``[[I, -[p_i]_x], [0, I]]``, ``p_i = R tip_pos_palm_i``; finger block ``R [J_p; J_r]`` restricted to
    finger i's joints (Eq. 49).
    """
    model, data = hand.model, hand.data
    data.qpos[hand.qpos_adr] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    n = len(hand.sites)
    jacp, jacr = hand.jac_buffers
    for i, site in enumerate(hand.sites):
        mujoco.mj_jacSite(model, data, jacp[i], jacr[i], site)
    tip_pos_palm = data.site_xpos[hand.sites]
    tip_rot_palm = data.site_xmat[hand.sites].reshape(n, 3, 3)
    jacobian = np.zeros((n, 6, 6 + len(q)))
    jacobian[:, :3, :3] = jacobian[:, 3:, 3:6] = np.eye(3)
    jacobian[:, :3, 3:6] = -skew(tip_pos_palm @ palm_rot.T)  # Eq. 50
    jacobian[:, :3, 6:] = np.matmul(palm_rot, jacp[:, :, hand.dof_adr]) * hand.finger_mask[:, None, :]
    jacobian[:, 3:, 6:] = np.matmul(palm_rot, jacr[:, :, hand.dof_adr]) * hand.finger_mask[:, None, :]
    tip_pos = palm_pos + tip_pos_palm @ palm_rot.T
    tip_normal = np.einsum("nij,nj->ni", tip_rot_palm, hand.tip_normal_axes) @ palm_rot.T
    return tip_pos, tip_normal, jacobian


def so3_exp(omega):
    """``expm([omega]_x)`` (3, 3) by Rodrigues; the Taylor series of its coefficients below 1e-4 rad."""
    theta = math.sqrt(float(omega @ omega))
    if theta < 1e-4:
        a, b = 1.0 - theta**2 / 6.0, 0.5 - theta**2 / 24.0
    else:
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta**2
    k = skew(omega)
    return np.eye(3) + a * k + b * (k @ k)


def orthonormalize(rot):
    """Gram-Schmidt on the first two columns of a near-rotation (3, 3)."""
    first = rot[:, 0] / _norm(rot[:, 0])
    second = rot[:, 1] - (first @ rot[:, 1]) * first
    second = second / _norm(second)
    return np.stack([first, second, _cross(first, second)], axis=1)


def grid_start(problem: ReferenceProblem, azimuth: float, polar: float):
    """A start ``(palm_pos (3,) m, palm_rot (3, 3))`` of the paper's spherical grid (Sec. IV-B), as
    ``planners.grid.palm_grid`` with ``up = "polar"`` and no margin: direction
    ``u = (cos phi cos theta, cos phi sin theta, sin phi)`` from the cloud centre, the palm's approach
    axis on ``-u`` and its up axis toward ``e_phi``, at distance ``max_j (p_j - c) . u + d_tip`` with
    ``d_tip`` the foremost fingertip along the approach axis at q*."""
    hand, centre = problem.hand, problem.gpis.centre
    u = np.array([np.cos(polar) * np.cos(azimuth), np.cos(polar) * np.sin(azimuth), np.sin(polar)])
    e_phi = np.array([-np.sin(polar) * np.cos(azimuth), -np.sin(polar) * np.sin(azimuth), np.cos(polar)])
    tip_pos_palm, _, _ = fingertip_frames_and_jacobian(hand, np.zeros(3), np.eye(3), hand.q_star)
    radius = np.max((problem.surface_points - centre) @ u) + np.max(tip_pos_palm @ hand.approach_axis)

    def frame(a, up):
        a = a / np.linalg.norm(a)
        up = up - (up @ a) * a
        up = up / np.linalg.norm(up)
        return np.stack([a, up, _cross(a, up)], axis=1)

    return centre + radius * u, frame(-u, e_phi) @ frame(hand.approach_axis, hand.up_axis).T


# -------------------------------------------------------------------------------------- IK


def ik_velocity(hand: ReferenceHand, jacobian_k, tip_pos, tip_normal, attractors, target_normal, q, centre, config):
    """``U`` (6 + dof,) by Eq. 21 with the paper's joint-limit rule, clipped (as ``planners.ik.ik_velocity``).

    ``J = J_task J_k`` (Eq. 19, 51-52): per finger the position rows of ``J_k`` and the row
    ``-n*^T [n]_x J_w = (n x n*)^T J_w``; the columns of joints within ``joint_limit_margin`` of a
    limit zeroed; ``U = alpha J^+ dO + beta (U* - J^+ J U*)`` with ``J^+ = J^T (J J^T + lambda' I)^-1``.
    """
    deviation = np.concatenate([attractors - tip_pos, (1.0 - np.sum(tip_normal * target_normal, axis=1))[:, None]],
                               axis=1).reshape(-1)  # Eq. 16-17
    normal_row = np.matmul(_cross(tip_normal, target_normal)[:, None, :], jacobian_k[:, 3:])  # (n, 1, 6 + dof)
    jacobian = np.concatenate([jacobian_k[:, :3], normal_row], axis=1).reshape(-1, jacobian_k.shape[2])
    blocked = (q <= hand.q_lower + config.joint_limit_margin) | (q >= hand.q_upper - config.joint_limit_margin)
    jacobian[:, 6:][:, blocked] = 0.0  # Sec. III-C3: a joint at its limit is stopped in the primary task
    desired = np.concatenate([centre - tip_pos.mean(axis=0), np.zeros(3), hand.q_star - q])  # Eq. 22-23
    solved = damped_solve(jacobian, config.damping, np.stack([config.alpha * deviation, jacobian @ desired], axis=1))
    primary, projected = jacobian.T @ solved[:, 0], jacobian.T @ solved[:, 1]
    update = primary + config.beta * (desired - projected)  # Eq. 21
    return np.concatenate([clip_norm(update[:3], config.max_palm_step),
                           clip_norm(update[3:6], config.max_palm_rotation_step),
                           _clip(update[6:], -config.max_joint_step, config.max_joint_step)])


# --------------------------------------------------------------------------------- the plan


class ReferenceState(NamedTuple):
    """One plan's state (numpy): palm_pos (3,) m, palm_rot (3, 3), q (dof,) rad, attractors (n, 3) m,
    steps, done, reason (see ``planners.planner``), window_* the state at the stall window's start."""

    palm_pos: np.ndarray
    palm_rot: np.ndarray
    q: np.ndarray
    attractors: np.ndarray
    steps: int
    done: bool
    reason: int
    window_palm_pos: np.ndarray
    window_q: np.ndarray
    window_attractors: np.ndarray


class ReferenceInfo(NamedTuple):
    """Per-step quantities of the state before the step, as ``planners.planner.StepInfo``."""

    tip_pos: np.ndarray
    tip_normal: np.ndarray
    attractors: np.ndarray
    attractor_normals: np.ndarray
    q: np.ndarray
    position_error: np.ndarray
    normal_error: np.ndarray
    surface_error: np.ndarray


def reference_init(problem: ReferenceProblem, palm_pos, palm_rot, config, q=None) -> ReferenceState:
    """The state before the first step; fingers at q* unless ``q`` (dof,)."""
    check_paper_config(config)
    palm_pos, palm_rot = np.array(palm_pos, np.float64), np.array(palm_rot, np.float64)
    q = problem.hand.q_star.copy() if q is None else np.array(q, np.float64)
    tip_pos, _, _ = fingertip_frames_and_jacobian(problem.hand, palm_pos, palm_rot, q)
    attractors = init_attractors(problem, tip_pos, config)
    return ReferenceState(palm_pos, palm_rot, q, attractors, 0, False, RUNNING, palm_pos, q, attractors)


def reference_step(state: ReferenceState, problem: ReferenceProblem, config):
    """One planning step: ``(new_state, ReferenceInfo of the state before)``; a done state is kept."""
    hand, gpis = problem.hand, problem.gpis
    tip_pos, tip_normal, jacobian_k = fingertip_frames_and_jacobian(hand, state.palm_pos, state.palm_rot, state.q)
    surface = surface_derivatives(gpis, state.attractors)
    target_normal = -surface.normal
    position_error = _norm(state.attractors - tip_pos)
    normal_error = np.arccos(_clip(np.sum(tip_normal * target_normal, axis=1), -1.0, 1.0))
    surface_error = np.abs(surface.l / np.maximum(_norm(surface.dl_dp), GRADIENT_FLOOR))
    info = ReferenceInfo(tip_pos, tip_normal, state.attractors, surface.normal, state.q,
                         position_error, normal_error, surface_error)
    if state.done:
        return state, info
    converged = bool(np.all(position_error < config.position_tol)
                     and np.all(normal_error < np.deg2rad(config.normal_tol_deg))
                     and np.all(surface_error < config.surface_tol))

    velocity = ik_velocity(hand, jacobian_k, tip_pos, tip_normal, state.attractors, target_normal, state.q,
                           gpis.centre, config)
    palm_pos = state.palm_pos + velocity[:3]
    palm_rot = orthonormalize(so3_exp(velocity[3:6]) @ state.palm_rot)
    q = _clip(state.q + velocity[6:], hand.q_lower, hand.q_upper)
    attractors = state.attractors + attractor_steps(surface, tip_normal, config)

    steps = state.steps + 1
    window_end = steps % config.stall_steps == 0
    net_motion = max(_norm(palm_pos - state.window_palm_pos), np.max(np.abs(q - state.window_q)),
                     np.max(_norm(attractors - state.window_attractors)))
    stalled = window_end and net_motion < config.stall_distance
    reason = (CONVERGED if converged else STALLED if stalled else MAX_STEPS if steps >= config.max_steps else RUNNING)
    if converged:
        moved = state._replace(done=True, reason=reason)
    else:
        moved = ReferenceState(palm_pos, palm_rot, q, attractors, steps, reason != RUNNING, reason,
                               palm_pos if window_end else state.window_palm_pos,
                               q if window_end else state.window_q,
                               attractors if window_end else state.window_attractors)
    if not all(np.all(np.isfinite(x)) for x in (moved.palm_pos, moved.palm_rot, moved.q, moved.attractors)):
        moved = state._replace(done=True, reason=NUMERICAL, steps=steps)
    return moved, info


class ReferenceTrajectory(NamedTuple):
    """A plan of T steps: the state before each step and after the last, ``palm_pos (T+1, 3)``,
    ``palm_rot (T+1, 3, 3)``, ``q (T+1, dof)``, ``attractors (T+1, n, 3)``; ``infos``: a
    :class:`ReferenceInfo` with a leading T axis (as ``planners.planner.plan_trace``); final: the
    last :class:`ReferenceState` (steps, reason)."""

    palm_pos: np.ndarray
    palm_rot: np.ndarray
    q: np.ndarray
    attractors: np.ndarray
    infos: ReferenceInfo
    final: ReferenceState


def reference_plan(problem: ReferenceProblem, palm_pos, palm_rot, config, num_steps: int | None = None,
                   q=None) -> ReferenceTrajectory:
    """Plan ONE pose for exactly ``num_steps`` (default ``config.max_steps``) steps; steps after the
    pose finished repeat its frozen state (as ``plan_trace``)."""
    state = reference_init(problem, palm_pos, palm_rot, config, q)
    states, infos = [state], []
    for _ in range(int(num_steps or config.max_steps)):
        state, info = reference_step(state, problem, config)
        states.append(state)
        infos.append(info)
    stack = lambda name, items: np.stack([getattr(s, name) for s in items])  # noqa: E731
    return ReferenceTrajectory(
        palm_pos=stack("palm_pos", states), palm_rot=stack("palm_rot", states), q=stack("q", states),
        attractors=stack("attractors", states),
        infos=ReferenceInfo(*(stack(name, infos) for name in ReferenceInfo._fields)), final=state)


def time_reference(problem: ReferenceProblem, palm_pos, palm_rot, config, steps: int = 100, repeats: int = 3,
                   q=None) -> dict:
    """Microseconds per pose-step of :func:`reference_step` (the start, :func:`reference_init`, not
    counted): the median over ``repeats`` runs of ``steps`` steps from the same start, after one
    warm-up run. Returns ``{"us_per_pose_step", "steps", "repeats", "steps_run"}``; ``steps_run`` is
    how many steps actually moved the pose: fewer than ``steps`` if it finished, and a finished pose's
    further steps skip the IK and the update here (cheaper), whereas the JAX loop computes finished rows
    in full; so race with termination off (``benchmarks/run.py --race`` does)."""
    start = reference_init(problem, palm_pos, palm_rot, config, q)
    times = []
    for repeat in range(repeats + 1):
        state = start
        began = time.perf_counter()
        for _ in range(steps):
            state, _ = reference_step(state, problem, config)
        if repeat:  # the first run warms caches up
            times.append(time.perf_counter() - began)
    return {"us_per_pose_step": 1e6 * statistics.median(times) / steps, "steps": steps, "repeats": repeats,
            "steps_run": int(state.steps)}
