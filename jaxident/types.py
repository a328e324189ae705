"""The pytrees that flow through a rollout.

Conventions (the paper's notation, docs/ALGORITHM.md): index 1 is the **rod** arm, index 2 the
**surface** arm; twists are ``[linear; angular]``; every vector is in the world
frame unless its name ends in ``_e2`` (written in the surface end-effector
frame {h_e2}, where the object's DOF are constant).

Ground truth (``ObjectParams``) is read only by the plants and by
``metrics.py``; the controller sees ``Measurement`` and ``EstimatorInit``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxident.physics import PhysicsParams

Array = jax.Array


class Gains(NamedTuple):
    """Everything gain tuning may differentiate (defaults: the paper's Sec. V values).

    The paper's names are kept: ``Q`` is the covariance of the *observation*
    noise and ``R`` that of the *process* noise, swapped with respect to the
    usual textbook names.
    """

    gamma_t: Array  # shape=(), adaptation gain of t̂, eq. (16)
    gamma_k: Array  # shape=(), adaptation gain of k̂, eq. (18)
    alpha_f: Array  # shape=(), proportional force gain, eq. (15)
    beta_f: Array  # shape=(), integral force gain, eq. (15)
    alpha_tau: Array  # shape=(), proportional torque gain, eq. (17)
    beta_tau: Array  # shape=(), integral torque gain, eq. (17)
    Q: Array  # shape=(3, 3), observation-noise covariance per sensor, eq. (13)
    R: Array  # shape=(3, 3), process-noise covariance, eq. (13)
    alpha: Array  # shape=(), ECTS linking number in [0, 1], eq. (10)
    f_d: Array  # shape=(), desired contact force along n̂ [N], eq. (15)
    damping: Array  # shape=(), λ of the damped least squares, Sec. IV-C
    null_gain: Array  # shape=(), gain of the null-space gradient ξ; 0 disables it


def paper_gains(dtype=jnp.float32) -> Gains:
    """The gains of the paper's experiments (Sec. V), f_d = 2 N and λ = 1e-4."""
    s = lambda x: jnp.asarray(x, dtype)
    eye = jnp.eye(3, dtype=dtype)
    return Gains(
        gamma_t=s(1000.0),
        gamma_k=s(100.0),
        alpha_f=s(0.015),
        beta_f=s(0.03),
        alpha_tau=s(0.5),
        beta_tau=s(0.25),
        Q=250.0 * eye,
        R=0.01 * eye,
        alpha=s(0.5),
        f_d=s(2.0),
        damping=s(1e-4),
        null_gain=s(1.0),
    )


class ObjectParams(NamedTuple):
    """Ground truth of one articulated object and its grasps (plant only)."""

    r1_e1: Array  # shape=(3,), joint location p_c − p_e1 in the rod frame {h_e1}
    r2_e2: Array  # shape=(3,), initial p_c − p_e2 in the surface frame {h_e2}
    t_e2: Array  # shape=(3,), unit translational DOF in {h_e2}
    k_e2: Array  # shape=(3,), unit rotational DOF in {h_e2}


class EstimatorInit(NamedTuple):
    """What the robot believes at t = 0 (the controller's only prior)."""

    t_hat_e2: Array  # shape=(3,), unit initial estimate of t in {h_e2}
    k_hat_e2: Array  # shape=(3,), unit initial estimate of k in {h_e2}
    pc_std0: Array  # shape=(), prior std per axis of p̂_c = p_e2 [m] (docs/ALGORITHM.md §2.9)
    angle_bound0: Array  # shape=(), prior 95 % bound on the initial θ_t and θ_k [rad]
    sensor_std: (
        Array  # shape=(2,), the sensor's datasheet noise per sample: force [N], torque [N m]
    )


class TrialParams(NamedTuple):
    """One randomized trial: object, grasp poses, initial estimates, physics, noise."""

    obj: ObjectParams
    init: EstimatorInit
    p_e2: Array  # shape=(3,), initial surface end-effector position
    R_e2: Array  # shape=(3, 3), initial surface end-effector orientation
    R_e1: Array  # shape=(3, 3), initial rod end-effector orientation
    sensor_bias: Array  # shape=(2, 6), constant [f, τ] bias of each sensor
    key: Array  # shape=(2,), uint32 PRNG key for the sensor noise
    physics: PhysicsParams  # friction, compliance, noise levels, … (plant only)


class Measurement(NamedTuple):
    """What a robot measures at one control step (world frame).

    ``f`` and ``tau`` hold one row per wrist force/torque sensor: row 0 is
    the surface arm (the only one in the paper's experiments), row 1 the rod
    arm when a second sensor is fitted. The wrench is the one the end-effector
    exerts *on* the object, so that pushing into a constraint raises the force
    along the push (the sign the force loop (15) needs to be stable).
    """

    p1: Array  # shape=(3,), rod end-effector position
    R1: Array  # shape=(3, 3), rod end-effector orientation
    v1: Array  # shape=(6,), rod end-effector twist
    p2: Array  # shape=(3,), surface end-effector position
    R2: Array  # shape=(3, 3), surface end-effector orientation
    v2: Array  # shape=(6,), surface end-effector twist
    J: Array  # shape=(12, n), diag{J1, J2}: q̇ ↦ [v1; v2], eq. (11)
    q: Array  # shape=(n,), joint positions
    q_lo: Array  # shape=(n,), lower joint limits (−inf where none)
    q_hi: Array  # shape=(n,), upper joint limits (+inf where none)
    f: Array  # shape=(S, 3), forces at the sensors (row 0: surface arm)
    tau: Array  # shape=(S, 3), torques at the sensors (row 0: surface arm)


class Uncertainty(NamedTuple):
    """The controller's account of its own errors (part of `CtrlState`, `jaxident.uncertainty`)."""

    Sigma: Array  # shape=(3, 3), covariance of p_c − p̂_c for the filter as run [m²]
    marks: Array  # shape=(3, 2, 3), t̂ and k̂ in {h_e2} at the last three period ends (oldest first)
    periods: Array  # shape=(), excitation periods completed
    mark_time: Array  # shape=(), when the last period ended [s]
    sensor_std: Array  # shape=(2,), datasheet noise per sample: force [N], torque [N m]
    angle_bound0: Array  # shape=(), the prior bound [rad]


class CtrlState(NamedTuple):
    """Estimator and PI-loop state of the controller."""

    p_hat: Array  # shape=(3,), joint-location estimate p̂_c, eq. (13)
    P: Array  # shape=(3, 3), Riccati covariance, eq. (13)
    t_hat_e2: Array  # shape=(3,), unit estimate of t in {h_e2}, eq. (16)
    k_hat_e2: Array  # shape=(3,), unit estimate of k in {h_e2}, eq. (18)
    int_f_e2: Array  # shape=(3,), ∫ P̄(t̂) f̃ dτ of eq. (15)
    int_tau_e2: Array  # shape=(3,), ∫ P̄(k̂) τ̃ dτ of eq. (17)
    time: Array  # shape=(), seconds since the start of the trial
    unc: Uncertainty  # the region of p̂_c and the bounds on t̂, k̂ (docs/ALGORITHM.md §2.9)


class Truth(NamedTuple):
    """Ground truth at one instant, world frame (metrics only)."""

    p_c: Array  # shape=(3,), joint location
    t: Array  # shape=(3,), translational DOF
    k: Array  # shape=(3,), rotational DOF


class Trace(NamedTuple):
    """One recorded (decimated) sample of a rollout."""

    time: Array  # shape=()
    theta_t: Array  # shape=(), angle between t and t̂ [rad]
    theta_k: Array  # shape=(), angle between k and k̂ [rad]
    pc_error: Array  # shape=(), ‖p_c − p̂_c‖ [m]
    pc_error_perp: Array  # shape=(), ‖P̄(k)(p_c − p̂_c)‖, off the rotation axis [m]
    pc_error_c: Array  # shape=(3,), p_c − p̂_c along (t, k × t, k), the joint's own axes [m]
    pc_error_e1: Array  # shape=(3,), p_c − p̂_c in the rod frame {h_e1}, where both move rigidly [m]
    t_hat: Array  # shape=(3,), world frame
    k_hat: Array  # shape=(3,), world frame
    p_hat: Array  # shape=(3,)
    f: Array  # shape=(S, 3), measured force
    tau: Array  # shape=(S, 3), measured torque
    force_peak: Array  # shape=(), max ‖f‖ over the samples since the last record
    qdot_peak: Array  # shape=(), max ‖q̇‖_∞ over the samples since the last record
    limit_margin: Array  # shape=(), min of metrics.limit_margin since the last record
    pc_cov: Array  # shape=(3, 3), Σ: the covariance the controller reports for p_c − p̂_c [m²]
    pc_radius: Array  # shape=(), largest semi-axis of Σ's 95 % ellipsoid [m]
    pc_nees: Array  # shape=(), (p_c − p̂_c)ᵀ Σ⁻¹ (p_c − p̂_c): inside the region if ≤ χ²₃(0.95)
    pc_nees_perp: Array  # shape=(), the same in the plane normal to k̂: inside if ≤ χ²₂(0.95)
    theta_t_bound: Array  # shape=(), the controller's 95 % bound on θ_t [rad]
    theta_k_bound: Array  # shape=(), the controller's 95 % bound on θ_k [rad]
