"""Independent NumPy reference of the jaxident algorithm.

Written from ``docs/ALGORITHM.md`` and the paper's equations (1)–(18), not
from the JAX code, so that the tests can compare the two. Every function is
vectorised over arbitrary leading batch axes ``...`` and works in float64 with
plain NumPy.

Conventions: index 1 is the rod arm, 2 the surface arm; twists are
``[linear; angular]``; vectors are world-frame unless suffixed ``_e2``.
The paper's names of the covariances are kept: ``Q`` is the *observation*
noise covariance and ``R`` the *process* noise covariance (swapped with
respect to the usual textbook names).

Structures are plain dicts keyed by the field names of ``jaxident.types``
(``Gains``, ``CtrlState``, ``Measurement``, ``ObjectParams``).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "skew",
    "proj",
    "unit",
    "angle",
    "G_matrix",
    "sliding_velocity",
    "relative_angular_velocity",
    "c_frame",
    "L_matrix",
    "W_matrix",
    "ects_jacobian",
    "dls_step",
    "joint_limit_gradient",
    "kalman_predict",
    "kalman_update",
    "pc_covariance_step",
    "mark_step",
    "angle_bound",
    "riccati_rhs",
    "rodrigues",
    "backlash",
    "controller_init",
    "controller_step",
    "plant_reset",
    "plant_measure",
    "plant_step",
    "plant_truth",
    "closed_loop",
]

_EPS_NULL = 1e-9


# ----------------------------------------------------------------------------
# Small helpers
# ----------------------------------------------------------------------------


def _f64(x):
    return np.asarray(x, dtype=np.float64)


def _mv(M, v):
    """Batched matrix-vector product ``M @ v`` over leading axes."""
    return (M @ v[..., None])[..., 0]


def _T(M):
    """Batched transpose of the last two axes."""
    return np.swapaxes(M, -1, -2)


def _s(x):
    """A batched scalar as a column that broadcasts against (..., 3)."""
    return _f64(x)[..., None]


def _eye(n, batch_shape=()):
    return np.broadcast_to(np.eye(n), tuple(batch_shape) + (n, n)).copy()


def _blocks(rows):
    """Assemble a batched block matrix from a list of lists of (..., m, n) blocks."""
    return np.concatenate([np.concatenate(r, axis=-1) for r in rows], axis=-2)


# ----------------------------------------------------------------------------
# Formulas
# ----------------------------------------------------------------------------


def skew(a):
    """Skew-symmetric matrix S(a) with S(a) b = a × b (Notation).

    Args:
        a: (..., 3) vectors.

    Returns:
        (..., 3, 3) matrices.
    """
    a = _f64(a)
    x, y, z = a[..., 0], a[..., 1], a[..., 2]
    o = np.zeros_like(x)
    return np.stack(
        [np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)], -2
    )


def proj(a):
    """Projector P̄(a) = I₃ − a aᵀ onto the complement of a unit vector (eq. (8)).

    Args:
        a: (..., 3) unit vectors.

    Returns:
        (..., 3, 3) projectors.
    """
    a = _f64(a)
    return np.eye(3) - a[..., :, None] * a[..., None, :]


def unit(a):
    """a / ‖a‖ along the last axis; a zero vector maps to zero.

    Args:
        a: (..., d) vectors.

    Returns:
        (..., d) unit vectors.
    """
    a = _f64(a)
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    return a / np.where(n > 0.0, n, 1.0)


def angle(a, b):
    """Angle θ(a, b) = atan2(‖a × b‖, a·b) between 3-vectors (metrics, Sec. V).

    Args:
        a, b: (..., 3) vectors.

    Returns:
        (...) angles in [0, π].
    """
    a, b = _f64(a), _f64(b)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def G_matrix(r1, r2):
    """Relative-twist matrix G of eq. (7): v_r = G [v1; v2].

    Args:
        r1, r2: (..., 3) virtual sticks r_i = p_c − p_ei, eq. (1).

    Returns:
        (..., 6, 12) with G = [[−I, S(r1), I, −S(r2)], [0, −I, 0, I]].
    """
    r1, r2 = _f64(r1), _f64(r2)
    batch = np.broadcast_shapes(r1.shape[:-1], r2.shape[:-1])
    I = _eye(3, batch)
    Z = np.zeros_like(I)
    S1 = np.broadcast_to(skew(r1), I.shape)
    S2 = np.broadcast_to(skew(r2), I.shape)
    return _blocks([[-I, S1, I, -S2], [Z, -I, Z, I]])


def sliding_velocity(r1, r2, v1, v2):
    """Sliding velocity v_s = S(r1) ω1 − S(r2) ω2 − ṗ1 + ṗ2, eq. (5).

    Args:
        r1, r2: (..., 3) virtual sticks.
        v1, v2: (..., 6) end-effector twists [ṗ; ω].

    Returns:
        (..., 3) sliding velocity.
    """
    r1, r2, v1, v2 = map(_f64, (r1, r2, v1, v2))
    return np.cross(r1, v1[..., 3:]) - np.cross(r2, v2[..., 3:]) - v1[..., :3] + v2[..., :3]


def relative_angular_velocity(v1, v2):
    """Relative angular velocity ω_r = ω_e2 − ω_e1, eq. (6).

    Args:
        v1, v2: (..., 6) end-effector twists.

    Returns:
        (..., 3).
    """
    return _f64(v2)[..., 3:] - _f64(v1)[..., 3:]


def c_frame(t, k):
    """C-frame of Remark 2: R_c2 = [t, n × t, n], n = unit(t × k).

    ``t`` is normalised first; ``k`` need not be orthogonal to ``t`` (only not
    collinear), and the result is orthonormal with its third column n.

    Args:
        t, k: (..., 3) translational and rotational DOF directions.

    Returns:
        (..., 3, 3) rotation whose columns are t, n × t, n.
    """
    t = unit(t)
    n = unit(np.cross(t, _f64(k)))
    return np.stack([t, np.cross(n, t), n], axis=-1)


def L_matrix(alpha):
    """ECTS linking matrix L(α) = [[α I₆, (1−α) I₆], [−I₆, I₆]], eq. (10).

    Args:
        alpha: (...) linking number(s).

    Returns:
        (..., 12, 12).
    """
    a = _f64(alpha)[..., None, None]
    I = np.eye(6)
    top = np.concatenate(np.broadcast_arrays(a * I, (1.0 - a) * I), axis=-1)
    bot = np.broadcast_to(np.concatenate([-I, I], axis=-1), top.shape)
    return np.concatenate([top, bot], axis=-2)


def W_matrix(r1, r2):
    """W = diag(W1, W2), W_i = [[I, −S(r_i)], [0, I]], eq. (10).

    Args:
        r1, r2: (..., 3) virtual sticks.

    Returns:
        (..., 12, 12).
    """
    r1, r2 = _f64(r1), _f64(r2)
    batch = np.broadcast_shapes(r1.shape[:-1], r2.shape[:-1])
    I = _eye(3, batch)
    Z = np.zeros_like(I)
    S1 = np.broadcast_to(skew(r1), I.shape)
    S2 = np.broadcast_to(skew(r2), I.shape)
    return _blocks([[I, -S1, Z, Z], [Z, I, Z, Z], [Z, Z, I, -S2], [Z, Z, Z, I]])


def ects_jacobian(alpha, r1, r2, J):
    """ECTS Jacobian J_E = L(α) W J, eq. (11).

    Args:
        alpha: (...) linking number.
        r1, r2: (..., 3) virtual sticks.
        J: (..., 12, n) block-diagonal arm Jacobian.

    Returns:
        (..., 12, n).
    """
    return L_matrix(alpha) @ W_matrix(r1, r2) @ _f64(J)


def limit_weights(q, q_lo, q_hi, width):
    """Joint weights of the safe loop (ALGORITHM.md §2, step 8): smoothstep of the
    margin over the last ``width`` of each range, floored at 1e-3; 1 where unlimited."""
    q, q_lo, q_hi = _f64(q), _f64(q_lo), _f64(q_hi)
    w = np.ones(np.broadcast_shapes(q.shape, q_lo.shape))
    lim = np.broadcast_to(np.isfinite(q_lo) & np.isfinite(q_hi), w.shape)
    with np.errstate(invalid="ignore"):
        margin = np.minimum(q - q_lo, q_hi - q) / (q_hi - q_lo)
    x = np.clip(np.broadcast_to(margin, w.shape)[lim] / width, 0.0, 1.0)
    w[lim] = np.maximum(x * x * (3.0 - 2.0 * x), 1e-3)
    return w


def force_scale(f, max_force):
    """Factor on v_d, ω_d under a force limit (ALGORITHM.md §2.6)."""
    f_max = np.max(np.linalg.norm(_f64(f), axis=-1), axis=-1)
    x = np.clip((0.9 * max_force - f_max) / (0.3 * max_force), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def dls_step(J_E, v_E, lam, xi, eps=_EPS_NULL, weights=None):
    """Joint velocity of Sec. IV-C: damped least squares plus null-space term.

    q̇ = W J_Eᵀ (J_E W J_Eᵀ + λI)⁻¹ v_E + (I − J_Eᵀ (J_E J_Eᵀ + εI)⁻¹ J_E) ξ,
    W = diag(weights) (identity when None).

    Args:
        J_E: (..., m, n) task Jacobian.
        v_E: (..., m) task twist.
        lam: (...) damping λ.
        xi: (..., n) secondary-task joint velocity ξ.
        eps: regularisation ε of the null-space projector.

    Returns:
        (..., n) joint velocities.
    """
    J_E, v_E, xi = _f64(J_E), _f64(v_E), _f64(xi)
    m, n = J_E.shape[-2:]
    JJt = J_E @ _T(J_E)
    I = np.eye(m)
    A_eps = JJt + eps * I
    if weights is None:
        A_lam = JJt + _f64(lam)[..., None, None] * I
        qd_task = _mv(_T(J_E), np.linalg.solve(A_lam, v_E[..., None])[..., 0])
    else:
        JW = J_E * _f64(weights)[..., None, :]
        A_lam = JW @ _T(J_E) + _f64(lam)[..., None, None] * I
        qd_task = _mv(_T(JW), np.linalg.solve(A_lam, v_E[..., None])[..., 0])
    N = np.eye(n) - _T(J_E) @ np.linalg.solve(np.broadcast_to(A_eps, JJt.shape), J_E)
    return qd_task + _mv(N, xi)


def joint_limit_gradient(q, q_lo, q_hi):
    """Gradient of h(q) = −½ Σ_j ((q_j − m_j) / (q_hi,j − q_lo,j))², m = (q_lo + q_hi)/2.

    Only joints with both limits finite contribute; the others get 0.

    Args:
        q, q_lo, q_hi: (..., n) joint positions and limits.

    Returns:
        (..., n) ∇_q h.
    """
    q, q_lo, q_hi = np.broadcast_arrays(_f64(q), _f64(q_lo), _f64(q_hi))
    finite = np.isfinite(q_lo) & np.isfinite(q_hi)
    lo = np.where(finite, q_lo, -1.0)
    hi = np.where(finite, q_hi, 1.0)
    rng = hi - lo
    g = -(q - 0.5 * (lo + hi)) / (rng * rng)
    return np.where(finite, g, 0.0)


def kalman_predict(p_hat, P, p1, v1, R, dt):
    """Kalman predict with the process model (4)/(13), ALGORITHM.md §2 step 1.

    A = S(ω1), B = I, c = −S(ω1) p1:
    p_pred = p̂ + dt (ω1 × (p̂ − p1) + ṗ1), Φ = I + dt S(ω1), P_pred = Φ P Φᵀ + dt R.

    Args:
        p_hat: (..., 3) joint estimate.
        P: (..., 3, 3) covariance.
        p1: (..., 3) rod end-effector position.
        v1: (..., 6) rod end-effector twist.
        R: (..., 3, 3) process-noise covariance (paper's name).
        dt: time step.

    Returns:
        (p_pred, P_pred).
    """
    p_hat, P, p1, v1, R = map(_f64, (p_hat, P, p1, v1, R))
    w1 = v1[..., 3:]
    p_pred = p_hat + dt * (np.cross(w1, p_hat - p1) + v1[..., :3])
    Phi = np.eye(3) + dt * skew(w1)
    P_pred = Phi @ P @ _T(Phi) + dt * R
    return p_pred, P_pred


def _stack_observation(f, tau, p_sensors):
    """y and C of eq. (12) stacked over the S sensors: (..., 3S), (..., 3S, 3)."""
    f, tau, p_sensors = map(_f64, (f, tau, p_sensors))
    Sf = skew(f)  # (..., S, 3, 3)
    y_s = tau - _mv(Sf, p_sensors)  # τ_s − S(f_s) p_s
    C_s = -Sf
    batch = y_s.shape[:-2]
    S = y_s.shape[-2]
    return y_s.reshape(batch + (3 * S,)), C_s.reshape(batch + (3 * S, 3))


def _block_diag_Q(Q, S):
    """blockdiag(Q, …, Q) with S blocks: (..., 3S, 3S)."""
    Q = _f64(Q)
    return np.kron(np.eye(S), np.ones((3, 3))) * np.tile(Q, (S, S))


def kalman_update(p_pred, P_pred, f, tau, p_sensors, Q, dt, axis=None, return_gain=False):
    """Kalman update with the observation (12), ALGORITHM.md §2 step 2.

    y_s = τ_s − S(f_s) p_s, C_s = −S(f_s), stacked over sensors; discrete
    observation covariance Q_blk / dt with Q_blk = blockdiag(Q, …). Joseph form,
    then symmetrised. With ``axis`` (a unit k, ``--observation robust``): one
    scalar row per sensor, kᵀy_s = kᵀC_s p with variance kᵀQk / dt (§2.8).

    Args:
        p_pred: (..., 3), P_pred: (..., 3, 3) predicted estimate and covariance.
        f, tau: (..., S, 3) measured forces and torques (row 0 surface, row 1 rod).
        p_sensors: (..., S, 3) positions of the sensor-carrying arms (p2, p1).
        Q: (..., 3, 3) observation-noise covariance per sensor (paper's name).
        dt: time step.

    Returns:
        (p_hat, P) updated; with ``return_gain`` also (K, C) of the update.
    """
    p_pred, P_pred = _f64(p_pred), _f64(P_pred)
    y, C = _stack_observation(f, tau, p_sensors)
    S = y.shape[-1] // 3
    Qd = _block_diag_Q(Q, S) / dt
    if axis is not None:
        k = _f64(axis)
        y = np.einsum("...si,...i->...s", y.reshape(y.shape[:-1] + (S, 3)), k)
        C = np.einsum("...sij,...i->...sj", C.reshape(C.shape[:-2] + (S, 3, 3)), k)
        q = np.einsum("...i,...ij,...j->...", k, _f64(Q), k)
        Qd = q[..., None, None] * np.eye(S) / dt
    Ct = _T(C)
    Sinn = C @ P_pred @ Ct + Qd
    # K = P Cᵀ Sinn⁻¹  <=>  Kᵀ = Sinn⁻¹ C P (Sinn and P symmetric).
    K = _T(np.linalg.solve(Sinn, C @ _T(P_pred)))
    innov = y - _mv(C, p_pred)
    p_new = p_pred + _mv(K, innov)
    IKC = np.eye(3) - K @ C
    P_new = IKC @ P_pred @ _T(IKC) + K @ Qd @ _T(K)
    P_new = 0.5 * (P_new + _T(P_new))
    if return_gain:
        return p_new, P_new, K, C
    return p_new, P_new


def pc_covariance_step(Sigma, w1, K, C, p_hat, p_sensors, sensor_std, dt, axis=None):
    """Σ of p_c − p̂_c one period on for the filter as run, ALGORITHM.md §2.9.

    e ← (I − K C) Φ e − K n with Φ = I + dt S(ω1) and n the residual noise of
    the rows used: per sensor n_τ + S(r̂) n_f (r̂ = p̂ − p_s), covariance
    σ_τ² I + σ_f² S(r̂) S(r̂)ᵀ; with ``axis`` one row kᵀ(…) per sensor.
    """
    Sigma, K, C = _f64(Sigma), _f64(K), _f64(C)
    sf, st = _f64(sensor_std)[..., 0], _f64(sensor_std)[..., 1]
    r = _f64(p_hat)[..., None, :] - _f64(p_sensors)  # (..., S, 3)
    Sr = skew(r)
    N_s = st[..., None, None, None] ** 2 * np.eye(3) + sf[..., None, None, None] ** 2 * (
        Sr @ _T(Sr)
    )  # (..., S, 3, 3)
    if axis is not None:
        k = _f64(axis)
        N = np.einsum("...i,...sij,...j->...s", k, N_s, k)[..., None] * np.eye(N_s.shape[-3])
    else:
        S = N_s.shape[-3]
        zero = np.zeros_like(N_s[..., 0, :, :])
        N = _blocks([[N_s[..., i, :, :] if i == j else zero for j in range(S)] for i in range(S)])
    Phi = np.eye(3) + dt * skew(_f64(w1))
    IKC = np.eye(3) - K @ C
    out = IKC @ Phi @ Sigma @ _T(Phi) @ _T(IKC) + K @ N @ _T(K)
    return 0.5 * (out + _T(out))


# The bound's margin and the step ratio that counts as not converging (§2.9).
_TAIL_FACTOR = 1.5
_RATIO_MAX = 0.9


def mark_step(unc, t_new, k_new, time, period_end):
    """Shift t̂, k̂ into the last three period-end marks where a period ends, §2.9.

    ``unc``: dict with marks (..., 3, 2, 3), periods, mark_time; returns it updated.
    """
    u = {k: _f64(v).copy() for k, v in unc.items()}
    now = np.stack(np.broadcast_arrays(_f64(t_new), _f64(k_new)), axis=-2)
    end = np.asarray(period_end, bool)
    shifted = np.concatenate([u["marks"][..., 1:, :, :], now[..., None, :, :]], axis=-3)
    u["marks"] = np.where(end[..., None, None, None], shifted, u["marks"])
    u["mark_time"] = np.where(end, time, u["mark_time"])
    u["periods"] = np.where(end, u["periods"] + 1.0, u["periods"])
    return u


def angle_bound(unc, time, period, factor=_TAIL_FACTOR, ratio_max=_RATIO_MAX):
    """The 95 % bounds (..., 2) on θ_t, θ_k by the geometric tail of the last two steps, §2.9."""
    marks = _f64(unc["marks"])
    older, old, newer = marks[..., 0, :, :], marks[..., 1, :, :], marks[..., 2, :, :]
    d1, d0 = angle(newer, old), angle(old, older)
    r = np.where(d0 > 1e-7, d1 / np.where(d0 > 1e-7, d0, 1.0), 0.0)
    informed = (_f64(unc["periods"])[..., None] >= 2.0) & (r < ratio_max)
    r = np.minimum(r, ratio_max)
    since = (_f64(time) - _f64(unc["mark_time"]))[..., None] / period
    path = factor * d1 * r / (1.0 - r) * r**since
    b0 = _f64(unc["angle_bound0"])[..., None]
    return np.where(informed, np.minimum(path, b0), b0)


def riccati_rhs(P, A, C, Q_blk, R):
    """Riccati flow of eq. (13): Ṗ = A P + P Aᵀ + R − P Cᵀ Q⁻¹ C P.

    Args:
        P: (..., 3, 3) covariance.
        A: (..., 3, 3) process matrix (S(ω1)).
        C: (..., m, 3) observation matrix.
        Q_blk: (..., m, m) observation-noise covariance.
        R: (..., 3, 3) process-noise covariance.

    Returns:
        (..., 3, 3).
    """
    P, A, C, Q_blk, R = map(_f64, (P, A, C, Q_blk, R))
    CP = C @ P
    return A @ P + P @ _T(A) + R - _T(CP) @ np.linalg.solve(Q_blk, CP)


def rodrigues(phi):
    """exp(S(φ)) by Rodrigues' formula, exact at φ = 0.

    Args:
        phi: (..., 3) rotation vectors.

    Returns:
        (..., 3, 3) rotations.
    """
    phi = _f64(phi)
    th = np.linalg.norm(phi, axis=-1)
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th**2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(ths)) / ths**2)
    K = skew(phi)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def _softplus(x):
    return np.logaddexp(0.0, x)


def backlash(delta, beta, width):
    """Smooth dead zone of ALGORITHM.md §3: δ/‖δ‖ · w (softplus((‖δ‖ − β)/w) − softplus(−β/w)).

    Where β == 0 it is the identity (as ALGORITHM.md states); where δ = 0 it
    returns 0.

    Args:
        delta: (..., 3) misalignment vectors.
        beta: (...) half-width β of the dead zone.
        width: (...) smoothing width w.

    Returns:
        (..., 3).
    """
    delta = _f64(delta)
    beta, width = _s(beta), _s(width)
    nrm = np.linalg.norm(delta, axis=-1, keepdims=True)
    w = np.where(width > 0.0, width, 1.0)
    mag = w * (_softplus((nrm - beta) / w) - _softplus(-beta / w))
    out = delta * mag / np.where(nrm > 0.0, nrm, 1.0)
    out = np.where(nrm > 0.0, out, 0.0)
    return np.where(beta == 0.0, delta, out)


# ----------------------------------------------------------------------------
# Controller (ALGORITHM.md §2)
# ----------------------------------------------------------------------------


def tracking_weight(measured, commanded, power):
    """max(0, 1 − |1 − measured/commanded|)**power (ALGORITHM.md §2.10); 0 where
    the reference is below 1e-6."""
    measured, commanded = np.broadcast_arrays(_f64(measured), _f64(commanded))
    moving = np.abs(commanded) > 1e-6  # controller.TRACKING_MIN_SPEED
    ratio = np.divide(measured, commanded, out=np.zeros_like(measured), where=moving)
    return np.clip(1.0 - np.abs(1.0 - ratio), 0.0, 1.0) ** float(power)


def controller_init(meas, t_hat0_e2, k_hat0_e2):
    """Initial controller state: p̂ = p2, P = I₃, integrals 0, time 0 (Sec. V).

    Args:
        meas: Measurement dict (only ``p2`` is read).
        t_hat0_e2, k_hat0_e2: (..., 3) initial unit estimates in {h_e2}.

    Returns:
        CtrlState dict.
    """
    p2 = _f64(meas["p2"])
    t0 = np.broadcast_to(_f64(t_hat0_e2), p2.shape).copy()
    k0 = np.broadcast_to(_f64(k_hat0_e2), p2.shape).copy()
    return {
        "p_hat": p2.copy(),
        "P": _eye(3, p2.shape[:-1]),
        "t_hat_e2": t0,
        "k_hat_e2": k0,
        "int_f_e2": np.zeros_like(p2),
        "int_tau_e2": np.zeros_like(p2),
        "time": np.zeros(p2.shape[:-1]),
    }


def controller_step(gains, state, meas, scenario, dt):
    """One control period, ALGORITHM.md §2 steps 1–9 in order.

    Args:
        gains: Gains dict (scalars (...), Q and R (..., 3, 3)).
        state: CtrlState dict.
        meas: Measurement dict.
        scenario: dict with ``translate``, ``rotate`` (bools) and ``v_amp``,
            ``w_amp``, ``freq_hz``; optional loop flags (ALGORITHM.md §2.5–2.6,
            absent: the paper's loop) ``null_eps``, ``limit_width`` (None: no
            weights), ``rotation_force_loop``, ``max_force`` (None: no limit),
            ``w_freq_ratio`` (absent: 1), ``observation`` (absent: "paper"),
            ``tracking_power`` (absent or None: the paper's laws).
        dt: control period [s].

    Returns:
        (new CtrlState dict, q̇ of shape (..., n)).
    """
    g = {k: _f64(v) for k, v in gains.items()}
    m = {k: _f64(v) for k, v in meas.items()}
    translate = bool(scenario["translate"])
    rotate = bool(scenario["rotate"])
    estimate_t, estimate_k = translate, rotate

    p1, v1, p2, R2 = m["p1"], m["v1"], m["p2"], m["R2"]
    f, tau = m["f"], m["tau"]
    n_sens = f.shape[-2]
    t_hat, k_hat = _f64(state["t_hat_e2"]), _f64(state["k_hat_e2"])
    int_f, int_tau = _f64(state["int_f_e2"]), _f64(state["int_tau_e2"])
    time = _f64(state["time"])

    # 1. Kalman predict, eqs. (4), (13).
    p_pred, P_pred = kalman_predict(state["p_hat"], state["P"], p1, v1, g["R"], dt)

    # 2. Kalman update, eq. (12): sensor rows are (surface p2, rod p1).
    p_arms = np.stack(np.broadcast_arrays(p2, p1), axis=-2)[..., :n_sens, :]
    p_arms = np.broadcast_to(p_arms, np.broadcast_shapes(p_arms.shape, f.shape))
    axis = None  # observation "robust": only the torque about k̂ (world), §2.8
    if scenario.get("observation", "paper") == "robust":
        axis = unit(_mv(R2, k_hat))
    p_hat, P, K, C = kalman_update(
        p_pred, P_pred, f, tau, p_arms, g["Q"], dt, axis, return_gain=True
    )
    unc = state.get("unc")
    if unc is not None:  # the controller's uncertainty (§2.9)
        Sigma = pc_covariance_step(
            unc["Sigma"], v1[..., 3:], K, C, state["p_hat"], p_arms, unc["sensor_std"], dt, axis
        )

    # 3. References (0.1 Hz sinusoids).
    # ω_d at w_freq_ratio × the v_d frequency when both DOF run (§2.7).
    ratio = float(scenario.get("w_freq_ratio", 1.0)) if translate and rotate else 1.0
    omega = 2.0 * np.pi * float(scenario["freq_hz"])
    phase = np.sin(omega * time)
    w_phase = np.sin(omega * ratio * time)
    if scenario.get("max_force") is not None:
        scale = force_scale(f, float(scenario["max_force"]))
        phase, w_phase = phase * scale, w_phase * scale
    v_d = float(scenario["v_amp"]) * phase
    w_d = float(scenario["w_amp"]) * w_phase

    # 4. Surface-sensor wrench in {h_e2}; errors of (15) and (17).
    R2t = _T(R2)
    f_e2 = _mv(R2t, f[..., 0, :])
    tau_e2 = _mv(R2t, tau[..., 0, :])
    n_hat = unit(np.cross(t_hat, k_hat))
    f_tilde = f_e2 - _s(g["f_d"]) * n_hat
    r2_hat_e2 = _mv(R2t, p_hat - p2)
    tau_tilde = tau_e2 - np.cross(r2_hat_e2, f_e2)

    # 5. PI loops and references (14), (15), (17), with the old estimates.
    Pt, Pk = proj(t_hat), proj(k_hat)
    v_f = _s(g["alpha_f"]) * f_tilde + _s(g["beta_f"]) * int_f
    v_ref = t_hat * _s(v_d) - _mv(Pt, v_f)
    w_tau = _s(g["alpha_tau"]) * tau_tilde + _s(g["beta_tau"]) * int_tau
    w_ref = k_hat * _s(w_d) - _mv(Pk, w_tau)

    # 5b. The laws' speeds: v_d, ω_d, or weighted by how closely the joint
    # executes them (loop "tracking", §2.10).
    v_law, w_law = v_d, w_d
    power = scenario.get("tracking_power")
    if power is not None:
        v2 = m["v2"]
        v_m = _mv(R2t, sliding_velocity(p_hat - p1, p_hat - p2, v1, v2))
        w_m = _mv(R2t, relative_angular_velocity(v1, v2))
        v_law = v_d * tracking_weight(np.sum(t_hat * v_m, axis=-1), v_d, power)
        w_law = w_d * tracking_weight(np.sum(k_hat * w_m, axis=-1), w_d, power)

    # 6. Adaptive laws (16), (18) by explicit Euler + renormalisation; integrals.
    t_new, k_new = t_hat, k_hat
    if estimate_t:
        t_new = unit(t_hat - dt * _s(g["gamma_t"] * v_law) * _mv(Pt, v_f))
    if estimate_k:
        k_new = unit(k_hat - dt * _s(g["gamma_k"] * w_law) * _mv(Pk, w_tau))
    force_loop = translate or bool(scenario.get("rotation_force_loop", False))
    if force_loop:
        int_f = int_f + dt * _mv(Pt, f_tilde)
    if rotate:
        int_tau = int_tau + dt * _mv(Pk, tau_tilde)

    # 7. Commanded ECTS twist v_E = [v_a; v_s; ω_r], v_a = 0.
    if translate:
        v_s = _mv(R2, v_ref)
    elif force_loop:  # rotation only, the force loop with v_d = 0
        v_s = _mv(R2, -_mv(Pt, v_f))
    else:
        v_s = np.zeros_like(v_ref)
    w_r = _mv(R2, w_ref) if rotate else np.zeros_like(w_ref)
    v_a = np.zeros_like(v_s)
    v_E = np.concatenate(np.broadcast_arrays(v_a, v_a, v_s, w_r), axis=-1)

    # 8. ECTS step (10), (11) and DLS with joint-limit null-space motion.
    r1 = p_hat - p1
    r2 = p_hat - p2
    J_E = ects_jacobian(g["alpha"], r1, r2, m["J"])
    xi = _s(g["null_gain"]) * joint_limit_gradient(m["q"], m["q_lo"], m["q_hi"])
    width = scenario.get("limit_width")
    weights = None if width is None else limit_weights(m["q"], m["q_lo"], m["q_hi"], width)
    qdot = dls_step(J_E, v_E, g["damping"], xi, scenario.get("null_eps", _EPS_NULL), weights)

    # 9. Clock.
    new_state = {
        "p_hat": p_hat,
        "P": P,
        "t_hat_e2": np.broadcast_to(t_new, p_hat.shape).copy(),
        "k_hat_e2": np.broadcast_to(k_new, p_hat.shape).copy(),
        "int_f_e2": np.broadcast_to(int_f, p_hat.shape).copy(),
        "int_tau_e2": np.broadcast_to(int_tau, p_hat.shape).copy(),
        "time": time + dt,
    }
    if unc is not None:
        period = (1.0 if translate and rotate else 0.5) / float(scenario["freq_hz"])
        half = 0.5 * dt
        now = time + dt
        end = (now > half) & (np.floor((now + half) / period) > np.floor((now - half) / period))
        new_unc = mark_step({**unc, "Sigma": Sigma}, t_new, k_new, time + dt, end)
        new_state["unc"] = {**new_unc, "Sigma": Sigma}
    return new_state, qdot


# ----------------------------------------------------------------------------
# Analytic plant (ALGORITHM.md §3)
# ----------------------------------------------------------------------------


def plant_reset(obj, p_e2, R_e2, R_e1):
    """Initial plant state: the grasps close the object's chain at rest.

    p_c = p_e2 + R_e2 r2_e2, p1 = p_c − R_e1 r1_e1, twists zero; the initial
    relative orientation R_rel(0) = R2ᵀ R1 is stored.

    Args:
        obj: ObjectParams dict (r1_e1, r2_e2, t_e2, k_e2), each (..., 3).
        p_e2: (..., 3) surface end-effector position.
        R_e2, R_e1: (..., 3, 3) end-effector orientations.

    Returns:
        plant state dict (p1, R1, p2, R2, v1, v2, R_rel0, step).
    """
    p2, R2, R1 = _f64(p_e2), _f64(R_e2), _f64(R_e1)
    p_c = p2 + _mv(R2, _f64(obj["r2_e2"]))
    p1 = p_c - _mv(R1, _f64(obj["r1_e1"]))
    batch = np.broadcast_shapes(p1.shape[:-1], R1.shape[:-2], R2.shape[:-2], p2.shape[:-1])
    b3 = lambda x: np.broadcast_to(x, batch + (3,)).copy()
    b33 = lambda x: np.broadcast_to(x, batch + (3, 3)).copy()
    R1, R2 = b33(R1), b33(R2)
    return {
        "p1": b3(p1),
        "R1": R1,
        "p2": b3(p2),
        "R2": R2,
        "v1": np.zeros(batch + (6,)),
        "v2": np.zeros(batch + (6,)),
        "R_rel0": _T(R2) @ R1,
        "step": 0,
    }


def _constraint_wrenches(state, obj, config):
    """True wrist wrenches (world) exerted by the end-effectors on the object.

    Returns:
        (f, tau) of shape (..., 2, 3): row 0 surface arm, row 1 rod arm.
    """
    c = config
    p1, R1, p2, R2 = state["p1"], state["R1"], state["p2"], state["R2"]
    v1, v2 = state["v1"], state["v2"]
    r1_e1, r2_e2 = _f64(obj["r1_e1"]), _f64(obj["r2_e2"])
    t, k = _f64(obj["t_e2"]), _f64(obj["k_e2"])
    R2t = _T(R2)

    x1 = p1 + _mv(R1, r1_e1)
    x = _mv(R2t, x1 - p2)
    w1, w2 = v1[..., 3:], v2[..., 3:]
    xd = _mv(R2t, v1[..., :3] + np.cross(w1, x1 - p1) - v2[..., :3] - np.cross(w2, x1 - p2))
    w_rel = _mv(R2t, w1 - w2)

    # Translation: spring-damper off the line r2_e2 + s t, friction along t.
    Pt = proj(t)
    delta_t = _mv(Pt, x - r2_e2)
    s_t = np.sum(t * xd, axis=-1)
    fric_t = _f64(c["F_t"]) * np.tanh(s_t / _f64(c["eps_v"])) + _f64(c["b_t"]) * s_t
    f_e2 = -_s(c["K_t"]) * delta_t - _s(c["D_t"]) * _mv(Pt, xd) - _s(fric_t) * t

    # Rotation: spring-damper on the misalignment of k, friction about k.
    E = (R2t @ R1) @ _T(_f64(state["R_rel0"]))
    delta_r = backlash(
        np.cross(k, _mv(E, np.broadcast_to(k, x.shape))), c["backlash"], c["backlash_width"]
    )
    Pk = proj(k)
    s_r = np.sum(k * w_rel, axis=-1)
    fric_r = _f64(c["F_r"]) * np.tanh(s_r / _f64(c["eps_w"])) + _f64(c["b_r"]) * s_r
    tau_c = -_s(c["K_r"]) * delta_r - _s(c["D_r"]) * _mv(Pk, w_rel) - _s(fric_r) * k

    # Wrist wrenches in the world, with the optional line-contact offset ℓ ρ:
    # its couple ℓ ρ × f less the part about the free axis k.
    f2 = _mv(R2, f_e2)
    f1 = -f2
    off = _s(c["line_offset"]) * unit(p1 - x1)
    k_w = _mv(R2, np.broadcast_to(k, x.shape))
    couple = _mv(proj(k_w), np.cross(off, f2))
    tau_c_w = _mv(R2, tau_c)
    tau2 = np.cross(x1 - p2, f2) + tau_c_w + couple
    tau1 = np.cross(x1 - p1, f1) - tau_c_w - couple
    return np.stack([f2, f1], axis=-2), np.stack([tau2, tau1], axis=-2)


def plant_measure(state, obj, config, noise):
    """Measurement of the analytic plant (ALGORITHM.md §1, §3).

    The twists are the last applied ones; J = I₁₂, q = 0 with infinite limits.
    Each sensor reading is the true wrench plus its constant bias and
    σ-scaled noise, all in the world frame (the frame of the reading).

    Args:
        state: plant state dict.
        obj: ObjectParams dict.
        config: plant constants (see ``closed_loop``); ``n_sensors``
            static, ``sensor_bias`` (..., 2, 6).
        noise: (..., S, 6) standard normals, S = n_sensors (zeros: no noise).

    Returns:
        Measurement dict.
    """
    S = int(config["n_sensors"])
    f_true, tau_true = _constraint_wrenches(state, obj, config)
    bias = _f64(config.get("sensor_bias", np.zeros((2, 6))))[..., :S, :]
    noise = _f64(noise)
    f = f_true[..., :S, :] + bias[..., :3] + _s(config["sigma_f"])[..., None] * noise[..., :3]
    tau = tau_true[..., :S, :] + bias[..., 3:] + _s(config["sigma_tau"])[..., None] * noise[..., 3:]
    batch = state["p1"].shape[:-1]
    f = np.broadcast_to(f, np.broadcast_shapes(f.shape, batch + (S, 3))).copy()
    tau = np.broadcast_to(tau, f.shape).copy()
    return {
        "p1": state["p1"],
        "R1": state["R1"],
        "v1": state["v1"],
        "p2": state["p2"],
        "R2": state["R2"],
        "v2": state["v2"],
        "J": _eye(12, batch),
        "q": np.zeros(batch + (12,)),
        "q_lo": np.full(batch + (12,), -np.inf),
        "q_hi": np.full(batch + (12,), np.inf),
        "f": f,
        "tau": tau,
    }


def plant_step(state, qdot, dt):
    """Apply q̇ = [v1; v2] for dt: p_i += dt ṗ_i, R_i ← exp(dt S(ω_i)) R_i.

    Args:
        state: plant state dict.
        qdot: (..., 12) commanded twists.
        dt: time step.

    Returns:
        new plant state dict (storing qdot as the last applied twists).
    """
    qdot = _f64(qdot)
    v1, v2 = qdot[..., :6], qdot[..., 6:]
    new = dict(state)
    new["v1"], new["v2"] = v1.copy(), v2.copy()
    new["p1"] = state["p1"] + dt * v1[..., :3]
    new["p2"] = state["p2"] + dt * v2[..., :3]
    new["R1"] = rodrigues(dt * v1[..., 3:]) @ state["R1"]
    new["R2"] = rodrigues(dt * v2[..., 3:]) @ state["R2"]
    new["step"] = state["step"] + 1
    return new


def plant_truth(state, obj):
    """Ground truth in the world: p_c = p1 + R1 r1_e1, t = R2 t_e2, k = R2 k_e2.

    Args:
        state: plant state dict.
        obj: ObjectParams dict.

    Returns:
        (p_c, t, k), each (..., 3).
    """
    p_c = state["p1"] + _mv(state["R1"], _f64(obj["r1_e1"]))
    t = _mv(state["R2"], _f64(obj["t_e2"]))
    k = _mv(state["R2"], _f64(obj["k_e2"]))
    return p_c, t, k


# ----------------------------------------------------------------------------
# Closed loop
# ----------------------------------------------------------------------------

_OBJ_KEYS = ("r1_e1", "r2_e2", "t_e2", "k_e2")


def _trial_obj(trial):
    if "obj" in trial:
        return {k: _f64(trial["obj"][k]) for k in _OBJ_KEYS}
    return {k: _f64(trial[k]) for k in _OBJ_KEYS}


# The fields `closed_loop` records, in order.
RECORD_KEYS = (
    "time",
    "theta_t",
    "theta_k",
    "pc_error",
    "pc_error_perp",
    "t_hat",
    "k_hat",
    "p_hat",
    "f",
    "tau",
)


def closed_loop(trial, gains, scenario, config, dt, n_steps, record_every, noise=None):
    """Run the controller on the analytic plant and record the metrics.

    Each step: measure → record (every ``record_every`` steps, from step 0,
    before the controller acts) → controller step → plant step.

    Args:
        trial: dict with ``obj`` (ObjectParams dict; or its keys at top level),
            ``p_e2``, ``R_e2``, ``R_e1``, ``t_hat0_e2``, ``k_hat0_e2``, and
            optionally ``sensor_bias`` (used when ``config`` has none).
        gains: Gains dict.
        scenario: scenario dict (see ``controller_step``).
        config: plant constants K_t, D_t, F_t, b_t, eps_v, K_r, D_r, F_r, b_r,
            eps_w, backlash, backlash_width, line_offset, sigma_f, sigma_tau,
            n_sensors, sensor_bias.
        dt: control period [s].
        n_steps: number of control steps.
        record_every: decimation of the recording.
        noise: optional (n_steps, ..., S, 6) standard normals.

    Returns:
        dict of arrays with a leading record axis: time, theta_t, theta_k,
        pc_error, pc_error_perp (...,), t_hat, k_hat, p_hat (..., 3) world,
        f, tau (..., S, 3).
    """
    obj = _trial_obj(trial)
    config = dict(config)
    if "sensor_bias" not in config:
        config["sensor_bias"] = _f64(trial.get("sensor_bias", np.zeros((2, 6))))
    S = int(config["n_sensors"])
    plant = plant_reset(obj, trial["p_e2"], trial["R_e2"], trial["R_e1"])
    batch = plant["p1"].shape[:-1]
    zero_noise = np.zeros(batch + (S, 6))

    meas = plant_measure(plant, obj, config, zero_noise if noise is None else noise[0])
    ctrl = controller_init(meas, trial["t_hat0_e2"], trial["k_hat0_e2"])
    keys = RECORD_KEYS
    rec = {k: [] for k in keys}
    for i in range(n_steps):
        if i > 0:
            meas = plant_measure(plant, obj, config, zero_noise if noise is None else noise[i])
        if i % record_every == 0:
            p_c, t, k = plant_truth(plant, obj)
            R2 = meas["R2"]
            t_hat = _mv(R2, ctrl["t_hat_e2"])
            k_hat = _mv(R2, ctrl["k_hat_e2"])
            err = p_c - ctrl["p_hat"]
            rec["time"].append(np.broadcast_to(ctrl["time"], batch))
            rec["theta_t"].append(angle(t, t_hat))
            rec["theta_k"].append(angle(k, k_hat))
            rec["pc_error"].append(np.linalg.norm(err, axis=-1))
            rec["pc_error_perp"].append(np.linalg.norm(_mv(proj(k), err), axis=-1))
            rec["t_hat"].append(t_hat)
            rec["k_hat"].append(k_hat)
            rec["p_hat"].append(ctrl["p_hat"].copy())
            rec["f"].append(meas["f"])
            rec["tau"].append(meas["tau"])
        ctrl, qdot = controller_step(gains, ctrl, meas, scenario, dt)
        plant = plant_step(plant, qdot, dt)
    return {k: np.stack(v, axis=0) for k, v in rec.items()}
