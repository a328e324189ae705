"""The controller's reported uncertainty (docs/ALGORITHM.md §2.9) on cases with a known answer."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxident import uncertainty
from jaxident.testing import numpy_ref as nr

# float32 angles near 1e-3 rad carry about 1e-6 relative error; the bound is
# a product of a few of them.
_RTOL = 1e-4
PERIOD, DT = 5.0, 0.01


def _axis(theta):
    """A unit vector at angle ``theta`` from e_z, in the x-z plane."""
    return jnp.stack([jnp.sin(theta), 0.0 * theta, jnp.cos(theta)]).astype(jnp.float32)


def _run(theta_of_t, n_periods, moving_k=False):
    """Bounds over ``n_periods`` for an estimate t̂ at angle θ(t) from its limit e_z."""
    t0 = _axis(jnp.asarray(theta_of_t(0.0)))
    k0 = _axis(jnp.asarray(0.3))
    unc = uncertainty.init(0.1, 0.5, (0.3, 0.02), t0, k0)
    steps = int(round(n_periods * PERIOD / DT))

    def body(u, i):
        time = (i + 1) * DT  # the time of the new estimate
        end = jnp.floor((time + 0.5 * DT) / PERIOD) > jnp.floor((time - 0.5 * DT) / PERIOD)
        t_new = _axis(theta_of_t(time))
        k_new = _axis(0.3 + 0.01 * time) if moving_k else k0
        u = uncertainty.mark_step(u, t_new, k_new, time, end)
        return u, uncertainty.angle_bound(u, time, PERIOD)

    _, bounds = jax.lax.scan(body, unc, jnp.arange(steps, dtype=jnp.float32))
    return np.asarray(bounds), (np.arange(steps) + 1) * DT


def test_geometric_convergence_gives_the_remaining_angle():
    """θ(t) = θ0 r^(t/T): after two periods the bound is 1.5 × θ(t), the angle still to go."""
    theta0, r = 0.15, 0.6
    theta = lambda t: theta0 * r ** (t / PERIOD)
    bounds, t = _run(theta, 6)
    prior = t < 2 * PERIOD - DT
    np.testing.assert_array_equal(bounds[prior, 0], 0.5)  # the prior before two periods
    later = t > 2 * PERIOD + DT
    want = uncertainty.TAIL_FACTOR * theta0 * r ** (t[later] / PERIOD)
    np.testing.assert_allclose(bounds[later, 0], want, rtol=_RTOL)
    # k̂ never moves: a DOF the run does not estimate is reported exact.
    np.testing.assert_array_equal(bounds[later, 1], 0.0)


def test_not_converging_falls_back_to_the_prior():
    """Steps that do not shrink (ratio ≥ RATIO_MAX) say nothing: the bound is the prior."""
    bounds, t = _run(lambda t: 0.4 - 0.01 * t, 5, moving_k=True)
    np.testing.assert_array_equal(bounds[:, 0], 0.5)
    np.testing.assert_array_equal(bounds[:, 1], 0.5)


def test_bound_never_exceeds_the_prior():
    theta = lambda t: 0.45 * 0.85 ** (t / PERIOD)  # the tail 0.45·… × 1.5 > the prior 0.5
    bounds, _ = _run(theta, 4)
    assert bounds.max() <= 0.5 and np.all(np.isfinite(bounds))


def test_angle_bound_matches_numpy():
    """The bound from random marks, ratios on both sides of RATIO_MAX and some DOF at rest."""
    rng = np.random.default_rng(7)
    B = 64
    base = rng.normal(size=(B, 1, 2, 3))
    steps = rng.normal(size=(B, 3, 2, 3)) * rng.uniform(0.0, 0.2, size=(B, 3, 2, 1))
    steps[: B // 8] = 0.0  # at rest: bound 0 once informed
    marks = base + np.cumsum(steps, axis=1)
    marks /= np.linalg.norm(marks, axis=-1, keepdims=True)
    mark_time = rng.uniform(0.0, 20.0, size=B)
    unc = {
        "marks": marks,
        "periods": rng.integers(0, 5, size=B).astype(float),
        "mark_time": mark_time,
        "angle_bound0": np.full(B, 0.5),
    }
    time = mark_time + rng.uniform(0.0, PERIOD, size=B)
    with jax.enable_x64(True):
        u = uncertainty.init(0.1, 0.5, (0.3, 0.02), jnp.ones(3), jnp.ones(3))
        u = jax.vmap(lambda m, n, s: u._replace(marks=m, periods=n, mark_time=s))(
            jnp.asarray(marks), jnp.asarray(unc["periods"]), jnp.asarray(mark_time)
        )
        got = jax.vmap(uncertainty.angle_bound, (0, 0, None))(u, jnp.asarray(time), PERIOD)
    want = nr.angle_bound(unc, time, PERIOD, uncertainty.TAIL_FACTOR, uncertainty.RATIO_MAX)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-9, atol=1e-12)
    assert 0.0 < np.mean(want == 0.5) < 1.0 and np.any(want == 0.0)


@pytest.mark.parametrize("n_sensors", [1, 2])
@pytest.mark.parametrize("robust", [False, True])
def test_pc_covariance_step_matches_numpy(n_sensors, robust):
    """Σ one step on against the NumPy reference (which uses scalar rows for robust)."""
    rng = np.random.default_rng(n_sensors + 2 * robust)
    L = rng.normal(size=(3, 3))
    Sigma = 1e-3 * (L @ L.T + np.eye(3))
    w1 = rng.normal(size=3) * 0.2
    P_pred = np.eye(3) + 0.1 * (L + L.T) / 4
    f = rng.normal(size=(n_sensors, 3)) * 3
    p_s = rng.normal(size=(n_sensors, 3)) * 0.3
    p_hat = rng.normal(size=3) * 0.3
    k = np.array([0.0, 0.6, 0.8])
    Q, dt = 250.0 * np.eye(3), 1e-3
    std = np.array([0.3, 0.02])
    with jax.enable_x64(True):
        from jaxident import kalman

        y, C = kalman.observation_model(jnp.asarray(f), jnp.zeros((n_sensors, 3)), jnp.asarray(p_s))
        Q_blk = jax.scipy.linalg.block_diag(*([jnp.asarray(Q)] * n_sensors))
        axis = jnp.asarray(k) if robust else None
        if robust:
            y, C, Q_blk = kalman.axis_observation(y, C, Q_blk, axis)
        A = kalman.process_model(jnp.zeros(3), jnp.concatenate([jnp.zeros(3), jnp.asarray(w1)]))[0]
        _, _, K = kalman.update(jnp.zeros(3), jnp.asarray(P_pred), y, C, Q_blk, dt, True)
        got = uncertainty.pc_covariance_step(
            jnp.asarray(Sigma), A, K, C, jnp.asarray(p_hat), jnp.asarray(p_s),
            jnp.asarray(std), dt, axis,
        )  # fmt: skip
    _, _, K, C_ref = nr.kalman_update(
        np.zeros(3), P_pred, f, np.zeros((n_sensors, 3)), p_s, Q, dt,
        k if robust else None, return_gain=True,
    )  # fmt: skip
    want = nr.pc_covariance_step(Sigma, w1, K, C_ref, p_hat, p_s, std, dt, k if robust else None)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-9, atol=1e-15)
