"""The elementwise small-matrix kernels against NumPy, and their derivatives.

`smallmat.spd_solve` replaces `jnp.linalg.solve` in the DLS step and the
Kalman gain, and has its own JVP, so it is checked here against NumPy (values),
against `jnp.linalg.solve` (reverse-mode gradients) and against central
differences (forward mode), at the sizes the controller uses.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxident import smallmat

pytestmark = pytest.mark.usefixtures("x64")

# float64 solves of matrices with condition number ≲ 1e4: cond × eps.
_TOL_SOLVE = 1e-11
# Products: a few ulps.
_TOL_PRODUCT = 1e-13
# Central differences, h = 1e-6: O(h²) truncation plus eps / h rounding.
_TOL_FD = 1e-7
_FD_STEP = 1e-6

SIZES = (3, 6, 12)


def _spd(rng, n, shift=1e-2):
    X = rng.normal(size=(n, n + 2))
    return X @ X.T + shift * np.eye(n)


@pytest.mark.parametrize("n", SIZES)
def test_matmul_and_gram(n):
    rng = np.random.default_rng(n)
    A, B, v = rng.normal(size=(n, 5)), rng.normal(size=(5, 4)), rng.normal(size=5)
    np.testing.assert_allclose(smallmat.matmul(A, B), A @ B, atol=_TOL_PRODUCT)
    np.testing.assert_allclose(smallmat.matmul(A, v), A @ v, atol=_TOL_PRODUCT)
    np.testing.assert_allclose(smallmat.gram(A), A @ A.T, atol=_TOL_PRODUCT)


@pytest.mark.parametrize("n", SIZES)
def test_spd_solve_matches_numpy(n):
    rng = np.random.default_rng(10 + n)
    A = np.stack([_spd(rng, n) for _ in range(4)])
    b, Bm = rng.normal(size=(4, n)), rng.normal(size=(4, n, 3))
    x = jax.vmap(smallmat.spd_solve)(A, b)
    np.testing.assert_allclose(x, np.linalg.solve(A, b[..., None])[..., 0], atol=_TOL_SOLVE)
    X = jax.vmap(smallmat.spd_solve)(A, Bm)
    np.testing.assert_allclose(X, np.linalg.solve(A, Bm), atol=_TOL_SOLVE)


@pytest.mark.parametrize("n", SIZES)
def test_spd_solve_gradient_matches_lu(n):
    """Reverse mode through the custom JVP equals that of jnp.linalg.solve."""
    rng = np.random.default_rng(20 + n)
    A, b, w = _spd(rng, n), rng.normal(size=n), rng.normal(size=n)

    def loss(solve, M, rhs):
        return jnp.sum(w * solve(0.5 * (M + M.T), rhs) ** 2)

    ours = jax.grad(lambda M, r: loss(smallmat.spd_solve, M, r), (0, 1))(A, b)
    ref = jax.grad(lambda M, r: loss(jnp.linalg.solve, M, r), (0, 1))(A, b)
    for a, r, name in zip(ours, ref, ("dA", "db"), strict=True):
        np.testing.assert_allclose(a, r, atol=_TOL_SOLVE, err_msg=name)


def test_spd_solve_jvp_matches_finite_differences():
    rng = np.random.default_rng(3)
    n = 12
    A, b = _spd(rng, n, shift=1.0), rng.normal(size=n)
    dA = rng.normal(size=(n, n))
    dA = dA + dA.T
    db = rng.normal(size=n)
    _, tangent = jax.jvp(smallmat.spd_solve, (A, b), (dA, db))
    h = _FD_STEP
    fd = (
        smallmat.spd_solve(A + h * dA, b + h * db) - smallmat.spd_solve(A - h * dA, b - h * db)
    ) / (2 * h)
    np.testing.assert_allclose(tangent, fd, atol=_TOL_FD)


def test_spd_solve_singular_stays_finite():
    """A rank-deficient A (no damping): finite values and gradients, no NaN."""
    rng = np.random.default_rng(4)
    X = rng.normal(size=(12, 10))
    A, b = X @ X.T, rng.normal(size=12)  # rank 10
    x = smallmat.spd_solve(A, b)
    g = jax.grad(lambda M: jnp.sum(smallmat.spd_solve(M, b)))(A)
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(g))
