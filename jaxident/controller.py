"""One control step, plant-agnostic: measure → filter → adapt → ECTS.

Implements docs/ALGORITHM.md §2. The controller sees only a `Measurement`
and its own `CtrlState`; it never sees the ground truth.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxident import adaptive, ects, kalman, kinematics, uncertainty
from jaxident.geometry import safe_norm, smoothstep, unit
from jaxident.scenarios import Scenario, axis_observation, both_dof, select
from jaxident.smallmat import matmul as mm
from jaxident.types import CtrlState, EstimatorInit, Gains, Measurement

Array = jax.Array


def init(meas: Measurement, prior: EstimatorInit) -> CtrlState:
    """Initial controller state: p̂_c = p_e2 and P = I₃ (Sec. V); the priors of §2.9."""
    dtype = meas.p2.dtype
    z = jnp.zeros(3, dtype)
    t_hat, k_hat = prior.t_hat_e2.astype(dtype), prior.k_hat_e2.astype(dtype)
    return CtrlState(
        p_hat=meas.p2,
        P=jnp.eye(3, dtype=dtype),
        t_hat_e2=t_hat,
        k_hat_e2=k_hat,
        int_f_e2=z,
        int_tau_e2=z,
        time=jnp.zeros((), dtype),
        unc=uncertainty.init(prior.pc_std0, prior.angle_bound0, prior.sensor_std, t_hat, k_hat),
    )


def sensor_positions(meas: Measurement) -> Array:
    """Positions of the arms that carry the sensors, row 0 the surface arm."""
    return jnp.stack([meas.p2, meas.p1])[: meas.f.shape[0]]


def force_limit_scale(f: Array, max_force) -> Array:
    """Factor in [0, 1] on the feedforward references near a force limit (§2.6).

    1 while the largest measured force is below 0.6 ``max_force``, then a
    smoothstep down to 0 at 0.9 ``max_force`` (the margin absorbs sensor
    noise and the PI loops' own motion): differentiable, and the PI loops,
    which relieve the force, are not scaled. An infinite limit gives 1.
    """
    limit = jnp.asarray(max_force, f.dtype)
    finite = jnp.isfinite(limit)
    limit = jnp.where(finite, limit, 1.0)
    f_max = jnp.max(safe_norm(f))
    return jnp.where(finite, smoothstep((0.9 * limit - f_max) / (0.3 * limit)), 1.0)


# Where the joint-limit slow-down stops the reference motion: 1 % of the joint's
# range from its limit, ten times the margin counted as a hit (LIMIT_HIT_MARGIN).
LIMIT_STOP_MARGIN = 0.01


def limit_stop_scale(qdot_ff: Array, q: Array, q_lo: Array, q_hi: Array, width) -> Array:
    """Factor in [0, 1] on the feedforward references near a joint limit.

    ``qdot_ff``: the joint velocities the feedforward twist alone would command.
    Each joint that it moves towards its nearer limit contributes a smoothstep of
    its margin (fraction of its range) from 1 at ``width`` down to 0 at
    `LIMIT_STOP_MARGIN`; the factor is the smallest. Joints moved away from their
    limit, joints without limits, and a width ≤ 0 (off) give 1. The feedback (the
    PI loops) is not scaled.
    """
    margin, finite = ects.range_margins(q, q_lo, q_hi)
    # Nearer the upper limit (of a finite range; an unlimited joint is masked below).
    upper = q > 0.5 * (jnp.where(finite, q_lo, 0.0) + jnp.where(finite, q_hi, 0.0))
    toward = jnp.where(upper, qdot_ff > 0, qdot_ff < 0)
    on = jnp.asarray(width) > 0
    w = jnp.where(on, width, 1.0)
    s = smoothstep((margin - LIMIT_STOP_MARGIN) / (w - LIMIT_STOP_MARGIN))
    return jnp.where(on, jnp.min(jnp.where(finite & toward, s, 1.0)), 1.0)


# Below this reference speed (m/s or rad/s) the tracking weight is 0: the law's
# speed is nil there anyway, and the ratio's gradient stays finite.
TRACKING_MIN_SPEED = 1e-6


def tracking_weight(measured: Array, commanded: Array, power) -> Array:
    """Weight max(0, 1 − |1 − measured/commanded|)**power on an adaptive law's
    speed (§2.10): 1 while the joint moves at the commanded speed, 0 while it
    sticks (no motion), lurches (twice the command) or runs backwards.

    ``power`` ≥ 1; a power ≤ 0 gives 1 (the paper's law). NaN-safe: a reference
    below `TRACKING_MIN_SPEED` gives 0 with a zero gradient.
    """
    p = jnp.asarray(power, measured.dtype)
    on = p > 0
    moving = jnp.abs(commanded) > TRACKING_MIN_SPEED
    ratio = jnp.where(moving, measured / jnp.where(moving, commanded, 1.0), 0.0)
    w = jnp.clip(1.0 - jnp.abs(1.0 - ratio), 0.0, 1.0)
    return jnp.where(on, w ** jnp.where(on, p, 1.0), 1.0)


def step(
    gains: Gains, state: CtrlState, meas: Measurement, scenario: Scenario, dt: float
) -> tuple[CtrlState, Array]:
    """Advance the estimators by dt and return the joint-velocity command.

    Args:
      gains: tunable gains.
      state: estimator and PI state.
      meas: what the robot measures now.
      scenario: static flags (translate / rotate) and reference amplitudes.
      dt: control period [s].

    Returns:
      The new state and q̇, shape (n,).
    """
    # Joint location, eqs. (12)-(13); "robust": only the torque about k̂ (§2.8).
    # A static False runs exactly the paper's filter; per-trial flags run one
    # filter whose projector is I where they are off.
    p_s = sensor_positions(meas)
    robust = axis_observation(scenario)
    axis = None if robust is False else unit(mm(meas.R2, state.k_hat_e2))
    A, p_pred, P_pred, y, C, Q_blk = kalman.filter_terms(
        state.p_hat,
        state.P,
        meas.p1,
        meas.v1,
        meas.f,
        meas.tau,
        p_s,
        gains.Q,
        gains.R,
        dt,
        axis,
        robust,
    )
    p_hat, P, K = kalman.update(p_pred, P_pred, y, C, Q_blk, dt, return_gain=True)
    # Its error covariance as run (§2.9): the region the controller reports
    # (a report, never differentiated: tuning's reverse pass skips it).
    Sigma = uncertainty.pc_covariance_step(
        state.unc.Sigma, A, K, C, state.p_hat, p_s, state.unc.sensor_std, dt, axis, robust
    )
    Sigma = jax.lax.stop_gradient(Sigma)

    # References v_d, ω_d: 0.1 Hz sinusoids (Sec. V), slowed near a force limit.
    # In runs of both DOF, ω_d may run at another frequency than v_d (§2.7).
    omega = 2.0 * jnp.pi * scenario.freq_hz
    phase = jnp.sin(omega * state.time)
    both = both_dof(scenario)
    if isinstance(both, bool):  # static flags: the paper's runs reuse v_d's sinusoid as is
        ratio = scenario.w_freq_ratio if both else 1.0
        same = isinstance(ratio, (int, float)) and ratio == 1.0  # (a tuned ratio is traced)
        w_phase = phase if same else jnp.sin(omega * ratio * state.time)
    else:
        ratio = jnp.where(both, scenario.w_freq_ratio, 1.0)
        w_phase = jnp.sin(omega * ratio * state.time)
    if scenario.max_force is not None:
        scale = force_limit_scale(meas.f, scenario.max_force)
        phase, w_phase = phase * scale, w_phase * scale

    def ects_qdot(v_E, null_gain):  # the ECTS step (10)-(11) at this estimate
        return ects.ects_step(
            gains.alpha,
            gains.damping,
            null_gain,
            p_hat - meas.p1,
            p_hat - meas.p2,
            meas.J,
            v_E,
            meas.q,
            meas.q_lo,
            meas.q_hi,
            null_eps=scenario.null_eps,
            limit_width=scenario.limit_width,
        )

    if scenario.limit_stop is not None:  # static None: nothing compiled
        # The feedforward twist alone through the same ECTS step (no null-space
        # term): which joints it drives, and how fast, towards their limits.
        v_ff = jnp.concatenate(
            [
                jnp.zeros(6, meas.f.dtype),
                mm(meas.R2, state.t_hat_e2) * (scenario.v_amp * phase) * scenario.translate,
                mm(meas.R2, state.k_hat_e2) * (scenario.w_amp * w_phase) * scenario.rotate,
            ]
        )
        qdot_ff = ects_qdot(v_ff, 0.0)
        scale = limit_stop_scale(qdot_ff, meas.q, meas.q_lo, meas.q_hi, scenario.limit_stop)
        phase, w_phase = phase * scale, w_phase * scale
    v_d = scenario.v_amp * phase
    w_d = scenario.w_amp * w_phase

    # Surface-sensor wrench in {h_e2}; the torque explained by (9) at the
    # current joint estimate is removed (docs/ALGORITHM.md §2.4).
    R2T = meas.R2.T
    f_e2 = mm(R2T, meas.f[0])
    tau_e2 = mm(R2T, meas.tau[0])
    t_hat, k_hat = state.t_hat_e2, state.k_hat_e2
    n_hat = unit(jnp.cross(t_hat, k_hat))
    f_err = f_e2 - gains.f_d * n_hat
    r2_hat_e2 = mm(R2T, p_hat - meas.p2)
    tau_err = tau_e2 - jnp.cross(r2_hat_e2, f_e2)

    # PI loops and references, eqs. (14), (15), (17).
    v_f = adaptive.pi_feedback(f_err, state.int_f_e2, gains.alpha_f, gains.beta_f)
    w_tau = adaptive.pi_feedback(tau_err, state.int_tau_e2, gains.alpha_tau, gains.beta_tau)
    v_ref = adaptive.reference(t_hat, v_d, v_f)
    w_ref = adaptive.reference(k_hat, w_d, w_tau)

    # The speeds the adaptive laws (16), (18) read: the paper's v_d, ω_d, or
    # weighted by how well the joint executes the reference (§2.10).
    v_law, w_law = v_d, w_d
    if scenario.tracking_power is not None:  # static None: the paper's laws
        v_m = mm(
            R2T, kinematics.sliding_velocity(p_hat - meas.p1, p_hat - meas.p2, meas.v1, meas.v2)
        )
        w_m = mm(R2T, kinematics.relative_angular_velocity(meas.v1, meas.v2))
        v_law = v_d * tracking_weight(jnp.dot(t_hat, v_m), v_d, scenario.tracking_power)
        w_law = w_d * tracking_weight(jnp.dot(k_hat, w_m), w_d, scenario.tracking_power)

    # Adaptive laws (16), (18) and the integrators, for what is commanded.
    zero3 = jnp.zeros(3, f_e2.dtype)
    new_t, int_f, v_s = select(
        scenario.translate,
        lambda: (
            adaptive.adapt(t_hat, v_law, v_f, gains.gamma_t, dt),
            adaptive.integrate(state.int_f_e2, t_hat, f_err, dt),
            mm(meas.R2, v_ref),
        ),
        # Rotation only: the force loop (15) with v_d = 0 if asked for, t̂ fixed.
        lambda: select(
            scenario.rotation_force_loop,
            lambda: (
                t_hat,
                adaptive.integrate(state.int_f_e2, t_hat, f_err, dt),
                mm(meas.R2, adaptive.reference(t_hat, jnp.zeros_like(v_d), v_f)),
            ),
            lambda: (t_hat, state.int_f_e2, zero3),
        ),
    )
    new_k, int_tau, w_r = select(
        scenario.rotate,
        lambda: (
            adaptive.adapt(k_hat, w_law, w_tau, gains.gamma_k, dt),
            adaptive.integrate(state.int_tau_e2, k_hat, tau_err, dt),
            mm(meas.R2, w_ref),
        ),
        lambda: (k_hat, state.int_tau_e2, zero3),
    )

    # ECTS: hold the object (v_a = 0) and realise the relative twist, (10)-(11).
    v_E = jnp.concatenate([jnp.zeros(6, f_e2.dtype), v_s, w_r])
    qdot = ects_qdot(v_E, gains.null_gain)
    # Marks for the bounds on θ_t, θ_k at the end of each excitation period (§2.9).
    period = uncertainty.excitation_period(scenario.freq_hz, both)
    now, half = state.time + dt, 0.5 * dt  # a period ends when the new time crosses k·T
    period_end = (now > half) & (
        jnp.floor((now + half) / period) > jnp.floor((now - half) / period)
    )
    unc = uncertainty.mark_step(state.unc._replace(Sigma=Sigma), new_t, new_k, now, period_end)
    new_state = CtrlState(p_hat, P, new_t, new_k, int_f, int_tau, now, unc)
    return new_state, qdot


def angle_bounds(state: CtrlState, scenario: Scenario) -> Array:
    """The controller's 95 % bounds on θ_t, θ_k at ``state.time``, shape (2,) (§2.9)."""
    period = uncertainty.excitation_period(scenario.freq_hz, both_dof(scenario))
    return uncertainty.angle_bound(state.unc, state.time, period)
