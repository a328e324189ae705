"""The uncertainty of p̂_c (docs/STUDIES.md §4): the filter-as-run covariance against Monte Carlo."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxident import kalman, uncertainty
from jaxident.studies import coverage

# Monte-Carlo sample size and the tolerance it allows: the relative standard
# error of a variance estimate from N samples is √(2/N) (1 % at 20 000); a
# 5 % bound is five of those.
N_SAMPLES = 20_000
MC_RTOL = 0.05


def _sample_cov(x):
    x = x - x.mean(0)
    return x.T @ x / (x.shape[0] - 1)


def test_error_covariance_step_matches_monte_carlo():
    """Σ after 40 periods equals the covariance of errors propagated sample by sample."""
    rng = np.random.default_rng(0)
    dt, steps = 1e-2, 40
    A = 0.5 * rng.normal(size=(3, 3))
    C = rng.normal(size=(3, 3))
    K = 0.3 * rng.normal(size=(3, 3))
    L = rng.normal(size=(3, 3))
    Q_true = 1e-2 * (L @ L.T + np.eye(3)) * dt  # intensity: per-sample covariance Q/dt
    R_true = 0.5 * np.diag([1.0, 2.0, 3.0])
    Sigma0 = np.diag([0.04, 0.09, 0.01])

    Sigma = jnp.asarray(Sigma0)
    step = jax.jit(kalman.error_covariance_step)
    for _ in range(steps):
        Sigma = step(Sigma, A, K, C, Q_true, R_true, dt)

    e = rng.multivariate_normal(np.zeros(3), Sigma0, N_SAMPLES)
    Phi, IKC = np.eye(3) + dt * A, np.eye(3) - K @ C
    for _ in range(steps):
        w = rng.multivariate_normal(np.zeros(3), dt * R_true, N_SAMPLES)
        v = rng.multivariate_normal(np.zeros(3), Q_true / dt, N_SAMPLES)
        e = (e @ Phi.T + w) @ IKC.T - v @ K.T
    emp = _sample_cov(e)
    scale = np.sqrt(np.outer(np.diag(emp), np.diag(emp)))  # compare entries relative to σ_i σ_j
    np.testing.assert_array_less(np.abs(np.asarray(Sigma) - emp) / scale, MC_RTOL)


def test_observation_noise_is_the_residual_of_eq_12():
    """y − C p_c of (12) with noisy f and τ has the covariance `residual_covariance` gives."""
    rng = np.random.default_rng(1)
    p_c, p_s = np.array([0.5, 0.1, 0.8]), np.array([0.45, 0.25, 0.82])
    f = np.array([1.0, -2.0, 0.5])
    tau = np.cross(p_c - p_s, f)  # the virtual stick (9): τ = r × f
    sig_f, sig_tau = 0.3, 0.02
    f_n = f + sig_f * rng.normal(size=(N_SAMPLES, 3))
    tau_n = tau + sig_tau * rng.normal(size=(N_SAMPLES, 3))
    obs = jax.vmap(lambda fi, ti: kalman.observation_model(fi[None], ti[None], p_s[None]))
    y, C = obs(jnp.asarray(f_n), jnp.asarray(tau_n))
    res = np.asarray(y - jnp.einsum("nij,j->ni", C, p_c))
    want = np.asarray(uncertainty.residual_covariance(jnp.asarray(p_c - p_s), sig_f, sig_tau))
    emp = _sample_cov(res)
    scale = np.sqrt(np.outer(np.diag(emp), np.diag(emp)))
    np.testing.assert_array_less(np.abs(want - emp) / scale, MC_RTOL)
    assert np.abs(res.mean(0)).max() < 4 * np.sqrt(np.diag(emp).max() / N_SAMPLES)


@pytest.mark.slow
def test_raw_covariance_over_covers_and_sigma_is_finite():
    """The study's claims at small size: the paper's P is far too large an uncertainty
    (median NEES well below χ²₃'s median 2.37), the NIS-scaled one far too small."""
    r = coverage.run(trials=8, seed=0, horizon_s=5.0, sigma0=coverage.SIGMA0_M)
    assert r["observation"] == "paper" and r["limit_stop"] is None  # the analytic defaults
    for name in coverage.SCENARIOS:
        at = r["scenarios"][name]["at_5s"]
        assert at["raw"]["coverage"] == 1.0 and at["raw"]["median_nees"] < 0.3, at
        assert at["nis"]["median_nees"] > 100, at
        assert np.isfinite(at["sigma"]["median_nees"]), at


# --observation robust at 16 trials, 10 s (100 trials: docs/STUDIES.md §4): Σ
# covers 98 % (off the axis 97 %) against the paper model's 6 %.
_ROBUST_MIN_COVERAGE = 0.9
_ROBUST_MAX_MEDIAN_NEES = 3.0  # χ²₃ median 2.37, χ²₂ median 1.39 when calibrated
_PAPER_MAX_COVERAGE = 0.5


@pytest.mark.slow
def test_sigma_is_calibrated_in_rotation_once_the_hinge_torque_is_ignored():
    """In rotation the paper's rows read the hinge's reaction torque as a lever arm and
    Σ covers almost no trial; with the torque-about-k̂ row only it covers them."""
    at = {
        obs: coverage.run(16, 0, 10.0, coverage.SIGMA0_M, obs, ("rotational",))["scenarios"][
            "rotational"
        ]["at_10s"]
        for obs in ("paper", "robust")
    }
    assert at["paper"]["sigma"]["coverage"] <= _PAPER_MAX_COVERAGE, at["paper"]
    for m in ("sigma", "sigma_off_axis"):
        r = at["robust"][m]
        assert r["coverage"] >= _ROBUST_MIN_COVERAGE, (m, r)
        assert r["median_nees"] < _ROBUST_MAX_MEDIAN_NEES, (m, r)
