"""Every formula of the core against the independent NumPy reference.

Seeded random inputs, batched through `jax.vmap`, in float64 (the ``x64``
fixture); the reference is `jaxident.testing.numpy_ref`, written separately from
docs/ALGORITHM.md. G (7) and v_s (5) are also checked against finite
differences of two rigidly moving end-effectors.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxident import adaptive, controller, ects, geometry, kalman, kinematics
from jaxident.scenarios import SIMULTANEOUS, Scenario, ScenarioData
from jaxident.testing import numpy_ref as nr
from jaxident.types import CtrlState, Gains, Measurement, Uncertainty, paper_gains

pytestmark = pytest.mark.usefixtures("x64")

# Elementwise formulas: a few ulps of float64.
_TOL_FORMULA = 1e-12
# Formulas with a linear solve (DLS, Kalman gain): conditioning × eps.
_TOL_LINALG = 1e-9
# Central differences of exact rigid motions with h = 1e-5: O(h²) ≈ 1e-10
# truncation plus 1e-16 / h rounding.
_TOL_FD = 1e-8
_FD_STEP = 1e-5

SEEDS = (0, 1, 2)
B = 5  # batch of every random check


def _rot(rng, n):
    return nr.rodrigues(rng.normal(size=(n, 3)))


def _unit(rng, n):
    return nr.unit(rng.normal(size=(n, 3)))


def _close(actual, desired, tol, what):
    actual = np.asarray(actual)
    desired = np.asarray(desired)
    assert actual.shape == desired.shape, f"{what}: shape {actual.shape} vs {desired.shape}"
    scale = max(1.0, float(np.max(np.abs(desired))))
    err = float(np.max(np.abs(actual - desired))) if actual.size else 0.0
    assert err <= tol * scale, f"{what}: max |jax − ref| = {err:.3e} > {tol:.1e} × {scale:.3g}"


def _block_diag_J(rng, n_arm=7):
    """A random diag{J1, J2} of shape (B, 12, 2 n_arm) (redundant arms: N ≠ 0)."""
    J = np.zeros((B, 12, 2 * n_arm))
    J[:, :6, :n_arm] = rng.normal(size=(B, 6, n_arm))
    J[:, 6:, n_arm:] = rng.normal(size=(B, 6, n_arm))
    return J


# --- geometry ----------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_skew_proj_unit_angle_exp(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(2, B, 3))
    _close(jax.vmap(geometry.skew)(a), nr.skew(a), _TOL_FORMULA, "skew")
    _close(
        jax.vmap(geometry.skew)(a) @ b[..., None], np.cross(a, b)[..., None], _TOL_FORMULA, "S(a) b"
    )
    u = nr.unit(a)
    _close(jax.vmap(geometry.unit)(a), u, _TOL_FORMULA, "unit")
    _close(jax.vmap(geometry.proj)(u), nr.proj(u), _TOL_FORMULA, "proj")
    _close(jax.vmap(geometry.angle)(a, b), nr.angle(a, b), _TOL_FORMULA, "angle")
    w = rng.normal(size=(B, 3))
    _close(jax.vmap(geometry.so3_exp)(w), nr.rodrigues(w), _TOL_FORMULA, "so3_exp")
    assert np.all(np.asarray(geometry.unit(jnp.zeros(3))) == 0.0)


# --- kinematics, Sec. III ----------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_task_jacobian_sliding_and_relative_velocity(seed):
    rng = np.random.default_rng(seed)
    r1, r2 = rng.normal(size=(2, B, 3))
    v1, v2 = rng.normal(size=(2, B, 6))
    G = jax.vmap(kinematics.task_jacobian)(r1, r2)
    _close(G, nr.G_matrix(r1, r2), _TOL_FORMULA, "G (7)")
    _close(kinematics.task_jacobian(r1, r2), nr.G_matrix(r1, r2), _TOL_FORMULA, "G (7) batched")
    vs = jax.vmap(kinematics.sliding_velocity)(r1, r2, v1, v2)
    _close(vs, nr.sliding_velocity(r1, r2, v1, v2), _TOL_FORMULA, "v_s (5)")
    wr = jax.vmap(kinematics.relative_angular_velocity)(v1, v2)
    _close(wr, nr.relative_angular_velocity(v1, v2), _TOL_FORMULA, "ω_r (6)")
    # (7) stacks (5) and (6).
    vr = np.einsum("bij,bj->bi", np.asarray(G), np.concatenate([v1, v2], -1))
    _close(vr, np.concatenate([vs, wr], -1), _TOL_FORMULA, "G [v1; v2] = [v_s; ω_r]")


def _rigid_motion(rng):
    """Random poses, twists and a joint point fixed in the rod frame."""
    p1, p2 = rng.normal(size=(2, 3))
    R1, R2 = _rot(rng, 2)
    v1, v2 = rng.normal(size=(2, 6))
    r1_e1 = rng.normal(size=3)  # the joint, fixed in the rod frame {h_e1}
    return p1, R1, p2, R2, v1, v2, r1_e1


def _poses_at(h, p1, R1, p2, R2, v1, v2):
    """End-effector poses after moving with the constant world-frame twists for h."""
    return (
        p1 + h * v1[:3],
        nr.rodrigues(h * v1[3:]) @ R1,
        p2 + h * v2[:3],
        nr.rodrigues(h * v2[3:]) @ R2,
    )


@pytest.mark.parametrize("seed", SEEDS)
def test_G_and_sliding_velocity_against_finite_differences(seed):
    """v_s = −R2 d/dt(R2ᵀ r2) and S(ω_r) = R1 Ṙ_rel R_relᵀ R1ᵀ, R_rel = R1ᵀ R2."""
    rng = np.random.default_rng(seed)
    p1, R1, p2, R2, v1, v2, r1_e1 = _rigid_motion(rng)

    def surface_coords(h):  # joint position in the surface frame
        q1, S1, q2, S2 = _poses_at(h, p1, R1, p2, R2, v1, v2)
        return S2.T @ (q1 + S1 @ r1_e1 - q2)

    def rel_rot(h):
        _, S1, _, S2 = _poses_at(h, p1, R1, p2, R2, v1, v2)
        return S1.T @ S2

    h = _FD_STEP
    v_s_fd = -R2 @ (surface_coords(h) - surface_coords(-h)) / (2 * h)
    Rrel_dot = (rel_rot(h) - rel_rot(-h)) / (2 * h)
    W = R1 @ Rrel_dot @ rel_rot(0.0).T @ R1.T
    w_r_fd = np.array([W[2, 1], W[0, 2], W[1, 0]])

    r1 = R1 @ r1_e1
    p_c = p1 + r1
    r2 = p_c - p2
    v_r = np.asarray(kinematics.task_jacobian(r1, r2)) @ np.concatenate([v1, v2])
    _close(kinematics.sliding_velocity(r1, r2, v1, v2), v_s_fd, _TOL_FD, "v_s (5) vs FD")
    _close(v_r[:3], v_s_fd, _TOL_FD, "G (7) linear rows vs FD")
    _close(v_r[3:], w_r_fd, _TOL_FD, "G (7) angular rows vs FD")


@pytest.mark.parametrize("seed", SEEDS)
def test_c_frame_non_orthogonal(seed):
    """Remark 2: R_c2 = [t, n × t, n] is a rotation for any non-collinear t, k."""
    rng = np.random.default_rng(seed)
    t, k = _unit(rng, B), _unit(rng, B)
    assert np.all(np.abs(np.sum(t * k, -1)) > 1e-3)  # generic: not orthogonal
    Rc = np.asarray(jax.vmap(kinematics.c_frame)(t, k))
    _close(Rc, nr.c_frame(t, k), _TOL_FORMULA, "C-frame")
    _close(np.swapaxes(Rc, -1, -2) @ Rc, np.broadcast_to(np.eye(3), Rc.shape), _TOL_FORMULA, "RᵀR")
    _close(np.linalg.det(Rc), np.ones(B), _TOL_FORMULA, "det")
    _close(Rc[..., 0], t, _TOL_FORMULA, "first column t")
    # k lies in the plane of the first two columns (n ⊥ k).
    _close(np.sum(Rc[..., 2] * k, -1), np.zeros(B), _TOL_FORMULA, "n ⊥ k")


# --- ECTS, Sec. IV-A and IV-C ------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_linking_twist_transform_and_ects_jacobian(seed):
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(size=B)
    r1, r2 = rng.normal(size=(2, B, 3))
    J = _block_diag_J(rng)
    _close(jax.vmap(ects.linking_matrix)(alpha), nr.L_matrix(alpha), _TOL_FORMULA, "L(α)")
    _close(jax.vmap(ects.twist_transform)(r1, r2), nr.W_matrix(r1, r2), _TOL_FORMULA, "W")
    J_E = jax.vmap(ects.ects_jacobian)(alpha, r1, r2, J)
    _close(J_E, nr.ects_jacobian(alpha, r1, r2, J), _TOL_FORMULA, "J_E")
    # Remark 3: the relative block of L(α) W is G.
    LW = jax.vmap(ects.ects_jacobian)(alpha, r1, r2, np.broadcast_to(np.eye(12), (B, 12, 12)))
    _close(np.asarray(LW)[:, 6:], nr.G_matrix(r1, r2), _TOL_FORMULA, "relative block = G")


@pytest.mark.parametrize("seed", SEEDS)
def test_dls_step_with_null_space(seed):
    rng = np.random.default_rng(seed)
    r1, r2 = rng.normal(size=(2, B, 3))
    J_E = nr.ects_jacobian(0.5, r1, r2, _block_diag_J(rng))  # 12 × 14: a 2-D null space
    v_E = rng.normal(size=(B, 12))
    xi = rng.normal(size=(B, 14))
    lam = 10.0 ** rng.uniform(-6, -2, size=B)
    qd = np.asarray(jax.vmap(ects.dls_step)(J_E, v_E, lam, xi))
    _close(qd, nr.dls_step(J_E, v_E, lam, xi), _TOL_LINALG, "DLS step")
    # The null-space term leaves the task twist alone and is not zero.
    qd0 = np.asarray(jax.vmap(ects.dls_step)(J_E, v_E, lam, np.zeros_like(xi)))
    _close(np.einsum("bij,bj->bi", J_E, qd - qd0), np.zeros((B, 12)), 1e-6, "J_E N ξ")
    assert np.min(np.linalg.norm(qd - qd0, axis=-1)) > 1e-3


@pytest.mark.parametrize("seed", SEEDS)
def test_joint_limit_gradient_and_ects_step(seed):
    rng = np.random.default_rng(seed)
    n = 14
    q_lo = rng.uniform(-3.0, -0.5, size=(B, n))
    q_hi = rng.uniform(0.5, 3.0, size=(B, n))
    q_lo[:, 3] = -np.inf  # joints without limits (continuous) contribute nothing
    q_hi[:, 5] = np.inf
    q = rng.uniform(-1.0, 1.0, size=(B, n))
    grad = jax.vmap(jax.grad(ects.joint_limit_distance))(q, q_lo, q_hi)
    _close(grad, nr.joint_limit_gradient(q, q_lo, q_hi), _TOL_FORMULA, "∇h(q)")
    assert np.all(np.asarray(grad)[:, [3, 5]] == 0.0)

    alpha = rng.uniform(size=B)
    r1, r2 = rng.normal(size=(2, B, 3))
    J = _block_diag_J(rng)
    v_E = rng.normal(size=(B, 12))
    lam, gain = 1e-4, 2.0
    qd = jax.vmap(ects.ects_step, in_axes=(0, None, None, 0, 0, 0, 0, 0, 0, 0))(
        alpha, lam, gain, r1, r2, J, v_E, q, q_lo, q_hi
    )
    ref = nr.dls_step(
        nr.ects_jacobian(alpha, r1, r2, J),
        v_E,
        lam,
        gain * nr.joint_limit_gradient(q, q_lo, q_hi),
    )
    _close(qd, ref, _TOL_LINALG, "ECTS step")


# --- Kalman filter, Sec. IV-B ------------------------------------------------


def _spd(rng, n=B, scale=1.0):
    A = rng.normal(size=(n, 3, 3))
    return scale * (A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(3))


@pytest.mark.parametrize("seed", SEEDS)
def test_kalman_predict(seed):
    rng = np.random.default_rng(seed)
    p_hat, p1 = rng.normal(size=(2, B, 3))
    v1 = rng.normal(size=(B, 6))
    P, R = _spd(rng), _spd(rng, scale=0.01)
    dt = 1e-3

    def jax_predict(p_hat, P, p1, v1, R):
        A, Bm, c = kalman.process_model(p1, v1)
        return kalman.predict(p_hat, P, A, Bm @ v1[:3] + c, R, dt)

    p_pred, P_pred = jax.vmap(jax_predict)(p_hat, P, p1, v1, R)
    ref_p, ref_P = nr.kalman_predict(p_hat, P, p1, v1, R, dt)
    _close(p_pred, ref_p, _TOL_FORMULA, "predict p̂")
    _close(P_pred, ref_P, _TOL_FORMULA, "predict P")


@pytest.mark.parametrize("n_sensors", [1, 2])
@pytest.mark.parametrize("seed", SEEDS)
def test_kalman_update_and_filter_step(seed, n_sensors):
    rng = np.random.default_rng(seed)
    S = n_sensors
    p_pred, p1 = rng.normal(size=(2, B, 3))
    v1 = rng.normal(size=(B, 6))
    P_pred, Q, R = _spd(rng), _spd(rng), _spd(rng, scale=0.01)
    f, tau, p_s = rng.normal(size=(3, B, S, 3))
    dt = 1e-2

    def jax_update(p_pred, P_pred, f, tau, p_s, Q):
        y, C = kalman.observation_model(f, tau, p_s)
        Q_blk = jax.scipy.linalg.block_diag(*([Q] * S))
        return kalman.update(p_pred, P_pred, y, C, Q_blk, dt)

    p_new, P_new = jax.vmap(jax_update)(p_pred, P_pred, f, tau, p_s, Q)
    ref_p, ref_P = nr.kalman_update(p_pred, P_pred, f, tau, p_s, Q, dt)
    _close(p_new, ref_p, _TOL_LINALG, f"update p̂ (S={S})")
    _close(P_new, ref_P, _TOL_LINALG, f"update P (S={S})")
    assert np.all(np.asarray(P_new) == np.swapaxes(np.asarray(P_new), -1, -2))

    # filter_step = predict then update.
    p_hat, P = p_pred, P_pred
    got = jax.vmap(kalman.filter_step, in_axes=(0, 0, 0, 0, 0, 0, 0, 0, 0, None))(
        p_hat, P, p1, v1, f, tau, p_s, Q, R, dt
    )
    pp, PP = nr.kalman_predict(p_hat, P, p1, v1, R, dt)
    ref = nr.kalman_update(pp, PP, f, tau, p_s, Q, dt)
    _close(got[0], ref[0], _TOL_LINALG, "filter_step p̂")
    _close(got[1], ref[1], _TOL_LINALG, "filter_step P")


@pytest.mark.parametrize("n_sensors", [1, 2])
@pytest.mark.parametrize("seed", SEEDS)
def test_riccati_rhs(seed, n_sensors):
    rng = np.random.default_rng(seed)
    m = 3 * n_sensors
    P, R = _spd(rng), _spd(rng, scale=0.01)
    A = nr.skew(rng.normal(size=(B, 3)))
    C = rng.normal(size=(B, m, 3))
    Qb = rng.normal(size=(B, m, m))
    Qb = Qb @ np.swapaxes(Qb, -1, -2) + np.eye(m)
    got = jax.vmap(kalman.riccati_rhs)(P, A, C, Qb, R)
    _close(got, nr.riccati_rhs(P, A, C, Qb, R), _TOL_LINALG, "Riccati rhs")


# --- adaptive laws, Sec. IV-C ------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_adaptive_reference_adapt_integrate(seed):
    """(14)–(18) against the same expressions built from numpy_ref's P̄ and unit."""
    rng = np.random.default_rng(seed)
    a = _unit(rng, B)
    fb, err, integral = rng.normal(size=(3, B, 3))
    speed = rng.normal(size=B)
    kp, ki, gain = rng.uniform(0.1, 2.0, size=(3, B))
    dt = 1e-3
    mv = lambda M, v: np.einsum("bij,bj->bi", M, v)

    got = jax.vmap(adaptive.pi_feedback)(err, integral, kp, ki)
    _close(got, kp[:, None] * err + ki[:, None] * integral, _TOL_FORMULA, "PI (15)/(17)")
    got = jax.vmap(adaptive.reference)(a, speed, fb)
    _close(got, a * speed[:, None] - mv(nr.proj(a), fb), _TOL_FORMULA, "reference (14)/(17)")
    got = jax.vmap(adaptive.adapt, in_axes=(0, 0, 0, 0, None))(a, speed, fb, gain, dt)
    ref = nr.unit(a - dt * (gain * speed)[:, None] * mv(nr.proj(a), fb))
    _close(got, ref, _TOL_FORMULA, "adapt (16)/(18)")
    _close(np.linalg.norm(got, axis=-1), np.ones(B), _TOL_FORMULA, "â stays unit")
    got = jax.vmap(adaptive.integrate, in_axes=(0, 0, 0, None))(integral, a, err, dt)
    _close(got, integral + dt * mv(nr.proj(a), err), _TOL_FORMULA, "integral (15)/(17)")

    # As dt → 0 the Euler step follows the continuous law â̇ = −γ s P̄(â) fb.
    h = 1e-7
    rate = (
        np.asarray(jax.vmap(adaptive.adapt, in_axes=(0, 0, 0, 0, None))(a, speed, fb, gain, h)) - a
    ) / h
    _close(rate, -(gain * speed)[:, None] * mv(nr.proj(a), fb), 1e-6, "â̇ (16)")


