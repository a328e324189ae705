"""Products and SPD solves of small fixed-size matrices, written as elementwise ops.

Under `vmap` over thousands of trials, `A @ B` on 3 × 3 or 12 × 12 matrices
becomes a batched GEMM and `jnp.linalg.solve` a batched LU with triangular
solves: each its own kernel, each writing its (batch, n, n) result to device
memory. Written as sums of outer products and an unrolled Cholesky, the same
arithmetic is plain elementwise work that XLA fuses with its neighbours
(benchmarks/README.md has the measured effect). Shapes are static, so the
Python loops unroll at trace time; every function here is for one trial.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array

# Smallest Cholesky pivot, relative to the diagonal entry: keeps the factor
# finite (and its gradient) when A is singular to working precision.
PIVOT_FLOOR = 1e-12


def unstack(x: Array, axis: int = 0) -> list[Array]:
    """The slices of x along an axis, by one split: its transpose is one concatenate.

    (Indexing x[i] one index at a time transposes to one zero-padded full-size
    cotangent per index, which made reverse mode markedly slower on CPU;
    benchmarks/README.md has the measurement.)
    """
    return [jnp.squeeze(p, axis) for p in jnp.split(x, x.shape[axis], axis)]


def matmul(A: Array, B: Array) -> Array:
    """A @ B for small A (m, k) and B (k, n) or (k,), as a sum of k outer products."""
    cols, rows = unstack(A, 1), unstack(B, 0)
    if B.ndim == 1:
        return sum(c * r for c, r in zip(cols, rows, strict=True))
    return sum(c[:, None] * r[None, :] for c, r in zip(cols, rows, strict=True))


def gram(A: Array) -> Array:
    """A Aᵀ for small A (m, k)."""
    return matmul(A, A.T)


def _cholesky(A: Array) -> tuple[list, list]:
    """Lower Cholesky factor of A as nested lists of scalars, and 1 / its pivots."""
    n = A.shape[0]
    a = [unstack(row) for row in unstack(A)]
    L = [[None] * n for _ in range(n)]
    inv_d = [None] * n
    for j in range(n):
        s = a[j][j] - sum(L[j][k] * L[j][k] for k in range(j))
        floor = PIVOT_FLOOR * jnp.abs(a[j][j]) + jnp.finfo(A.dtype).tiny
        inv_d[j] = jax.lax.rsqrt(jnp.maximum(s, floor))
        for i in range(j + 1, n):
            L[i][j] = (a[i][j] - sum(L[i][k] * L[j][k] for k in range(j))) * inv_d[j]
    return L, inv_d


def _substitute(L: list, inv_d: list, b: Array) -> Array:
    """(L Lᵀ)⁻¹ b by forward and back substitution; b (n,) or (n, m)."""
    n = len(inv_d)
    b = unstack(b)
    y = [None] * n
    for i in range(n):  # L y = b
        y[i] = (b[i] - sum(L[i][k] * y[k] for k in range(i))) * inv_d[i]
    x = [None] * n
    for i in reversed(range(n)):  # Lᵀ x = y
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) * inv_d[i]
    return jnp.stack(x)


@jax.custom_jvp
def spd_solve(A: Array, b: Array) -> Array:
    """x = A⁻¹ b for a symmetric positive definite A (n, n), b (n,) or (n, m), by Cholesky.

    Only the lower triangle of A is read. A pivot below PIVOT_FLOOR · A_jj
    (A singular to working precision) is raised to it, so the result stays
    finite where an LU solve would divide by rounding noise. Derivatives are
    those of the linear system, dx = A⁻¹ (db − dA x), computed with the same
    factor: differentiating the unrolled factorization itself would make the
    backward pass several times larger than the forward.
    """
    L, inv_d = _cholesky(A)
    return _substitute(L, inv_d, b)


@spd_solve.defjvp
def _spd_solve_jvp(primals, tangents):
    A, b = primals
    dA, db = tangents
    L, inv_d = _cholesky(A)
    x = _substitute(L, inv_d, b)
    return x, _substitute(L, inv_d, db - matmul(dA, x))


__all__ = ["PIVOT_FLOOR", "gram", "matmul", "spd_solve", "unstack"]
