"""Kinematics of the grasped 2-DOF object, Sec. III-A/B, as stand-alone formulas.

The rollout does not call these: `controller.step` forms the virtual sticks
r_i = p̂_c − p_ei of eq. (1) inline, and `ects.ects_jacobian` realises eqs.
(5)–(7) inside J_E = L(α) W J (its lower rows are G J, the map from joint
velocities to [v_s; ω_r]). The functions here state (5)–(7) and the C-frame
of Remark 2 on their own, for analysis and for the tests that check them
against the NumPy reference and finite differences.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxident.geometry import skew, unit

Array = jax.Array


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
