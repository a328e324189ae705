"""The discrete joint-location filter as an integrator of the Kalman–Bucy filter (13).

- predict/update at small dt follows the Riccati flow
  Ṗ = A P + P Aᵀ + R − P Cᵀ Q⁻¹ C P integrated by `scipy.integrate.solve_ivp`,
  with the error of a first-order scheme (halving dt halves it);
- for constant A, C its fixed point is the CARE solution of
  `scipy.linalg.solve_continuous_are` (a = Aᵀ, b = Cᵀ, q = R, r = Q);
- P stays symmetric positive definite over long runs with large steps;
- the estimate converges to the true joint under persistent excitation.
The paper's names are kept: Q observes, R drives the process.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from jaxident import kalman
from jaxident.geometry import skew
from jaxident.testing import numpy_ref as nr

pytestmark = pytest.mark.usefixtures("x64")

# Reference ODE solution: far below the first-order error being measured.
_RTOL_IVP = 1e-11
# Halving dt must halve the error of the first-order splitting: ratio in
# [0.5 − δ, 0.5 + δ].
_ORDER_RATIO = (0.45, 0.55)
# Discrete fixed point vs CARE: an O(dt) bias; relative bound per unit dt
# (measured: 0.13 with two sensors, 2.6 with one sensor and a rotating A).
_CARE_REL_PER_DT = 5.0
# Joint-location convergence under persistent excitation (fraction of the
# initial error left after the run).
_PC_CONVERGED = 1e-2

_HORIZON = 2.0  # [s] of the Riccati-flow comparison


def _forces(t):
    """Two sensors' forces turning in direction (persistent excitation)."""
    f_a = np.array([2.0 * np.cos(1.3 * t), 2.0 * np.sin(1.3 * t), 0.5 + np.sin(0.7 * t)])
    f_b = np.array([0.3, 1.0 + 0.5 * np.cos(2.1 * t), -1.5])
    return np.stack([f_a, f_b])


def _A(t, rotating):
    w = np.array([0.3, -0.2, 0.5]) * (1.0 + (0.5 * np.sin(1.7 * t) if rotating else 0.0))
    return nr.skew(w)


def _C(t):
    return (-nr.skew(_forces(t))).reshape(-1, 3)


def _problem(seed):
    rng = np.random.default_rng(seed)
    Q = np.diag(rng.uniform(0.5, 2.0, size=3))  # per-sensor observation covariance
    Q_blk = scipy.linalg.block_diag(Q, Q)
    R = 0.05 * np.eye(3)
    M = rng.normal(size=(3, 3))
    P0 = M @ M.T + np.eye(3)
    return Q, Q_blk, R, P0


def _discrete_flow(P0, Q_blk, R, dt, T, rotating):
    """P after T seconds of kalman.predict + kalman.update with A(t), C(t)."""
    n = round(T / dt)
    ts = np.arange(n) * dt
    As = jnp.asarray(np.stack([_A(t, rotating) for t in ts]))
    # The update at the end of step k sees the measurement at t_{k+1}.
    Cs = jnp.asarray(np.stack([_C(t + dt) for t in ts]))

    def body(P, AC):
        A, C = AC
        z = jnp.zeros(3, P.dtype)
        _, P = kalman.predict(z, P, A, z, jnp.asarray(R), dt)
        _, P = kalman.update(z, P, jnp.zeros(C.shape[0], P.dtype), C, jnp.asarray(Q_blk), dt)
        return P, None

    P, _ = jax.jit(lambda P0, As, Cs: jax.lax.scan(body, P0, (As, Cs)))(jnp.asarray(P0), As, Cs)
    return np.asarray(P)


def _ivp_flow(P0, Q_blk, R, T, rotating):
    Qi = np.linalg.inv(Q_blk)

    def rhs(t, p):
        P = p.reshape(3, 3)
        A, C = _A(t, rotating), _C(t)
        return (A @ P + P @ A.T + R - P @ C.T @ Qi @ C @ P).ravel()

    sol = scipy.integrate.solve_ivp(
        rhs, (0.0, T), P0.ravel(), method="DOP853", rtol=_RTOL_IVP, atol=1e-13, dense_output=True
    )
    assert sol.success
    return sol


