"""Self-checks of the NumPy reference implementation (`jaxident.testing.numpy_ref`)."""

from __future__ import annotations

import numpy as np
import pytest

from jaxident.testing import numpy_ref as nr

B = 7  # batch size of the random checks


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def _rot(rng, n):
    """Random rotations of shape (n, 3, 3)."""
    return nr.rodrigues(rng.normal(size=(n, 3)))


def test_skew_cross_and_proj(rng):
    a, b = rng.normal(size=(2, B, 3))
    np.testing.assert_allclose(nr._mv(nr.skew(a), b), np.cross(a, b), atol=1e-12)
    u = nr.unit(a)
    np.testing.assert_allclose(np.linalg.norm(u, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(nr._mv(nr.proj(u), u), 0.0, atol=1e-12)
    np.testing.assert_allclose(nr.unit(np.zeros(3)), 0.0)
    th = rng.uniform(0.0, np.pi, size=B)
    e1, e2 = np.eye(3)[0], np.eye(3)[1]
    b2 = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2
    np.testing.assert_allclose(nr.angle(3.0 * e1, 2.0 * b2), th, atol=1e-12)


def test_G_reproduces_eqs_5_6(rng):
    r1, r2 = rng.normal(size=(2, B, 3))
    v1, v2 = rng.normal(size=(2, B, 6))
    vr = nr._mv(nr.G_matrix(r1, r2), np.concatenate([v1, v2], -1))
    np.testing.assert_allclose(vr[:, :3], nr.sliding_velocity(r1, r2, v1, v2), atol=1e-12)
    np.testing.assert_allclose(vr[:, 3:], nr.relative_angular_velocity(v1, v2), atol=1e-12)


def test_relative_block_of_LW_is_G(rng):
    """Remark 3: the relative block of L(α) W equals G, for any α."""
    r1, r2 = rng.normal(size=(2, B, 3))
    alpha = rng.uniform(size=B)
    LW = nr.L_matrix(alpha) @ nr.W_matrix(r1, r2)
    np.testing.assert_allclose(LW[:, 6:, :], nr.G_matrix(r1, r2), atol=1e-12)
    # The absolute block is the α-weighted mean of the twists at the joint.
    top = alpha[:, None, None] * nr.W_matrix(r1, r2)[:, :6, :6]
    np.testing.assert_allclose(LW[:, :6, :6], top, atol=1e-12)
    assert nr.L_matrix(0.5).shape == (12, 12)


def test_ects_jacobian_and_dls(rng):
    r1, r2 = rng.normal(size=(2, B, 3))
    n = 14
    J = np.zeros((B, 12, n))
    J[:, :6, :7] = rng.normal(size=(B, 6, 7))
    J[:, 6:, 7:] = rng.normal(size=(B, 6, 7))
    J_E = nr.ects_jacobian(0.5, r1, r2, J)
    v_E = rng.normal(size=(B, 12))
    xi = rng.normal(size=(B, n))
    qd = nr.dls_step(J_E, v_E, 1e-10, xi)
    np.testing.assert_allclose(nr._mv(J_E, qd), v_E, atol=1e-6)
    # The null-space term does not disturb the task.
    qd0 = nr.dls_step(J_E, v_E, 1e-10, np.zeros((B, n)))
    np.testing.assert_allclose(nr._mv(J_E, qd - qd0), 0.0, atol=1e-6)
    # Square invertible J_E (analytic plant): N ≈ 0.
    J_sq = nr.ects_jacobian(0.5, r1, r2, np.eye(12))
    qd_sq = nr.dls_step(J_sq, v_E, 1e-10, xi[:, :12])
    np.testing.assert_allclose(qd_sq, np.linalg.solve(J_sq, v_E[..., None])[..., 0], atol=1e-6)


def test_joint_limit_gradient(rng):
    q_lo = np.array([-1.0, 0.0, -np.inf, -2.0])
    q_hi = np.array([1.0, 2.0, np.inf, np.inf])
    q = rng.normal(size=(B, 4))
    g = nr.joint_limit_gradient(q, q_lo, q_hi)
    np.testing.assert_allclose(g[:, 2:], 0.0)
    h = lambda x: (
        -0.5 * (((x[..., :2] - (q_lo[:2] + q_hi[:2]) / 2) / (q_hi[:2] - q_lo[:2])) ** 2).sum(-1)
    )
    eps = 1e-6
    for j in range(2):
        d = np.zeros(4)
        d[j] = eps
        np.testing.assert_allclose(g[:, j], (h(q + d) - h(q - d)) / (2 * eps), atol=1e-8)


def test_c_frame(rng):
    t, k = nr.unit(rng.normal(size=(2, B, 3)))  # generic: not orthogonal
    assert np.all(np.abs(np.sum(t * k, -1)) > 1e-3)
    Rc = nr.c_frame(t, k)
    np.testing.assert_allclose(nr._T(Rc) @ Rc, np.broadcast_to(np.eye(3), Rc.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Rc), 1.0, atol=1e-12)
    np.testing.assert_allclose(Rc[..., 0], t, atol=1e-12)
    np.testing.assert_allclose(Rc[..., 2], nr.unit(np.cross(t, k)), atol=1e-12)


def test_rodrigues(rng):
    phi = rng.normal(size=(B, 3))
    R = nr.rodrigues(phi)
    np.testing.assert_allclose(nr._T(R) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(nr._mv(R, phi), phi, atol=1e-12)  # the axis is fixed
    from scipy.linalg import expm

    np.testing.assert_allclose(R[0], expm(nr.skew(phi[0])), atol=1e-12)
    np.testing.assert_allclose(nr.rodrigues(np.zeros(3)), np.eye(3))


def _kalman_case(rng, S):
    p_hat, p1 = rng.normal(size=(2, B, 3))
    v1 = rng.normal(size=(B, 6))
    A = rng.normal(size=(B, 3, 3))
    P = A @ nr._T(A) + np.eye(3)
    f, tau = rng.normal(size=(2, B, S, 3))
    p_s = rng.normal(size=(B, S, 3))
    Q = 2.0 * np.eye(3)
    R = 0.3 * np.eye(3)
    return p_hat, P, p1, v1, f, tau, p_s, Q, R


@pytest.mark.parametrize("S", [1, 2])
def test_discrete_filter_matches_kalman_bucy(rng, S):
    """(P'(dt) − P)/dt → Riccati rhs and (p̂'(dt) − p̂)/dt → eq. (13) as dt → 0."""
    p_hat, P, p1, v1, f, tau, p_s, Q, R = _kalman_case(rng, S)
    y, C = nr._stack_observation(f, tau, p_s)
    Q_blk = nr._block_diag_Q(Q, S)
    A = nr.skew(v1[:, 3:])
    rhs_P = nr.riccati_rhs(P, A, C, Q_blk, R)
    K = P @ nr._T(C) @ np.linalg.inv(Q_blk)
    rhs_p = nr._mv(A, p_hat) + v1[:, :3] - nr._mv(A, p1) + nr._mv(K, y - nr._mv(C, p_hat))
    errs = []
    for dt in (1e-4, 1e-5):
        pp, Pp = nr.kalman_predict(p_hat, P, p1, v1, R, dt)
        pn, Pn = nr.kalman_update(pp, Pp, f, tau, p_s, Q, dt)
        np.testing.assert_allclose(Pn, nr._T(Pn), atol=1e-14)
        assert np.all(np.linalg.eigvalsh(Pn) > 0.0)
        err_P = np.abs((Pn - P) / dt - rhs_P).max()
        err_p = np.abs((pn - p_hat) / dt - rhs_p).max()
        errs.append(max(err_P, err_p))
    scale = max(np.abs(rhs_P).max(), np.abs(rhs_p).max())
    assert errs[1] < 1e-3 * scale
    assert 0.05 < errs[1] / errs[0] < 0.2  # first order in dt


def test_kalman_update_exact_observation():
    """With a vanishing Q the update solves y = C p exactly (two sensors)."""
    rng = np.random.default_rng(1)
    p_true = rng.normal(size=3)
    p2, p1 = rng.normal(size=(2, 3))
    f = rng.normal(size=(2, 3))
    p_s = np.stack([p2, p1])
    tau = np.cross(p_true - p_s, f)  # eq. (9): τ = r × f
    pn, _ = nr.kalman_update(np.zeros(3), 1e3 * np.eye(3), f, tau, p_s, 1e-9 * np.eye(3), 1.0)
    np.testing.assert_allclose(pn, p_true, atol=1e-6)


def _setup(batch, rng):
    obj = {
        "r1_e1": np.broadcast_to([0.0, 0.0, 0.1], (batch, 3)).copy(),
        "r2_e2": np.broadcast_to([0.0, 0.05, 0.2], (batch, 3)).copy(),
        "t_e2": np.broadcast_to([1.0, 0.0, 0.0], (batch, 3)).copy(),
        "k_e2": np.broadcast_to([0.0, 1.0, 0.0], (batch, 3)).copy(),
    }
    gains = dict(
        gamma_t=1000.0,
        gamma_k=100.0,
        alpha_f=0.015,
        beta_f=0.03,
        alpha_tau=0.5,
        beta_tau=0.25,
        Q=250.0 * np.eye(3),
        R=0.01 * np.eye(3),
        alpha=0.5,
        f_d=2.0,
        damping=1e-4,
        null_gain=1.0,
    )
    config = dict(
        K_t=5000.0,
        D_t=20.0,
        F_t=0.5,
        b_t=5.0,
        eps_v=1e-3,
        K_r=50.0,
        D_r=0.5,
        F_r=0.02,
        b_r=0.1,
        eps_w=1e-2,
        backlash=0.0,
        backlash_width=0.01,
        line_offset=0.0,
        sigma_f=0.0,
        sigma_tau=0.0,
        n_sensors=1,
        sensor_bias=np.zeros((2, 6)),
    )
    # Initial estimates: t̂ rotated 0.2–0.4 rad away from t about k.
    a = np.linspace(0.2, 0.4, batch)
    trial = {
        "obj": obj,
        "p_e2": rng.normal(size=(batch, 3)) * 0.1,
        "R_e2": _rot(rng, batch),
        "R_e1": _rot(rng, batch),
        "t_hat0_e2": np.stack([np.cos(a), 0.0 * a, -np.sin(a)], -1),
        "k_hat0_e2": obj["k_e2"].copy(),
    }
    return obj, gains, config, trial


def test_plant_at_rest_is_consistent(rng):
    obj, _, config, trial = _setup(3, rng)
    st = nr.plant_reset(obj, trial["p_e2"], trial["R_e2"], trial["R_e1"])
    m = nr.plant_measure(st, obj, config, np.zeros((3, 1, 6)))
    np.testing.assert_allclose(m["f"], 0.0, atol=1e-12)
    np.testing.assert_allclose(m["tau"], 0.0, atol=1e-12)
    p_c, t, k = nr.plant_truth(st, obj)
    np.testing.assert_allclose(p_c, trial["p_e2"] + nr._mv(trial["R_e2"], obj["r2_e2"]), atol=1e-12)
    # Pushing the rod arm into the constraint (along n = t × k) gives a force on
    # the object along the push; moving along t only meets friction.
    n = np.cross(t, k)
    for direction, push in ((n, True), (t, False)):
        qd = np.zeros((3, 12))
        qd[:, :3] = 0.01 * direction
        st2 = nr.plant_step(st, qd, 0.01)
        m2 = nr.plant_measure(st2, obj, config, np.zeros((3, 1, 6)))
        f_obj = -m2["f"][:, 0]  # rod-arm force on the object = −(surface-arm force)
        if push:
            assert np.all(np.sum(f_obj * direction, -1) > 0.0)
        else:
            np.testing.assert_allclose(np.cross(f_obj, t), 0.0, atol=1e-9)
        # Eq. (9) holds with the true joint (point contact, ℓ = 0).
        np.testing.assert_allclose(
            m2["tau"][:, 0], np.cross(p_c - st2["p2"], m2["f"][:, 0]), atol=1e-9
        )


def test_closed_loop_translational_converges(rng):
    obj, gains, config, trial = _setup(4, rng)
    scenario = dict(translate=True, rotate=False, v_amp=0.01, w_amp=0.1, freq_hz=0.1)
    gains["gamma_t"] = 1e4  # faster adaptation keeps the test short
    out = nr.closed_loop(trial, gains, scenario, config, dt=2e-3, n_steps=2500, record_every=250)
    assert out["theta_t"].shape == (10, 4)
    assert out["f"].shape == (10, 4, 1, 3)
    np.testing.assert_allclose(out["time"][:, 0], np.arange(10) * 0.5, atol=1e-9)
    np.testing.assert_allclose(out["theta_t"][0], np.linspace(0.2, 0.4, 4), atol=1e-9)
    assert np.all(np.isfinite(out["theta_t"]))
    assert np.all(out["theta_t"][-1] < 0.5 * out["theta_t"][0])
    # k is not estimated in this scenario and no rotation is commanded.
    np.testing.assert_allclose(out["theta_k"], 0.0, atol=1e-6)
    # The joint estimate moves toward the truth from p̂(0) = p2 (slowly: one
    # sensor and a nearly constant force direction give little excitation).
    assert np.all(out["pc_error"][-1] < out["pc_error"][0])
    # The force loop keeps the contact force near f_d.
    assert np.all(np.abs(np.linalg.norm(out["f"][-1, :, 0], axis=-1) - 2.0) < 0.5)


def test_backlash():
    d = np.array([[1e-3, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(nr.backlash(d, 0.0, 0.01), d)  # β = 0: identity
    out = nr.backlash(d, 0.01, 1e-4)
    np.testing.assert_allclose(out[0], 0.0, atol=1e-10)  # inside the dead zone
    np.testing.assert_allclose(out[1], [0.0, 0.04, 0.0], atol=1e-10)  # shifted by β
    np.testing.assert_allclose(out[2], 0.0)


def test_measure_noise_and_bias(rng):
    obj, _, config, trial = _setup(3, rng)
    config = dict(config, n_sensors=2, sigma_f=0.5, sigma_tau=0.05)
    config["sensor_bias"] = rng.normal(size=(3, 2, 6))
    st = nr.plant_reset(obj, trial["p_e2"], trial["R_e2"], trial["R_e1"])
    noise = rng.normal(size=(3, 2, 6))
    m = nr.plant_measure(st, obj, config, noise)
    assert m["f"].shape == (3, 2, 3) and m["J"].shape == (3, 12, 12)
    np.testing.assert_allclose(m["f"], config["sensor_bias"][..., :3] + 0.5 * noise[..., :3])
    np.testing.assert_allclose(m["tau"], config["sensor_bias"][..., 3:] + 0.05 * noise[..., 3:])


def test_controller_step_batched_gains_and_ects(rng):
    """Batched gains equal a loop over trials; q̇ realises v_E with v_a = 0."""
    n = 3
    obj, gains, config, trial = _setup(n, rng)
    config = dict(config, n_sensors=2)
    st = nr.plant_reset(obj, trial["p_e2"], trial["R_e2"], trial["R_e1"])
    qd = rng.normal(size=(n, 12)) * 0.01
    st = nr.plant_step(st, qd, 0.01)
    m = nr.plant_measure(st, obj, config, np.zeros((n, 2, 6)))
    ctrl = nr.controller_init(m, trial["t_hat0_e2"], trial["k_hat0_e2"])
    ctrl["time"] = np.full(n, 2.0)
    scen = dict(translate=True, rotate=True, v_amp=0.01, w_amp=0.05, freq_hz=0.1)
    bg = dict(gains, gamma_t=np.array([1e3, 2e3, 3e3]), alpha=np.array([0.2, 0.5, 0.9]))
    new, qdot = nr.controller_step(bg, ctrl, m, scen, 1e-3)
    for i in range(n):
        gi = dict(gains, gamma_t=bg["gamma_t"][i], alpha=bg["alpha"][i])
        ci = {k: v[i] for k, v in ctrl.items()}
        mi = {k: v[i] for k, v in m.items()}
        new_i, qdot_i = nr.controller_step(gi, ci, mi, scen, 1e-3)
        np.testing.assert_allclose(qdot[i], qdot_i, rtol=1e-10, atol=1e-14)
        for k in new:
            np.testing.assert_allclose(new[k][i], new_i[k], rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(new["t_hat_e2"], axis=-1), 1.0)
    np.testing.assert_allclose(new["time"], 2.001)
    # The absolute twist at the estimated joint is zero and v_r = G q̇.
    r1, r2 = new["p_hat"] - m["p1"], new["p_hat"] - m["p2"]
    v_E = nr._mv(nr.ects_jacobian(bg["alpha"], r1, r2, np.eye(12)), qdot)
    # (up to the λ = 1e-4 damping of the least squares).
    assert np.abs(v_E[:, :6]).max() < 1e-3 * np.abs(v_E[:, 6:]).max()
    np.testing.assert_allclose(v_E[:, 6:], nr._mv(nr.G_matrix(r1, r2), qdot), atol=1e-12)
    assert np.linalg.norm(v_E[:, 6:]) > 0.0