# --- one controller step, ALGORITHM.md §2 ------------------------------------


def _gains_dict(g: Gains) -> dict:
    return {k: np.asarray(v, np.float64) for k, v in g._asdict().items()}


def _scenario_dict(s: Scenario) -> dict:
    return dataclasses.asdict(s)  # the reference reads the fields it implements


def _random_step_inputs(rng, S, n_joints=14):
    """A random batch of (CtrlState, Measurement) with redundant arms and joint limits."""
    q_lo = rng.uniform(-3.0, -0.5, size=(B, n_joints))
    q_hi = rng.uniform(0.5, 3.0, size=(B, n_joints))
    q_hi[:, 0] = np.inf
    meas = Measurement(
        p1=rng.normal(size=(B, 3)) * 0.3,
        R1=_rot(rng, B),
        v1=rng.normal(size=(B, 6)) * 0.05,
        p2=rng.normal(size=(B, 3)) * 0.3,
        R2=_rot(rng, B),
        v2=rng.normal(size=(B, 6)) * 0.05,
        J=_block_diag_J(rng, n_joints // 2),
        q=rng.uniform(-1.0, 1.0, size=(B, n_joints)),
        q_lo=q_lo,
        q_hi=q_hi,
        f=rng.normal(size=(B, S, 3)) * 2.0,
        tau=rng.normal(size=(B, S, 3)) * 0.3,
    )
    # Some of the batch sits on the end of an excitation period (10 s multiples).
    time = np.where(np.arange(B) % 2 == 0, rng.integers(1, 3, size=B) * 10.0 - 1e-3, 0.0)
    time = np.where(time > 0, time, rng.uniform(0.0, 20.0, size=B))
    state = CtrlState(
        p_hat=rng.normal(size=(B, 3)) * 0.3,
        P=_spd(rng),
        t_hat_e2=_unit(rng, B),
        k_hat_e2=_unit(rng, B),
        int_f_e2=rng.normal(size=(B, 3)),
        int_tau_e2=rng.normal(size=(B, 3)) * 0.1,
        time=time,
        unc=Uncertainty(
            Sigma=_spd(rng) * 1e-3,
            marks=_unit(rng, 6 * B).reshape(B, 3, 2, 3),
            periods=rng.integers(0, 4, size=B).astype(float),
            mark_time=time - rng.uniform(0.0, 5.0, size=B),
            sensor_std=np.tile([0.3, 0.02], (B, 1)) * rng.uniform(0.5, 2.0, size=(B, 1)),
            angle_bound0=np.full(B, 0.5),
        ),
    )
    return state, meas


_STEP_SCENARIOS = [
    Scenario("translational", translate=True, rotate=False),
    Scenario("rotational", translate=False, rotate=True),
    SIMULTANEOUS,
]


# (loop, max_force): the paper's loop, the default, robust with a force limit
# low enough to act on the random forces of _random_step_inputs (~2–6 N), and
# the laws weighted by how the joint tracks them (§2.10).
_LOOPS = [("paper", None), ("safe", None), ("robust", 5.0), ("tracking", None)]


def _concat(trees):
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *trees)


