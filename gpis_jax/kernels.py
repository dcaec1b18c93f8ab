"""GPIS covariance functions and their value/gradient block kernels (paper Appendix A).

A kernel here is a small pytree with one method, ``value(x_a, x_b) -> scalar``: the covariance of
the implicit-surface values ``l_a`` and ``l_b`` at two points (3,). The GPIS observes values *and*
gradients (the surface normals), so it needs the 4x4 block kernel of Eq. 40,

    k(x_a, x_b) = [[cov(l_a, l_b),  cov(l_a, n_b)],      cov(l_a, n_b) = d/dx_b cov(l_a, l_b)   (Eq. 42)
                   [cov(n_a, l_b),  cov(n_a, n_b)]]      cov(n_a, l_b) = d/dx_a cov(l_a, l_b)   (Eq. 43)
                                                         cov(n_a, n_b) = d2/dx_a dx_b cov(...)  (Eq. 44)

which :func:`block_kernel` builds from ``value`` with JAX autodiff, for any kernel. The paper's
kernel (:class:`ThinPlate`, Eq. 41) also has the closed forms of Eq. 45-48
(:func:`thin_plate_blocks_closed_form`) and of their x-derivatives, Eq. 28-33
(:func:`thin_plate_blocks_dx_closed_form`); the tests show both routes agree.

The paper's kernel makes a symmetric but *indefinite* Gram matrix once the gradient blocks are
included (see ``gpis.py``); :class:`RBF` is offered for users who need a positive-definite kernel
and calibrated variances.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .safe_math import safe_norm


class ThinPlate(NamedTuple):
    """The paper's kernel, Eq. 41: ``cov(l_a, l_b) = 2 r^3 - 3 psi r^2 + psi^3`` with ``r = |x_a - x_b|``.

    ``psi``: the largest pairwise distance of the training inputs (normalised units).
    """

    psi: jax.Array

    def value(self, x_a, x_b):
        # r^2 stays a polynomial (so its second derivative, -6 psi I in Eq. 47, is exact at r = 0);
        # only the r^3 term goes through the gradient-safe norm.
        diff = x_a - x_b
        r_squared = jnp.dot(diff, diff)
        return 2.0 * r_squared * safe_norm(diff) - 3.0 * self.psi * r_squared + self.psi**3

    def blocks(self, x_a, x_b):
        """The 4x4 block kernel from the closed forms Eq. 45-48 (cheaper than nested autodiff)."""
        return thin_plate_blocks_closed_form(self.psi, x_a, x_b)


class RBF(NamedTuple):
    """Squared-exponential kernel ``amplitude * exp(-r^2 / (2 length^2))`` (positive definite).

    With its derivative blocks the joint value/gradient Gram matrix stays positive (semi-)definite,
    so Eq. 6 gives a proper posterior variance. ``length``, ``amplitude`` in normalised units.
    """

    length: jax.Array
    amplitude: jax.Array

    def value(self, x_a, x_b):
        diff = x_a - x_b
        return self.amplitude * jnp.exp(-jnp.dot(diff, diff) / (2.0 * self.length**2))


def block_kernel(kernel, x_a, x_b):
    """The 4x4 value/gradient block kernel of Eq. 40 at (3,) normalised points ``x_a``, ``x_b``.

    Uses the kernel's closed form (``kernel.blocks``) where it has one, else
    :func:`autodiff_block_kernel`; the tests show the two agree. Row/column order ``[l, n_x, n_y, n_z]``.
    """
    blocks = getattr(kernel, "blocks", None)
    return blocks(x_a, x_b) if blocks is not None else autodiff_block_kernel(kernel, x_a, x_b)


def autodiff_block_kernel(kernel, x_a, x_b):
    """The block kernel of Eq. 40 built from ``kernel.value`` by autodiff (Eq. 42-44), any kernel."""
    value = kernel.value(x_a, x_b)
    d_b = jax.grad(kernel.value, argnums=1)(x_a, x_b)  # cov(l_a, n_b), Eq. 42
    d_a = jax.grad(kernel.value, argnums=0)(x_a, x_b)  # cov(n_a, l_b), Eq. 43
    d_ab = jax.jacfwd(jax.grad(kernel.value, argnums=0), argnums=1)(x_a, x_b)  # Eq. 44
    top = jnp.concatenate([value[None], d_b])
    bottom = jnp.concatenate([d_a[:, None], d_ab], axis=1)
    return jnp.concatenate([top[None, :], bottom], axis=0)


def thin_plate_blocks_closed_form(psi, x_a, x_b):
    """Eq. 40 for the thin-plate kernel from the paper's closed forms Eq. 41, 45-48.

    ``[cov(n_a, l_b)]_i = 6 (x_a^i - x_b^i)(r - psi)`` (Eq. 45), ``cov(l_a, n_b) = -cov(n_a, l_b)^T``
    (Eq. 46), ``[cov(n_a, n_b)]_ij = 6 delta_ij (psi - r) - 6 (x_a^i - x_b^i)(x_a^j - x_b^j) / r``
    (Eq. 47-48), with the last term's limit 0 at ``r = 0``.
    """
    delta = x_a - x_b
    r = safe_norm(delta)
    value = 2.0 * r**3 - 3.0 * psi * r**2 + psi**3
    cov_n_l = 6.0 * delta * (r - psi)
    outer_over_r = jnp.outer(delta, delta) / jnp.where(r > 0, r, 1.0)
    cov_n_n = 6.0 * (psi - r) * jnp.eye(3, dtype=delta.dtype) - 6.0 * outer_over_r
    top = jnp.concatenate([value[None], -cov_n_l])
    bottom = jnp.concatenate([cov_n_l[:, None], cov_n_n], axis=1)
    return jnp.concatenate([top[None, :], bottom], axis=0)


def thin_plate_blocks_dx_closed_form(psi, x, x_b, approach_direction=None):
    """d/dx of the thin-plate block kernel k(x, x_b), Eq. 27-33: shape (4, 4, 3), last axis = k.

    Eq. 28 ``d cov(l_a,l_b)/dx^k = 6 (r - psi) Delta^k``; Eq. 30
    ``d [cov(n_a,l_b)]_i/dx^k = 6 Delta^i Delta^k / r + 6 delta_ik (r - psi)``; Eq. 31
    ``d [cov(n_a,n_b)]_ij/dx^k = 6 D^i D^j D^k - 6 delta_ij D^k - 6 delta_ik D^j - 6 delta_jk D^i``
    with ``D = Delta / r`` (Eq. 32), and ``cov(l_a,n_b) = -cov(n_a,l_b)^T`` (Eq. 46) for the top row.

    At ``r = 0`` the limit of ``D`` does not exist; Eq. 33 sets it to the attractor's approach
    direction ``v / |v|``. Pass that as ``approach_direction`` (3,); the default (None) uses
    ``D = 0``, the average over all approach directions (it also equals what autodiff of the
    gradient-safe kernel returns at ``r = 0``).
    """
    delta = x - x_b
    r = safe_norm(delta)
    is_zero = r == 0
    r_safe = jnp.where(is_zero, 1.0, r)
    direction = delta / r_safe
    if approach_direction is not None:
        approach = approach_direction / jnp.maximum(safe_norm(approach_direction), 1e-30)
        direction = jnp.where(is_zero, approach, direction)
    else:
        direction = jnp.where(is_zero, jnp.zeros_like(direction), direction)
    eye = jnp.eye(3, dtype=delta.dtype)
    d_value = 6.0 * (r - psi) * delta  # Eq. 28, (3,) over k
    d_cov_n_l = 6.0 * jnp.outer(delta, direction) + 6.0 * eye * (r - psi)  # Eq. 30, (i, k)
    d_cov_n_n = (
        6.0 * jnp.einsum("i,j,k->ijk", direction, direction, direction)
        - 6.0 * jnp.einsum("ij,k->ijk", eye, direction)
        - 6.0 * jnp.einsum("ik,j->ijk", eye, direction)
        - 6.0 * jnp.einsum("jk,i->ijk", eye, direction)
    )  # Eq. 31, (i, j, k)
    top = jnp.concatenate([d_value[None, :], -d_cov_n_l], axis=0)  # (4, 3)
    bottom = jnp.concatenate([d_cov_n_l[:, None, :], d_cov_n_n], axis=1)  # (3, 4, 3)
    return jnp.concatenate([top[None], bottom], axis=0)
