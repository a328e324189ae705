"""How sure the controller is: a 95 % region for p̂_c and 95 % bounds on θ_t, θ_k.

docs/ALGORITHM.md §2.9. Nothing here reads ground truth. The region of p̂_c
is the covariance Σ of the error of the filter (13) *as run* (its own gain,
the sensor's datasheet noise); the paper's P is a gain schedule, not an
uncertainty (docs/STUDIES.md §4). The bounds on t̂ and k̂ come from how far
each estimate still moves: the adaptive laws (16), (18) converge
geometrically period by period of the reference, so the angle still to go
is extrapolated from the last two periods' steps.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax.scipy.linalg import block_diag

from jaxident import kalman
from jaxident.geometry import angle, skew
from jaxident.smallmat import gram
from jaxident.smallmat import matmul as mm
from jaxident.stats import CHI2_3_95
from jaxident.types import Uncertainty

Array = jax.Array


# The robot's datasheet and priors (`EstimatorInit` defaults).
SENSOR_STD = (0.3, 0.02)  # white noise per sample of the nominal sensor: force [N], torque [N m]
# Prior std per axis of the initial guess p̂_c = p_e2: the nominal surface
# grasp offset |r2| = 0.15 m spread over three axes, 0.15 / √3.
PC_STD0_M = 0.0866
# Prior bound on the initial angle errors of t̂ and k̂: the adaptive laws
# converge for errors below π/2 (Sec. IV-C); a robot that knows its initial
# guesses better states a smaller bound.
ANGLE_BOUND0 = math.pi / 4
# The bound is this factor times the extrapolated angle still to go (§2.9).
TAIL_FACTOR = 1.5
# A step ratio of consecutive periods at or above this is "not converging":
# the bound falls back to the prior.
RATIO_MAX = 0.9


def init(p_std0, angle_bound0, sensor_std, t_hat_e2: Array, k_hat_e2: Array) -> Uncertainty:
    """The prior: Σ = p_std0² I₃, the initial guesses as marks, no period completed."""
    dtype = t_hat_e2.dtype
    axes = jnp.stack([t_hat_e2, k_hat_e2])
    return Uncertainty(
        Sigma=jnp.asarray(p_std0, dtype) ** 2 * jnp.eye(3, dtype=dtype),
        marks=jnp.stack([axes, axes, axes]),
        periods=jnp.zeros((), dtype),
        mark_time=jnp.zeros((), dtype),
        sensor_std=jnp.asarray(sensor_std, dtype),
        angle_bound0=jnp.asarray(angle_bound0, dtype),
    )


def residual_covariance(r: Array, sigma_f, sigma_tau) -> Array:
    """Covariance of one sensor's residual y − C p_c of (12), per sample.

    With f̃ = f + n_f and τ̃ = τ + n_τ, y − C p_c = n_τ + S(r) n_f for the
    lever r = p_c − p_s, so its covariance is σ_τ² I + σ_f² S(r) S(r)ᵀ;
    evaluated at the estimate r̂ = p̂_c − p_s.
    """
    Sr = skew(r)
    return sigma_tau**2 * jnp.eye(3, dtype=r.dtype) + sigma_f**2 * gram(Sr)


def pc_covariance_step(Sigma, A, K, C, p_hat, p_s, sensor_std, dt, axis=None, axis_on=True):
    """Σ one control period on: the filter's own gain, the datasheet noise (§2.9).

    Args:
      Sigma: (3, 3) before the period.
      A, C: the filter's terms of this period (`kalman.filter_terms`);
        K: the gain it applied (`kalman.update`).
      p_hat: (3,) the estimate before the period (where the levers are taken).
      p_s: (S, 3) sensor-arm positions; sensor_std: (2,) σ_f, σ_τ per sample.
      dt: control period.
      axis, axis_on: as for `kalman.filter_step` (the rows kept by
        ``--observation robust``; the noise is projected alike).
    """
    n_s = p_s.shape[0]
    noise = block_diag(
        *[residual_covariance(p_hat - p_s[i], sensor_std[0], sensor_std[1]) for i in range(n_s)]
    )
    if axis is not None:
        Pi = kalman.axis_projector(axis, n_s, axis_on)
        noise = mm(mm(Pi, noise), Pi)
    zero = jnp.zeros((3, 3), Sigma.dtype)
    return kalman.error_covariance_step(Sigma, A, K, C, noise * dt, zero, dt)


def mark_step(unc: Uncertainty, t_hat_e2: Array, k_hat_e2: Array, time, period_end) -> Uncertainty:
    """Keep t̂, k̂ at the last three period ends (the only per-step work of the bounds).

    Args:
      unc: the state before this control period.
      t_hat_e2, k_hat_e2: the estimates after it.
      time: the time at the end of this control period [s].
      period_end: whether a period ends with this control period (a traced bool).
    """
    now = jax.lax.stop_gradient(jnp.stack([t_hat_e2, k_hat_e2]))[None]  # a report
    marks = jnp.where(period_end, jnp.concatenate([unc.marks[1:], now]), unc.marks)
    periods = unc.periods + jnp.where(period_end, 1.0, 0.0).astype(unc.periods.dtype)
    mark_time = jnp.where(period_end, jnp.asarray(time, unc.mark_time.dtype), unc.mark_time)
    return unc._replace(marks=marks, periods=periods, mark_time=mark_time)


def angle_bound(unc: Uncertainty, time, period) -> Array:
    """The 95 % bounds on θ_t, θ_k at ``time``, shape (2,) [rad] (§2.9).

    With d₁ the angle an estimate moved over the last completed period and
    d₀ the one before, a geometric convergence at ratio r = d₁/d₀ per period
    has d₁ r / (1 − r) still to go from the last period end, shrinking by r
    per period since. The bound is ``TAIL_FACTOR`` times that path, at most
    the prior; the prior itself while fewer than two periods are complete or
    r ≥ ``RATIO_MAX`` (not converging). An estimate that does not move (a
    DOF the run does not estimate) gets 0. Evaluated where it is reported,
    not per control period; a report, never a loss term (no gradient).

    Args:
      unc: the controller's state at ``time`` (`mark_step` kept its marks).
      time: [s]; period: the excitation period [s] (`excitation_period`).
    """
    older, old, newer = jax.lax.stop_gradient(unc.marks)
    d1 = angle(newer, old)
    d0 = angle(old, older)
    moving = d0 > 1e-7
    r = jnp.where(moving, d1 / jnp.where(moving, d0, 1.0), 0.0)
    informed = (unc.periods >= 2.0) & (r < RATIO_MAX)
    r = jnp.minimum(r, RATIO_MAX)
    tail = d1 * r / (1.0 - r)
    decay = r ** ((time - unc.mark_time) / period)
    path = TAIL_FACTOR * tail * decay
    b0 = jax.lax.stop_gradient(unc.angle_bound0)
    return jnp.where(informed, jnp.minimum(path, b0), b0)


def excitation_period(freq_hz, both) -> Array:
    """The period over which the bounds compare steps [s].

    Half the reference period in one-DOF runs (v_d² and ω_d² repeat every
    half period), the whole v_d period in runs of both DOF (over which the
    rotation's disturbance (19) of the force loop averages out, §2.7).
    """
    return jnp.where(both, 1.0, 0.5) / freq_hz


def region_radius(Sigma: Array, chi2=CHI2_3_95) -> Array:
    """The largest semi-axis √(χ² λ_max(Σ)) of the 95 % ellipsoid [m] (a size for plots)."""
    S = jax.lax.stop_gradient(0.5 * (Sigma + Sigma.T))  # reported, never a loss term
    return jnp.sqrt(chi2 * jnp.max(jnp.linalg.eigvalsh(S)))