def _check_step_block(gains, state, meas, new, qdot, scenario, dt, what):
    """One block of B trials of a controller step against the reference."""
    ref_state = {**state._asdict(), "unc": state.unc._asdict()}
    ref_new, ref_qdot = nr.controller_step(
        _gains_dict(gains), ref_state, meas._asdict(), _scenario_dict(scenario), dt
    )
    _close(qdot, ref_qdot, _TOL_LINALG, f"{what}: q̇")
    for name in CtrlState._fields:
        if name != "unc":
            _close(getattr(new, name), ref_new[name], _TOL_LINALG, f"{what}: CtrlState.{name}")
    for name in Uncertainty._fields:
        _close(getattr(new.unc, name), ref_new["unc"][name], _TOL_LINALG, f"{what}: unc.{name}")
    ends = np.asarray(new.unc.periods) > state.unc.periods
    assert 0 < ends.sum() < B, what  # both branches of the period end are exercised
    # What is not commanded is not adapted.
    if not scenario.translate:  # (the robust loop's force loop never adapts t̂)
        assert np.array_equal(np.asarray(new.t_hat_e2), state.t_hat_e2), what
    if not scenario.rotate:
        assert np.array_equal(np.asarray(new.k_hat_e2), state.k_hat_e2), what


def _blocks(tree, n):
    """``tree`` (leading axis n·B) as n blocks of B trials."""
    return [
        jax.tree_util.tree_map(lambda x, i=i: np.asarray(x)[i * B : (i + 1) * B], tree)
        for i in range(n)
    ]


