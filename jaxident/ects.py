"""Extended Cooperative Task Space controller, Sec. IV-A and end of IV-C."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxident import smallmat
from jaxident.geometry import skew, smoothstep

Array = jax.Array

# Regularisation of the Moore–Penrose projector: negligible next to λ but
# keeps (J_E J_Eᵀ + ε I)⁻¹ finite and differentiable at singularities.
NULL_SPACE_EPS = 1e-9


def linking_matrix(alpha: Array) -> Array:
    """L(α) = [[α I₆, (1 − α) I₆], [−I₆, I₆]], eq. (10)."""
    eye = jnp.eye(6, dtype=jnp.result_type(alpha, jnp.float32))
    return jnp.block([[alpha * eye, (1.0 - alpha) * eye], [-eye, eye]])


def twist_transform(r1: Array, r2: Array) -> Array:
    """W = diag{W1, W2}, W_i = [[I, −S(r_i)], [0, I]] (12 × 12), eq. (10)."""
    eye = jnp.eye(3, dtype=r1.dtype)
    z3 = jnp.zeros((3, 3), r1.dtype)
    z6 = jnp.zeros((6, 6), r1.dtype)
    w1 = jnp.block([[eye, -skew(r1)], [z3, eye]])
    w2 = jnp.block([[eye, -skew(r2)], [z3, eye]])
    return jnp.block([[w1, z6], [z6, w2]])


def ects_jacobian(alpha: Array, r1: Array, r2: Array, J: Array) -> Array:
    """J_E = L(α) W J, eq. (11). J is diag{J1, J2}, (12, n).

    Computed by blocks rather than as two 12 × 12 products: W_i J_i keeps the
    angular rows and turns the linear ones into J_v − S(r_i) J_ω (columns
    crossed with r_i), and L(α) mixes the two arms' rows.
    """

    def at_joint(J_i, r):  # W_i J_i, (6, n)
        J_v, J_w = J_i[:3], J_i[3:]
        return jnp.concatenate([J_v + jnp.cross(J_w.T, r).T, J_w])

    A, B = at_joint(J[:6], r1), at_joint(J[6:], r2)
    return jnp.concatenate([alpha * A + (1.0 - alpha) * B, B - A])


def joint_limit_distance(q: Array, q_lo: Array, q_hi: Array) -> Array:
    """h(q) = −½ Σ ((q − m)/(q_hi − q_lo))² over joints with finite limits."""
    finite = jnp.isfinite(q_lo) & jnp.isfinite(q_hi)
    lo = jnp.where(finite, q_lo, -1.0)
    hi = jnp.where(finite, q_hi, 1.0)
    x = (q - 0.5 * (lo + hi)) / (hi - lo)
    return -0.5 * jnp.sum(jnp.where(finite, x * x, 0.0))


def dls_step(
    J_E: Array,
    v_E: Array,
    damping: Array,
    xi: Array,
    null_eps: Array | float = NULL_SPACE_EPS,
    weights: Array | None = None,
) -> Array:
    """q̇ = J_E^# v_E + (I − J_E^† J_E) ξ with J_E^# = J_Eᵀ(J_E J_Eᵀ + λI)⁻¹.

    The projector's inverse is regularised by ``null_eps`` (docs/ALGORITHM.md
    §2.5): J_E^† J_E ≈ J_Eᵀ(J_E J_Eᵀ + εI)⁻¹ J_E.

    Args:
      J_E: (12, n) ECTS Jacobian.
      v_E: (12,) commanded ECTS twist [v_a; v_r].
      damping: λ > 0.
      xi: (n,) secondary-criterion velocity.
      null_eps: ε of the projector, ≥ 0 (default: the Moore–Penrose limit
        1e-9, which float32 cannot resolve near a singularity).
      weights: (n,) joint weights W in (0, 1] of a weighted damped least
        squares (the task is realised with less motion of low-weight
        joints); None: W = I (the paper).

    Returns:
      (n,) joint velocities.
    """
    JJt = smallmat.gram(J_E)
    eye = jnp.eye(J_E.shape[0], dtype=J_E.dtype)
    JT = J_E.T
    if weights is None:
        qd_task = smallmat.matmul(JT, smallmat.spd_solve(JJt + damping * eye, v_E))
    else:  # q̇ = W J_Eᵀ (J_E W J_Eᵀ + λI)⁻¹ v_E, as S (J_E S)^# v_E with S = W^½
        s = jnp.sqrt(weights)
        J_s = J_E * s[None, :]
        qd_task = s * smallmat.matmul(
            J_s.T, smallmat.spd_solve(smallmat.gram(J_s) + damping * eye, v_E)
        )
    null_rhs = smallmat.matmul(J_E, xi)
    null = xi - smallmat.matmul(JT, smallmat.spd_solve(JJt + null_eps * eye, null_rhs))
    return qd_task + null


def range_margins(q: Array, q_lo: Array, q_hi: Array) -> tuple[Array, Array]:
    """Per joint: its distance to the nearer limit as a fraction of its range, and
    whether it has finite limits (an unlimited joint's margin is that of a range of
    [−1, 1], to be masked by the caller)."""
    finite = jnp.isfinite(q_lo) & jnp.isfinite(q_hi)
    lo = jnp.where(finite, q_lo, -1.0)
    hi = jnp.where(finite, q_hi, 1.0)
    return jnp.minimum(q - lo, hi - q) / (hi - lo), finite


def limit_weights(q: Array, q_lo: Array, q_hi: Array, width: float) -> Array:
    """Joint weights of the weighted DLS: 1 away from the limits, → 0 at a limit.

    A smoothstep of the distance to the nearer limit over the last ``width``
    (fraction of the range) of each limited joint, floored at 1e-3 so the
    weighted system stays regular; unlimited joints weigh 1.
    """
    margin, finite = range_margins(q, q_lo, q_hi)
    w = jnp.maximum(smoothstep(margin / width), 1e-3)
    return jnp.where(finite, w, 1.0)


def ects_step(
    alpha,
    damping,
    null_gain,
    r1,
    r2,
    J,
    v_E,
    q,
    q_lo,
    q_hi,
    null_eps=NULL_SPACE_EPS,
    limit_width=None,
) -> Array:
    """Joint velocities realising v_E on J_E = L(α) W J, ξ = gain ∇h(q) (see `dls_step`).

    ``limit_width``: if set, the task is weighted by `limit_weights` (joints
    within that fraction of their range from a limit move less).
    """
    J_E = ects_jacobian(alpha, r1, r2, J)
    xi = null_gain * jax.grad(joint_limit_distance)(q, q_lo, q_hi)
    weights = None
    if limit_width is not None:  # a width ≤ 0 (per-trial data) switches the weighting off
        on = jnp.asarray(limit_width) > 0
        width = jnp.where(on, limit_width, 1.0)
        weights = jnp.where(on, limit_weights(q, q_lo, q_hi, width), 1.0)
    return dls_step(J_E, v_E, damping, xi, null_eps, weights)