@pytest.mark.parametrize("rotating", [False, True], ids=["constant_A", "time_varying_A"])
def test_discrete_filter_follows_riccati_flow(rotating):
    """First-order splitting: ‖P_dt(T) − P(T)‖ ≤ dt · T · sup_[T/2, T] ‖P̈‖, and ∝ dt.

    One step of predict + update differs from the exact flow by O(dt²) (the
    Euler/Lie-splitting local error ½ dt² P̈ plus the O(dt²) of the discrete
    gain). The flow contracts (the observation term forgets the initial
    condition at a rate ≥ λ_min(P Cᵀ Q⁻¹ C)), so the errors committed during
    the initial transient, where P̈ is large, are damped by T; what remains is
    at most the sum of the local errors over the last half, ¼ dt T sup‖P̈‖:
    the bound below has a factor 4 of margin.
    """
    Q, Q_blk, R, P0 = _problem(0)
    sol = _ivp_flow(P0, Q_blk, R, _HORIZON, rotating)
    P_ref = sol.y[:, -1].reshape(3, 3)

    # sup‖P̈‖ over [T/2, T] along the reference, by differences of its dense output.
    tt = np.linspace(0.0, _HORIZON, 801)
    Pd = np.gradient(sol.sol(tt), tt, axis=1)
    Pdd = np.gradient(Pd, tt, axis=1)
    sup_Pdd = float(np.max(np.abs(Pdd[:, tt >= _HORIZON / 2])))

    errs = []
    for dt in (2e-3, 1e-3, 5e-4):
        P = _discrete_flow(P0, Q_blk, R, dt, _HORIZON, rotating)
        err = float(np.max(np.abs(P - P_ref)))
        assert err <= dt * _HORIZON * sup_Pdd, f"dt={dt}: error {err:.3e} above the O(dt) bound"
        errs.append(err)
    for coarse, fine in zip(errs, errs[1:], strict=False):
        ratio = fine / coarse
        lo, hi = _ORDER_RATIO
        assert lo <= ratio <= hi, f"halving dt changed the error by {ratio:.3f}, not ½: {errs}"


@pytest.mark.parametrize("case", ["two_sensors", "one_sensor_rotating"])
def test_fixed_point_is_the_care_solution(case):
    """Constant (A, C) observable: the discrete P converges to the CARE solution.

    Observable pairs: two sensors with non-parallel forces (C has full column
    rank), or one sensor (C = −S(f) of rank 2) with A = S(ω), ω ∦ f, which
    turns the unobserved direction into the observed ones.
    """
    Q = 1.5 * np.eye(3)
    R = 0.05 * np.eye(3)
    if case == "two_sensors":
        f = np.array([[2.0, 0.0, 0.5], [0.0, 1.0, -1.0]])
        A = nr.skew(np.array([0.0, 0.0, 0.0]))
    else:
        f = np.array([[2.0, 0.0, 0.0]])
        A = nr.skew(np.array([0.0, 1.0, 0.5]))
    C = (-nr.skew(f)).reshape(-1, 3)
    Q_blk = scipy.linalg.block_diag(*([Q] * f.shape[0]))
    # Ṗ = AP + PAᵀ + R − PCᵀQ⁻¹CP = 0  ⇔  aᵀX + Xa − X b r⁻¹ bᵀ X + q = 0 with:
    P_care = scipy.linalg.solve_continuous_are(a=A.T, b=C.T, q=R, r=Q_blk)
    rhs = kalman.riccati_rhs(jnp.asarray(P_care), jnp.asarray(A), jnp.asarray(C), Q_blk, R)
    assert float(jnp.max(jnp.abs(rhs))) < 1e-10 * np.max(np.abs(P_care))

    errs = []
    for dt in (2e-3, 1e-3):
        n = round(60.0 / dt)  # many time constants of the Riccati flow

        def body(P, _, dt=dt):
            z = jnp.zeros(3, P.dtype)
            _, P = kalman.predict(z, P, jnp.asarray(A), z, jnp.asarray(R), dt)
            y = jnp.zeros(C.shape[0], P.dtype)
            _, P = kalman.update(z, P, y, jnp.asarray(C), jnp.asarray(Q_blk), dt)
            return P, None

        P, _ = jax.jit(lambda P0, body=body, n=n: jax.lax.scan(body, P0, None, length=n))(
            jnp.eye(3)
        )
        P = np.asarray(P)
        err = float(np.max(np.abs(P - P_care)) / np.max(np.abs(P_care)))
        assert err <= _CARE_REL_PER_DT * dt, f"dt={dt}: relative distance to CARE {err:.3e}"
        errs.append(err)
    # The bias of the discrete fixed point is O(dt).
    assert errs[1] < 0.6 * errs[0], errs


