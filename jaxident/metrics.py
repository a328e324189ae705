"""Identification errors: the only module besides the plants that reads ground truth."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxident.ects import range_margins
from jaxident.geometry import angle, plane_basis, proj, safe_norm, unit
from jaxident.types import CtrlState, Measurement, Truth

Array = jax.Array


def errors(truth: Truth, state: CtrlState, meas: Measurement) -> dict[str, Array]:
    """θ_t = ∠(t, t̂), θ_k = ∠(k, k̂), ‖p_c − p̂_c‖, its part off the axis k (Sec. V-A)
    and p_c − p̂_c along the joint's axes (t made normal to k, k × t, k) and in the rod
    frame {h_e1} (where p_c is fixed and the filter's prediction (4) keeps p̂_c fixed:
    only the filter's updates change it there); and the error's NEES under the
    covariance Σ the controller reports (docs/ALGORITHM.md §2.9), in 3-D and in
    the plane normal to k̂ (the part of p̂_c the motion depends on)."""
    t_hat = meas.R2 @ state.t_hat_e2
    k_hat = meas.R2 @ state.k_hat_e2
    e = truth.p_c - state.p_hat
    u = unit(proj(truth.k) @ truth.t)
    Sigma = state.unc.Sigma
    B = plane_basis(k_hat)
    e2 = B.T @ e
    return dict(
        theta_t=angle(truth.t, t_hat),
        theta_k=angle(truth.k, k_hat),
        pc_error=safe_norm(e),
        pc_error_perp=safe_norm(proj(truth.k) @ e),
        pc_error_c=jnp.stack([u @ e, jnp.cross(truth.k, u) @ e, truth.k @ e]),
        pc_error_e1=meas.R1.T @ e,
        t_hat=t_hat,
        k_hat=k_hat,
        pc_nees=nees(Sigma, e),
        pc_nees_perp=nees(B.T @ Sigma @ B, e2),
    )


# The smallest semi-axis a region is given [m]: in float32 a Σ contracted by a
# large gain (the paper's rotational runs) rounds to singular, and eᵀΣ⁻¹e to
# inf or NaN, which would make a trial's trace non-finite.
NEES_FLOOR_M = 1e-4


def nees(Sigma: Array, e: Array) -> Array:
    """eᵀ Σ⁻¹ e for a symmetric PSD Σ, its eigenvalues floored at ``NEES_FLOOR_M``².

    Finite for any finite Σ (singular or rounded indefinite) and without
    gradient: a report of the controller's uncertainty, never a loss term.
    """
    S = jax.lax.stop_gradient(0.5 * (Sigma + jnp.swapaxes(Sigma, -1, -2)))
    e = jax.lax.stop_gradient(e)
    lam, V = jnp.linalg.eigh(S)
    z = jnp.swapaxes(V, -1, -2) @ e
    return jnp.sum(z**2 / jnp.maximum(lam, NEES_FLOOR_M**2), -1)


def limit_margin(q: Array, q_lo: Array, q_hi: Array) -> Array:
    """Smallest distance to a joint limit as a fraction of that joint's range.

    0.5 at the middle of every range, 0 at a limit, negative beyond it; 0.5
    when no joint has finite limits (the analytic plant). Not ground truth:
    a robot knows its joint positions and limits.
    """
    m, finite = range_margins(q, q_lo, q_hi)
    return jnp.min(jnp.where(finite, m, 0.5), initial=0.5)
