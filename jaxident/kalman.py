"""Joint-location estimation by a Kalman–Bucy filter, Sec. IV-B, eqs. (12)–(13).

The paper's names are kept: ``Q`` is the covariance of the *observation*
noise and ``R`` that of the *process* noise (swapped w.r.t. most textbooks).
The Riccati flow is integrated by a predict/update splitting (docs/ALGORITHM.md
§2) that keeps P symmetric positive definite for any step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.linalg import block_diag

from jaxident import smallmat
from jaxident.geometry import skew
from jaxident.smallmat import matmul as mm

Array = jax.Array


def process_model(p1: Array, v1: Array) -> tuple[Array, Array, Array]:
    """A = S(ω_e1), B = I₃, c = −S(ω_e1) p_e1 of ṗ_c = A p_c + B ṗ_e1 + c, eq. (4)."""
    A = skew(v1[3:])
    return A, jnp.eye(3, dtype=p1.dtype), -A @ p1


def observation_model(f: Array, tau: Array, p_s: Array) -> tuple[Array, Array]:
    """y = C p_c from τ = −S(f) r at each sensor, eq. (12).

    Args:
      f, tau: (S, 3) wrench at each sensor.
      p_s: (S, 3) positions of the end-effectors carrying the sensors.

    Returns:
      y: (3S,), C: (3S, 3).
    """
    y = tau - jnp.cross(f, p_s)  # τ − S(f) p_s
    return y.reshape(-1), (-skew(f)).reshape(-1, 3)


def axis_projector(k: Array, n_sensors: int, on=True) -> Array:
    """blockdiag(k kᵀ, …) over the sensors' rows of (12), or I where ``on`` is False."""
    Pk = jnp.where(on, jnp.outer(k, k), jnp.eye(3, dtype=k.dtype))
    return block_diag(*([Pk] * n_sensors))


def axis_observation(
    y: Array, C: Array, Q_blk: Array, k: Array, on=True
) -> tuple[Array, Array, Array]:
    """Only the torque about the hinge axis k of each sensor's rows of (12).

    A hinge transmits no torque about its free axis k, whatever it transmits
    normal to k (a line contact's couple, its own reaction): kᵀτ = kᵀ(r × f)
    holds when the three rows of (12) do not (docs/ALGORITHM.md §2.8). Each
    sensor's three rows are projected on k, y ← k kᵀ y and C ← k kᵀ C, so
    the shapes stay those of the paper's model; the rows normal to k get
    the noise covariance kᵀQk with zero innovation and zero C, which makes
    the Kalman gain exactly the scalar update on kᵀy alone.

    Args:
      y: (3S,), C: (3S, 3), Q_blk: (3S, 3S) from `observation_model` and
        blockdiag(Q, …).
      k: (3,) unit hinge axis (world frame), e.g. the estimate k̂.
      on: a traced bool (one per trial in a mixed batch): False gives back
        y, C and Q_blk exactly (the projector is I), so a batch that mixes
        the two models runs one filter, not both.
    """
    S = y.shape[0] // 3
    Pi = axis_projector(k, S, on)
    rest = jnp.eye(3 * S, dtype=y.dtype) - Pi
    q = jnp.sum(mm(Q_blk[:3, :3], k) * k)
    return mm(Pi, y), mm(Pi, C), mm(mm(Pi, Q_blk), Pi) + q * rest


def riccati_rhs(P: Array, A: Array, C: Array, Q: Array, R: Array) -> Array:
    """Ṗ = A P + P Aᵀ + R − P Cᵀ Q⁻¹ C P, the Riccati flow of eq. (13)."""
    return A @ P + P @ A.T + R - P @ C.T @ jnp.linalg.solve(Q, C @ P)


def predict(p_hat: Array, P: Array, A: Array, b: Array, R: Array, dt) -> tuple[Array, Array]:
    """Propagate p̂ by ṗ = A p + b and P by A P + P Aᵀ + R over dt (first order)."""
    Phi = jnp.eye(3, dtype=P.dtype) + dt * A
    return p_hat + dt * (mm(A, p_hat) + b), mm(mm(Phi, P), Phi.T) + dt * R


