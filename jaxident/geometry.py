"""Small SO(3) and vector helpers that stay finite under jit, vmap and grad."""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array

_EPS = 1e-12


def skew(a: Array) -> Array:
    """S(a), the skew-symmetric matrix with S(a) b = a × b.

    Args:
      a: (..., 3).

    Returns:
      (..., 3, 3).
    """
    x, y, z = a[..., 0], a[..., 1], a[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)],
        -2,
    )


def proj(a: Array) -> Array:
    """P̄(a) = I₃ − a aᵀ, the projector onto the complement of a unit vector a."""
    return jnp.eye(3, dtype=a.dtype) - a[..., :, None] * a[..., None, :]


def reject(a: Array, x: Array) -> Array:
    """P̄(a) x = x − a (a·x), without forming the matrix P̄(a)."""
    return x - a * jnp.sum(a * x, -1, keepdims=True)


def safe_norm(x: Array, axis: int = -1, keepdims: bool = False) -> Array:
    """Euclidean norm whose gradient is finite (zero) at x = 0."""
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    is_zero = sq <= _EPS * _EPS
    safe_sq = jnp.where(is_zero, 1.0, sq)
    return jnp.where(is_zero, 0.0, jnp.sqrt(safe_sq))


def unit(x: Array) -> Array:
    """x / ‖x‖, NaN-free: a zero vector stays zero (and so does its gradient)."""
    n = safe_norm(x, keepdims=True)
    return x / jnp.where(n > 0, n, 1.0)


def angle(a: Array, b: Array) -> Array:
    """Angle between two vectors, atan2(‖a × b‖, a·b): smooth where acos is not."""
    return jnp.arctan2(safe_norm(jnp.cross(a, b)), jnp.sum(a * b, -1))


def plane_basis(k: Array) -> Array:
    """Two orthonormal columns spanning the plane normal to the unit vector k, shape (3, 2)."""
    e = jnp.eye(3, dtype=k.dtype)
    u = unit(jnp.cross(k, jnp.where(jnp.abs(k[0]) < 0.9, e[0], e[1])))
    return jnp.stack([u, jnp.cross(k, u)], axis=1)


def smoothstep(x: Array) -> Array:
    """x²(3 − 2x) of x clipped to [0, 1]: 0 → 1 with zero slope at both ends."""
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def so3_exp(w: Array) -> Array:
    """Rotation matrix exp(S(w)) by Rodrigues' formula, smooth at w = 0.

    Args:
      w: (..., 3) rotation vector.

    Returns:
      (..., 3, 3).
    """
    th2 = jnp.sum(w * w, -1)[..., None, None]
    small = th2 < 1e-8
    th2s = jnp.where(small, 1.0, th2)
    th = jnp.sqrt(th2s)
    a = jnp.where(small, 1.0 - th2 / 6.0, jnp.sin(th) / th)
    b = jnp.where(small, 0.5 - th2 / 24.0, (1.0 - jnp.cos(th)) / th2s)
    # S(w)² = w wᵀ − ‖w‖² I, without a 3 × 3 product.
    K = skew(w)
    K2 = w[..., :, None] * w[..., None, :] - th2 * jnp.eye(3, dtype=w.dtype)
    return jnp.eye(3, dtype=w.dtype) + a * K + b * K2


def rotate_towards(a: Array, b: Array, angle_rad: Array) -> Array:
    """Unit vector a turned by `angle_rad` towards the unit direction b ⊥ a."""
    return jnp.cos(angle_rad)[..., None] * a + jnp.sin(angle_rad)[..., None] * b
