"""Task-oriented hand IK with a moving palm and null-space joint-limit avoidance (Sec. III-C).

For ONE hand configuration with n fingertips and ``dof`` finger joints. The controlled variable is
``U = [V_palm, qdot]`` (6 + dof,) (Eq. 13); ``J_k`` (6n, 6 + dof) maps it to the fingertip twists
(Eq. 15, 49-50; from :func:`hands.kinematics.hand_jacobian`).

Task (Eq. 16-17): per finger, ``O_i = [p_i, n_i . n*_i]`` with the target ``[p*_i, 1]``, so the
deviation is ``dO_i = [p*_i - p_i, 1 - n_i . n*_i]`` (4,) and ``dO_i/dt = J_task_i V_i`` with
``J_task_i = [[I, 0], [0, -n*_i^T [n_i]_x]]`` (Eq. 51-52; since ``dn_i/dt = w_i x n_i``).
In the planner ``p*_i`` is the attractor and ``n*_i = -n_att_i``.
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve

from gpis_jax.safe_math import clip_norm, skew

from .config import PlannerConfig


def task_value(tip_pos, tip_normal, target_normal):
    """``O`` of Eq. 17 (4n,): per finger ``[p_i, n_i . n*_i]``. Shapes (n, 3) each."""
    cosine = jnp.sum(tip_normal * target_normal, axis=-1)
    return jnp.concatenate([tip_pos, cosine[:, None]], axis=1).reshape(-1)


def task_deviation(tip_pos, tip_normal, target_pos, target_normal):
    """``dO`` of Eq. 16-17 (4n,): per finger ``[p*_i - p_i, 1 - n_i . n*_i]``."""
    cosine = jnp.sum(tip_normal * target_normal, axis=-1)
    return jnp.concatenate([target_pos - tip_pos, (1.0 - cosine)[:, None]], axis=1).reshape(-1)


def task_jacobian(tip_normal, target_normal):
    """``J_task`` of Eq. 51-52: (4n, 6n) block diagonal, blocks ``[[I, 0], [0, -n*^T [n]_x]]``."""
    def block(normal, target):
        top = jnp.concatenate([jnp.eye(3, dtype=normal.dtype), jnp.zeros((3, 3), normal.dtype)], axis=1)
        bottom = jnp.concatenate([jnp.zeros(3, normal.dtype), -target @ skew(normal)])[None, :]
        return jnp.concatenate([top, bottom], axis=0)

    blocks = jax.vmap(block)(tip_normal, target_normal)  # (n, 4, 6)
    n = blocks.shape[0]
    eye = jnp.eye(n, dtype=blocks.dtype)
    return jnp.einsum("ij,iab->iajb", eye, blocks).reshape(4 * n, 6 * n)


def _cholesky_solve_unrolled(gram, rhs):
    """``gram^-1 rhs`` for a small SPD ``gram`` (m, m) by a Cholesky factorisation written in plain
    jnp ops (column by column, m static: the task rows, a few dozen at most), no LAPACK custom call. On CPU the
    batched LAPACK calls (``lapack_spotrf_ffi``, ``lapack_strsm_ffi``) queue work on XLA's shared
    intra-op thread pool and block until it is done, which deadlocked sweeps on as many forced CPU
    devices as cores (gdb: every pool thread in ``CholeskyFactorization`` -> ``BlockingCounter::Wait``;
    a 20-object x 400-pose sweep on 4 forced devices of a 2-core host, ``--xla_cpu_multi_thread_eigen=false``
    too). Traced inside :func:`plain_cholesky`, the planner loop holds no custom call on the CPU
    (tests/test_compiles.py)."""
    m = gram.shape[0]
    lower = jnp.zeros_like(gram)
    for j in range(m):  # static: one column per step
        pivot = jnp.sqrt(gram[j, j] - jnp.sum(lower[j, :j] ** 2))
        column = (gram[j + 1:, j] - lower[j + 1:, :j] @ lower[j, :j]) / pivot
        lower = lower.at[j, j].set(pivot).at[j + 1:, j].set(column)
    y = jnp.zeros_like(rhs)
    for i in range(m):  # forward substitution, L y = rhs
        y = y.at[i].set((rhs[i] - lower[i, :i] @ y[:i]) / lower[i, i])
    x = jnp.zeros_like(rhs)
    for i in reversed(range(m)):  # back substitution, L^T x = y
        x = x.at[i].set((y[i] - lower[i + 1:, i] @ x[i + 1:]) / lower[i, i])
    return x


_PLAIN_CHOLESKY = [False]  # True while a multi-device program traces (plain_cholesky)


@contextlib.contextmanager
def plain_cholesky():
    """While programs trace inside this context, :func:`damped_pinv` factorises on the CPU with
    :func:`_cholesky_solve_unrolled` instead of LAPACK. ``planners.planner`` traces its loops sharded
    over several devices inside it (the deadlock below needs several device programs sharing one
    pool); a single-device loop keeps LAPACK, which compiles faster and runs a little faster
    (measured on the 2-core CPU, dora x teacan: 10.3 vs 16 s per loop compile, 12.5 vs 14.2 ms per
    iteration at 64 rows, 103 vs 109 ms at 400)."""
    before, _PLAIN_CHOLESKY[0] = _PLAIN_CHOLESKY[0], True
    try:
        yield
    finally:
        _PLAIN_CHOLESKY[0] = before


def plain_cholesky_on() -> bool:
    """Whether programs traced now factorise without LAPACK on the CPU (inside :func:`plain_cholesky`)."""
    return _PLAIN_CHOLESKY[0]


def _lapack_solve(gram, rhs):
    return cho_solve(cho_factor(gram), rhs)


def damped_pinv(matrix, damping):
    """Damped least-squares pseudo-inverse ``J^T (J J^T + damping I)^-1`` via Cholesky.

    A floor of ``10 eps tr(J J^T)`` is added to ``damping`` so that the Cholesky factorisation stays
    well defined in float32 however large the entries of ``J`` grow. LAPACK/cuSOLVER, except on the
    CPU inside :func:`plain_cholesky` (multi-device programs): :func:`_cholesky_solve_unrolled`.
    """
    gram = matrix @ matrix.T
    floor = 10.0 * jnp.finfo(matrix.dtype).eps * jnp.trace(gram)
    gram = gram + (damping + floor) * jnp.eye(matrix.shape[0], dtype=matrix.dtype)
    if _PLAIN_CHOLESKY[0]:
        solved = jax.lax.platform_dependent(gram, matrix, cpu=_cholesky_solve_unrolled, default=_lapack_solve)
    else:
        solved = _lapack_solve(gram, matrix)
    return solved.T


def secondary_velocity(tip_pos, q, q_star, object_centre):
    """``U*`` of Eq. 22-23 (6 + dof,): palm velocity toward centring the fingertips, no palm turn,
    joints toward the natural posture ``q*``."""
    v_palm = object_centre - jnp.mean(tip_pos, axis=0)  # Eq. 23
    return jnp.concatenate([v_palm, jnp.zeros(3, q.dtype), q_star - q])


def ik_velocity(hand_jacobian, deviation, tip_pos, tip_normal, target_normal, q, q_lower, q_upper,
                q_star, object_centre, config: PlannerConfig, extra_rows=None, extra_target=None):
    """One IK update ``U`` (6 + dof,) by Eq. 21, with the joint-limit rule of Sec. III-C3.

    ``U = alpha J^+ dO + beta (I - J^+ J) U*``, ``J = J_task J_k`` (Eq. 19) with the columns of
    joints at their limits set to zero; ``J^+`` is the damped least-squares inverse. ``extra_rows``
    (R, 6 + dof) and ``extra_target`` (R,) stack further rows under ``J`` and their per-step targets
    under ``alpha dO`` (the clearance tasks of :mod:`planners.clearance`); all-zero rows change
    nothing (up to float rounding), so without active rows the update is the paper's. With
    ``joint_limit_rule = "paper"`` every joint within ``joint_limit_margin`` of a limit loses its
    column; with ``"one_sided"`` only those the unconstrained step would push further out do (a
    second solve), so a joint may leave its limit through the primary task too. The palm
    translation, palm rotation and each joint step are then clipped to their configured maxima.
    """
    full_jacobian = task_jacobian(tip_normal, target_normal) @ hand_jacobian  # Eq. 19
    primary = config.alpha * deviation
    if extra_rows is not None and extra_rows.shape[0]:
        full_jacobian = jnp.concatenate([full_jacobian, extra_rows])
        primary = jnp.concatenate([primary, extra_target])
    desired = secondary_velocity(tip_pos, q, q_star, object_centre)

    def solve(blocked):
        column_mask = jnp.concatenate([jnp.ones(6, dtype=bool), ~blocked])
        jacobian = jnp.where(column_mask[None, :], full_jacobian, 0.0)
        pinv = damped_pinv(jacobian, config.damping)
        return pinv @ primary + config.beta * (desired - pinv @ (jacobian @ desired))  # Eq. 21

    at_lower = q <= q_lower + config.joint_limit_margin
    at_upper = q >= q_upper - config.joint_limit_margin
    if config.joint_limit_rule == "paper":
        update = solve(at_lower | at_upper)
    else:  # "one_sided": block a joint at a limit only if the unconstrained step pushes it outward
        free = solve(jnp.zeros_like(at_lower))
        update = solve((at_lower & (free[6:] < 0)) | (at_upper & (free[6:] > 0)))
    linear = clip_norm(update[:3], config.max_palm_step)
    angular = clip_norm(update[3:6], config.max_palm_rotation_step)
    joints = jnp.clip(update[6:], -config.max_joint_step, config.max_joint_step)
    return jnp.concatenate([linear, angular, joints])