_STEP_GAINS = lambda: paper_gains(jnp.float64)._replace(null_gain=jnp.asarray(0.7))  # noqa: E731
_STEP_DT = 1e-3


def test_tracking_weight_formula_and_gradient():
    """§2.10's weight against the reference on every piece (stuck, slow, as commanded,
    lurching, backwards, no reference), and a finite gradient at each kink."""
    cmd = np.array([0.01, 0.01, 0.01, 0.01, 0.01, 0.01, -0.01, 0.0, 1e-7, -0.02])
    meas = np.array([0.0, 0.004, 0.01, 0.015, 0.02, -0.003, -0.005, 0.01, 1e-7, -0.01])
    for power in (1.0, 2.0):
        got = controller.tracking_weight(jnp.asarray(meas), jnp.asarray(cmd), power)
        _close(got, nr.tracking_weight(meas, cmd, power), _TOL_LINALG, f"power {power}")
        want = np.array([0, 0.4, 1, 0.5, 0, 0, 0.5, 0, 0, 0.5]) ** power
        _close(got, want, _TOL_LINALG, f"power {power}: the pieces")
    assert np.all(
        np.asarray(controller.tracking_weight(jnp.asarray(meas), jnp.asarray(cmd), 0.0)) == 1
    )
    grad = jax.vmap(jax.grad(lambda m, c: controller.tracking_weight(m, c, 2.0), argnums=(0, 1)))
    for g in grad(jnp.asarray(meas), jnp.asarray(cmd)):
        assert np.all(np.isfinite(np.asarray(g)))
    # v_d · weight, the law's speed, at v_d = 0 (t = 0 of every run)
    speed = jax.grad(lambda c: c * controller.tracking_weight(jnp.asarray(0.01), c, 2.0))
    assert np.isfinite(float(speed(jnp.asarray(0.0))))