@pytest.mark.parametrize("dt", [0.05, 1.0, 20.0])
def test_covariance_stays_spd_with_large_steps(dt):
    """Joseph form + symmetrisation: P symmetric with eigenvalues > 0 for any dt."""
    rng = np.random.default_rng(3)
    n = 5000
    ws = jnp.asarray(rng.normal(size=(n, 3)))
    fs = jnp.asarray(rng.normal(size=(n, 1, 3)) * 10.0 ** rng.uniform(-3, 1, size=(n, 1, 1)))
    Q = jnp.asarray(250.0 * np.eye(3))
    R = jnp.asarray(0.01 * np.eye(3))

    def body(P, wf):
        w, f = wf
        z = jnp.zeros(3, P.dtype)
        _, P = kalman.predict(z, P, skew(w), z, R, dt)
        y, C = kalman.observation_model(f, jnp.zeros_like(f), jnp.zeros_like(f))
        _, P = kalman.update(z, P, y, C, Q, dt)
        return P, (P, jnp.linalg.eigvalsh(P))

    _, (Ps, eigs) = jax.jit(lambda P0: jax.lax.scan(body, P0, (ws, fs)))(jnp.eye(3))
    Ps, eigs = np.asarray(Ps), np.asarray(eigs)
    assert np.all(np.isfinite(Ps))
    assert np.array_equal(Ps, np.swapaxes(Ps, -1, -2)), "P lost its symmetry"
    assert np.all(eigs > 0.0), f"smallest eigenvalue {eigs.min():.3e}"


@pytest.mark.parametrize("n_sensors", [1, 2])
def test_filter_converges_under_persistent_excitation(n_sensors):
    """Exact observations y = C p_c of forces turning in direction: p̂ → p_c.

    The rod arm moves (A = S(ω1) ≠ 0), so the true joint moves with it,
    ṗ_c = ω1 × (p_c − p1) + ṗ1, and the predict step must track it. Without
    excitation (one sensor, a force of constant direction, no rotation) the
    error along f is unobservable and stays (checked too, so that the test
    can fail).
    """
    dt, T = 1e-3, 20.0
    n = round(T / dt)
    ts = np.arange(n + 1) * dt

    def run(turning, v1):
        p1 = np.array([0.4, 0.1, 0.8]) + ts[:, None] * v1[:3]
        R1 = nr.rodrigues(ts[:, None] * v1[3:])
        p_c = p1 + np.einsum("tij,j->ti", R1, np.array([0.2, 0.05, -0.1]))  # fixed in the rod
        p2 = np.broadcast_to(np.array([0.55, 0.15, 0.85]), p1.shape)
        p_s = np.stack([p2, p1], 1)[:, :n_sensors]
        f = np.stack([_forces(t if turning else 0.0) for t in ts])[:, :n_sensors]
        tau = np.cross(p_c[:, None] - p_s, f)  # eq. (9) at the true joint
        Q = jnp.asarray(0.1 * np.eye(3))
        R = jnp.asarray(1e-6 * np.eye(3))
        p1j, fj, tauj, psj, v1j = map(jnp.asarray, (p1, f, tau, p_s, v1))

        def step(carry, k):
            p_hat, P = carry
            out = kalman.filter_step(
                p_hat, P, p1j[k], v1j, fj[k + 1], tauj[k + 1], psj[k + 1], Q, R, dt
            )
            return out, None

        scan = lambda p0: jax.lax.scan(step, (p0, jnp.eye(3)), jnp.arange(n))[0]
        p_hat, _ = jax.jit(scan)(jnp.asarray(p2[0]))
        return np.asarray(p_hat), p_c, f, np.linalg.norm(p_c[0] - p2[0])

    v1 = np.array([0.01, -0.02, 0.005, 0.05, 0.02, -0.04])
    p_hat, p_c, _, e0 = run(turning=True, v1=v1)
    err = np.linalg.norm(p_c[-1] - p_hat)
    assert err < _PC_CONVERGED * e0, f"error {err:.3e} of initial {e0:.3e}"

    if n_sensors == 1:
        v1[3:] = 0.0
        p_hat, p_c, f, e0 = run(turning=False, v1=v1)
        u = nr.unit(f[-1, 0])
        along0 = np.dot(p_c[0] - np.array([0.55, 0.15, 0.85]), u)  # p̂(0) = p2
        along = np.dot(p_c[-1] - p_hat, u)
        assert abs(along0) > 0.05 * e0
        np.testing.assert_allclose(along, along0, rtol=1e-3, err_msg="unobservable error changed")


# --observation robust: projected rows vs one scalar row per sensor (float64).
_AXIS_UPDATE_ATOL = 1e-12


