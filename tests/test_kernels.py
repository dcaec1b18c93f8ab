"""The block kernel: autodiff (Eq. 42-44) vs the paper's closed forms (Eq. 45-48, 28-33), float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpis_jax.kernels import RBF, ThinPlate, autodiff_block_kernel, block_kernel, thin_plate_blocks_closed_form, thin_plate_blocks_dx_closed_form
from gpis_jax.safe_math import safe_norm, safe_normalize

PSI = 1.9


def random_pairs(count, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(count, 3)) * 0.4
    b = rng.normal(size=(count, 3)) * 0.4
    near = a + rng.normal(size=(count, 3)) * np.logspace(-9, -2, count)[:, None]
    return a, b, near


def test_block_kernel_autodiff_equals_closed_form_eq45_48():
    kernel = ThinPlate(jnp.array(PSI))
    a, b, near = random_pairs(50)
    for x_a, x_b in list(zip(a, b)) + list(zip(a, near)):
        auto = autodiff_block_kernel(kernel, jnp.asarray(x_a), jnp.asarray(x_b))
        closed = thin_plate_blocks_closed_form(PSI, jnp.asarray(x_a), jnp.asarray(x_b))
        np.testing.assert_allclose(block_kernel(kernel, jnp.asarray(x_a), jnp.asarray(x_b)), closed, atol=1e-12)
        np.testing.assert_allclose(auto, closed, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("psi", [PSI, 0.7])
@pytest.mark.parametrize("x", [[0.1, -0.2, 0.3], [0.0, 0.0, 0.0], [-0.45, 0.05, 0.4]])
def test_block_kernel_at_r_zero(psi, x):
    """At r = 0 (x_a = x_b): cov(l, l) = psi^3 (Eq. 41), cov(n, l) = cov(l, n) = 0 (Eq. 45-46) and
    cov(n, n) = 6 psi I (Eq. 47, the outer-product term of Eq. 48 -> 0): for the autodiff kernel, the
    closed form and the dispatching ``block_kernel``; and it is the limit of the kernel as r -> 0."""
    kernel = ThinPlate(jnp.array(psi))
    x = jnp.asarray(x)
    routes = {"autodiff": autodiff_block_kernel(kernel, x, x), "closed form": thin_plate_blocks_closed_form(psi, x, x),
              "block_kernel": block_kernel(kernel, x, x)}
    for name, k in routes.items():
        k = np.asarray(k)
        assert k.shape == (4, 4), name
        np.testing.assert_allclose(k[0, 0], psi**3, rtol=1e-14, err_msg=name)  # value
        np.testing.assert_array_equal(k[0, 1:], np.zeros(3), err_msg=name)  # cov(l_a, n_b): exactly 0
        np.testing.assert_array_equal(k[1:, 0], np.zeros(3), err_msg=name)  # cov(n_a, l_b): exactly 0
        np.testing.assert_allclose(k[1:, 1:], 6.0 * psi * np.eye(3), rtol=1e-14, atol=1e-15, err_msg=name)
    expected = np.asarray(routes["closed form"])
    for step in np.array([[1.0, 0, 0], [0, -1.0, 0], [0.6, 0.0, 0.8]]) * 1e-9:
        np.testing.assert_allclose(autodiff_block_kernel(kernel, x, x + step), expected, atol=1e-7)


def test_block_kernel_symmetry_eq46():
    kernel = ThinPlate(jnp.array(PSI))
    a, b, _ = random_pairs(10, seed=1)
    for x_a, x_b in zip(a, b):
        k_ab = autodiff_block_kernel(kernel, jnp.asarray(x_a), jnp.asarray(x_b))
        k_ba = autodiff_block_kernel(kernel, jnp.asarray(x_b), jnp.asarray(x_a))
        np.testing.assert_allclose(k_ab, k_ba.T, atol=1e-12)
        np.testing.assert_allclose(k_ab[0, 1:], -k_ab[1:, 0], atol=1e-12)  # Eq. 46


def test_kernel_x_derivative_closed_form_eq28_32():
    kernel = ThinPlate(jnp.array(PSI))
    a, b, near = random_pairs(40, seed=2)
    d_auto = jax.jit(jax.jacfwd(autodiff_block_kernel, argnums=1))
    for x, x_b in list(zip(a, b)) + list(zip(near, a)):
        np.testing.assert_allclose(
            d_auto(kernel, jnp.asarray(x), jnp.asarray(x_b)),
            thin_plate_blocks_dx_closed_form(PSI, jnp.asarray(x), jnp.asarray(x_b)), rtol=1e-9, atol=1e-9)


def test_kernel_x_derivative_finite_differences():
    x, x_b = jnp.array([0.3, -0.1, 0.2]), jnp.array([-0.2, 0.25, 0.05])
    step = 1e-6
    closed = thin_plate_blocks_dx_closed_form(PSI, x, x_b)
    for k in range(3):
        e = jnp.zeros(3).at[k].set(step)
        fd = (thin_plate_blocks_closed_form(PSI, x + e, x_b) - thin_plate_blocks_closed_form(PSI, x - e, x_b)) / (2 * step)
        np.testing.assert_allclose(closed[..., k], fd, rtol=1e-6, atol=1e-6)


def test_eq33_limit_follows_approach_direction():
    x = jnp.array([0.1, 0.2, 0.3])
    direction = jnp.array([0.0, 0.0, 2.0])
    at_point = thin_plate_blocks_dx_closed_form(PSI, x, x, approach_direction=direction)
    approaching = thin_plate_blocks_dx_closed_form(PSI, x + 1e-9 * direction, x)
    np.testing.assert_allclose(at_point, approaching, atol=1e-6)
    assert np.all(np.isfinite(jax.jacfwd(autodiff_block_kernel, argnums=1)(ThinPlate(jnp.array(PSI)), x, x)))
    np.testing.assert_allclose(jax.jacfwd(autodiff_block_kernel, argnums=1)(ThinPlate(jnp.array(PSI)), x, x),
                               thin_plate_blocks_dx_closed_form(PSI, x, x), atol=1e-12)  # D = 0 at r = 0


def test_rbf_gram_positive_definite_and_thin_plate_indefinite():
    from gpis_jax.gpis import _gram

    rng = np.random.default_rng(3)
    x = jnp.asarray(rng.normal(size=(30, 3)) * 0.3)
    rbf = np.linalg.eigvalsh(np.asarray(_gram(RBF(jnp.array(0.35), jnp.array(1.0)), x)))
    assert rbf.min() > -1e-9
    psi = float(np.max(np.linalg.norm(x[:, None] - x[None], axis=-1)))
    thin = np.linalg.eigvalsh(np.asarray(_gram(ThinPlate(jnp.array(psi)), x)))
    assert thin.min() < 0 < thin.max()


@pytest.mark.parametrize("function", [safe_norm, safe_normalize])
def test_safe_math_finite_at_zero(function):
    zero = jnp.zeros(3)
    assert np.all(np.isfinite(function(zero)))
    assert np.all(np.isfinite(jax.jacfwd(function)(zero)))
    assert np.all(np.isfinite(jax.jacfwd(jax.jacfwd(function))(zero)))