def gain(P_pred: Array, C: Array, Qd: Array) -> Array:
    """The discrete Kalman gain P Cᵀ (C P Cᵀ + Qd)⁻¹ of one update (S and P symmetric)."""
    CP = mm(C, P_pred)
    return smallmat.spd_solve(mm(CP, C.T) + Qd, CP).T


def update(p_pred: Array, P_pred: Array, y: Array, C: Array, Q_blk: Array, dt, return_gain=False):
    """Correct with y = C p over dt: the innovation term K (y − C p̂) of eq. (13).

    The continuous gain K = P Cᵀ Q⁻¹ integrated over dt is the discrete
    Kalman gain with observation covariance Q/dt; the Joseph form keeps P SPD.
    Returns (p̂, P), and K too if ``return_gain``.
    """
    Qd = Q_blk / dt
    K = gain(P_pred, C, Qd)
    p_new = p_pred + mm(K, y - mm(C, p_pred))
    IKC = jnp.eye(3, dtype=P_pred.dtype) - mm(K, C)
    P_new = mm(mm(IKC, P_pred), IKC.T) + mm(mm(K, Qd), K.T)
    P_new = 0.5 * (P_new + P_new.T)
    return (p_new, P_new, K) if return_gain else (p_new, P_new)


def filter_step(
    p_hat, P, p1, v1, f, tau, p_s, Q, R, dt, axis=None, axis_on=True
) -> tuple[Array, Array]:
    """One control period of the joint-location filter (13).

    Args:
      p_hat, P: estimate (3,) and covariance (3, 3).
      p1, v1: rod end-effector position (3,) and twist (6,).
      f, tau, p_s: (S, 3) sensor wrenches and sensor-arm positions.
      Q: (3, 3) observation covariance per sensor; R: (3, 3) process covariance.
      dt: control period.
      axis: None for the paper's observation (12); a (3,) unit hinge axis for
        the torque-free row only (`axis_observation`, ``--observation robust``).
      axis_on: with ``axis``, whether to use it (a traced bool in mixed batches).
    """
    terms = filter_terms(p_hat, P, p1, v1, f, tau, p_s, Q, R, dt, axis, axis_on)
    _, p_pred, P_pred, y, C, Q_blk = terms
    return update(p_pred, P_pred, y, C, Q_blk, dt)


def filter_terms(p_hat, P, p1, v1, f, tau, p_s, Q, R, dt, axis=None, axis_on=True):
    """What `filter_step` updates with: A, the prediction (p̂, P), y, C and blockdiag(Q, …).

    For evaluations that need the filter's gain (`gain(P_pred, C, Q_blk / dt)`).
    """
    A, B, c = process_model(p1, v1)
    p_pred, P_pred = predict(p_hat, P, A, B @ v1[:3] + c, R, dt)
    y, C = observation_model(f, tau, p_s)
    Q_blk = block_diag(*([Q] * f.shape[0]))
    if axis is not None:
        y, C, Q_blk = axis_observation(y, C, Q_blk, axis, axis_on)
    return A, p_pred, P_pred, y, C, Q_blk


def error_covariance_step(Sigma, A, K, C, Q_true, R_true, dt) -> Array:
    """One period of the covariance of p_c − p̂_c for the filter as run (its own gain K).

    P of (13) is the error covariance only if Q and R are the true noise
    intensities; the paper's Q = 250 I is many orders above a real sensor's,
    which makes P a gain schedule, not an uncertainty. For any gain the error
    e = p_c − p̂_c obeys, per period, e ← (I − K C)(Φ e + w) − K v with
    Φ = I + dt A, w ~ N(0, dt R_true), v ~ N(0, Q_true / dt), so its covariance
    propagates by this Lyapunov step (docs/STUDIES.md §4).

    Args:
      Sigma: (3, 3) covariance of the error before the period.
      A: (3, 3) process matrix of (4); K: (3, m) the gain the filter applied;
      C: (m, 3) its observation matrix; Q_true: (m, m) and R_true: (3, 3) the
        true observation and process noise intensities; dt: control period.
    """
    Phi = jnp.eye(3, dtype=Sigma.dtype) + dt * A
    IKC = jnp.eye(3, dtype=Sigma.dtype) - mm(K, C)
    S = mm(mm(Phi, Sigma), Phi.T) + dt * R_true
    out = mm(mm(IKC, S), IKC.T) + mm(mm(K, Q_true / dt), K.T)
    return 0.5 * (out + out.T)
