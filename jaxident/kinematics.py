"""Kinematics of the grasped 2-DOF object, Sec. III-A/B."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxident.geometry import skew, unit

Array = jax.Array


def virtual_sticks(p_c: Array, p1: Array, p2: Array) -> tuple[Array, Array]:
    """Virtual sticks r_i = p_c − p_ei, eq. (1)."""
    return p_c - p1, p_c - p2


def task_jacobian(r1: Array, r2: Array) -> Array:
    """Task Jacobian G with v_r = G [v1; v2], eq. (7).

    Args:
      r1, r2: (..., 3) virtual sticks.

    Returns:
      (..., 6, 12).
    """
    eye = jnp.broadcast_to(jnp.eye(3, dtype=r1.dtype), r1.shape[:-1] + (3, 3))
    zero = jnp.zeros_like(eye)
    top = jnp.concatenate([-eye, skew(r1), eye, -skew(r2)], -1)
    bottom = jnp.concatenate([zero, -eye, zero, eye], -1)
    return jnp.concatenate([top, bottom], -2)


def sliding_velocity(r1: Array, r2: Array, v1: Array, v2: Array) -> Array:
    """Sliding velocity v_s at the joint, eq. (5); twists are [ṗ; ω]."""
    return jnp.cross(r1, v1[..., 3:]) - jnp.cross(r2, v2[..., 3:]) - v1[..., :3] + v2[..., :3]


def relative_angular_velocity(v1: Array, v2: Array) -> Array:
    """Relative angular velocity ω_r = ω_e2 − ω_e1, eq. (6)."""
    return v2[..., 3:] - v1[..., 3:]


def c_frame(t: Array, k: Array) -> Array:
    """C-frame rotation R_c2 = [t, n × t, n], n = unit(t × k) (Remark 2).

    t need not be normal to k, but they must not be collinear.
    """
    n = unit(jnp.cross(t, k))
    return jnp.stack([t, jnp.cross(n, t), n], -1)