@pytest.mark.parametrize("n_sensors", [1, 2])
@pytest.mark.parametrize("scenario", _STEP_SCENARIOS, ids=lambda s: s.name)
def test_controller_step(scenario, n_sensors):
    """The default loop, the scenario static (Python branches); one block of B per seed."""
    inputs = [_random_step_inputs(np.random.default_rng(seed), n_sensors) for seed in SEEDS]
    state, meas = _concat([s for s, _ in inputs]), _concat([m for _, m in inputs])
    gains = _STEP_GAINS()
    new, qdot = jax.jit(jax.vmap(lambda s, m: controller.step(gains, s, m, scenario, _STEP_DT)))(
        state, meas
    )
    blocks = zip(_blocks(new, len(SEEDS)), _blocks(qdot, len(SEEDS)), strict=True)
    for seed, (s, m), (n, q) in zip(SEEDS, inputs, blocks, strict=True):
        _check_step_block(gains, s, m, n, q, scenario, _STEP_DT, f"{scenario.name}, seed {seed}")


@pytest.mark.parametrize("n_sensors", [1, 2])
def test_controller_step_with_every_loop_as_data(n_sensors):
    """Every scenario × loop in one batch, the flags as per-trial data (`ScenarioData`).

    One compilation instead of twelve; `tests/test_loops.py` checks the data path
    against the static one step by step.
    """
    cases = [(sc.with_loop(*loop), loop) for sc in _STEP_SCENARIOS for loop in _LOOPS]
    inputs = [_random_step_inputs(np.random.default_rng(SEEDS[0]), n_sensors) for _ in cases]
    state, meas = _concat([s for s, _ in inputs]), _concat([m for _, m in inputs])
    # float64 amplitudes, as the reference reads them from the `Scenario`s
    data = ScenarioData.stack([sc for sc, _ in cases], [B] * len(cases), dtype=np.float64)
    assert data.limit_stop is None  # (none of these loops slows down at the limits)
    gains = _STEP_GAINS()
    new, qdot = jax.jit(jax.vmap(lambda s, m, d: controller.step(gains, s, m, d, _STEP_DT)))(
        state, meas, data
    )
    for (sc, loop), (s, m), n, q in zip(
        cases, inputs, _blocks(new, len(cases)), _blocks(qdot, len(cases)), strict=True
    ):
        _check_step_block(gains, s, m, n, q, sc, _STEP_DT, f"{sc.name}, loop {loop}")