@pytest.mark.parametrize("n_sensors", [1, 2])
def test_axis_observation_is_the_scalar_update_on_the_torque_about_k(n_sensors):
    """`axis_observation` keeps the shapes of (12) and gives exactly the Kalman update
    with the rows kᵀ(τ_s − S(f_s) p_s) and variance kᵀQk alone (the reference's form)."""
    rng = np.random.default_rng(n_sensors)
    f, tau, ps = (rng.normal(size=(n_sensors, 3)) for _ in range(3))
    A = rng.normal(size=(3, 3))
    P = A @ A.T + np.eye(3)
    p = rng.normal(size=3)
    k = rng.normal(size=3)
    k /= np.linalg.norm(k)
    Q, dt = np.diag([2.0, 3.0, 5.0]), 0.1
    y, C = kalman.observation_model(jnp.asarray(f), jnp.asarray(tau), jnp.asarray(ps))
    Q_blk = jax.scipy.linalg.block_diag(*([jnp.asarray(Q)] * n_sensors))
    yk, Ck, Qk = kalman.axis_observation(y, C, Q_blk, jnp.asarray(k))
    assert yk.shape == y.shape and Ck.shape == C.shape and Qk.shape == Q_blk.shape
    got = kalman.update(jnp.asarray(p), jnp.asarray(P), yk, Ck, Qk, dt)
    want = nr.kalman_update(p, P, f, tau, ps, Q, dt, axis=k)
    paper = nr.kalman_update(p, P, f, tau, ps, Q, dt)
    for g, w, pp in zip(got, want, paper, strict=True):
        np.testing.assert_allclose(np.asarray(g), w, rtol=0, atol=_AXIS_UPDATE_ATOL)
        assert np.max(np.abs(w - pp)) > 1e-3  # the two models differ here


def test_the_torque_about_k_is_free_of_transmitted_torque():
    """On the analytic plant (noise-free, no friction about k), the row kᵀ(τ − S(f) p_e2)
    is explained by the true joint exactly, with a line contact and the hinge's own
    reaction loaded; the paper's three rows are not (docs/ALGORITHM.md §2.8)."""
    import jaxident
    from jaxident.plants.analytic import AnalyticPlant

    plant = AnalyticPlant()
    ranges = jaxident.TrialRanges().with_physics(
        line_offset=0.02, sigma_f=0.0, sigma_tau=0.0, friction_t=0.0
    )
    trials = jaxident.sample_trials(3, 4, ranges, dtype=jnp.float64)
    state = jax.vmap(plant.reset)(trials)
    qd = np.random.default_rng(3).normal(size=(4, 12)) * np.array(([0.05] * 3 + [2.0] * 3) * 2)
    for _ in range(3):
        state = jax.vmap(plant.step)(state, jnp.asarray(qd))
    meas, truth = jax.vmap(plant.measure)(state), jax.vmap(plant.truth)(state)
    f, tau, p2 = np.asarray(meas.f[:, 0]), np.asarray(meas.tau[:, 0]), np.asarray(meas.p2)
    residual = tau - np.cross(np.asarray(truth.p_c) - p2, f)  # what (9) leaves unexplained
    k = np.asarray(truth.k)
    about_k = np.abs(np.sum(residual * k, -1))
    assert np.all(np.linalg.norm(residual, axis=-1) > 1e-2)  # torque is transmitted
    assert np.all(about_k < 1e-9 * np.linalg.norm(tau, axis=-1)), about_k


def test_axis_observation_switched_off_is_the_paper_model_exactly():
    """In a batch mixing the models the flag selects the projector, not a second filter:
    off, y, C and blockdiag(Q, …) come back bit for bit; on, as with the static axis."""
    rng = np.random.default_rng(7)
    f, tau, ps = (jnp.asarray(rng.normal(size=(2, 3))) for _ in range(3))
    k = jnp.asarray([0.6, 0.0, 0.8])
    y, C = kalman.observation_model(f, tau, ps)
    Q_blk = jax.scipy.linalg.block_diag(*([jnp.diag(jnp.asarray([2.0, 3.0, 5.0]))] * 2))
    off = jax.jit(kalman.axis_observation)(y, C, Q_blk, k, jnp.asarray(False))
    for got, want in zip(off, (y, C, Q_blk), strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    on = jax.jit(kalman.axis_observation)(y, C, Q_blk, k, jnp.asarray(True))
    for got, want in zip(on, kalman.axis_observation(y, C, Q_blk, k), strict=True):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=0, atol=1e-15)
