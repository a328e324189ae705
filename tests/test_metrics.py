"""Joint-limit margin and its report, against direct NumPy formulas."""

import jax.numpy as jnp
import numpy as np

from jaxident import metrics, report
from jaxident.scenarios import get_scenario
from jaxident.types import Trace


def _np_margin(q, lo, hi):
    fin = np.isfinite(lo) & np.isfinite(hi)
    if not fin.any():
        return 0.5
    return float(np.min(np.minimum(q[fin] - lo[fin], hi[fin] - q[fin]) / (hi[fin] - lo[fin])))


def test_limit_margin_matches_numpy():
    rng = np.random.default_rng(3)
    lo = np.array([-1.0, -2.0, -np.inf, 0.0, -np.inf])
    hi = np.array([1.0, 0.5, np.inf, 3.0, np.inf])
    for _ in range(20):
        q = rng.uniform(-2.5, 3.5, 5)
        got = float(metrics.limit_margin(jnp.asarray(q), jnp.asarray(lo), jnp.asarray(hi)))
        assert abs(got - _np_margin(q, lo, hi)) < 1e-6


def test_limit_margin_without_limits_is_half():
    inf = jnp.full(3, jnp.inf)
    assert float(metrics.limit_margin(jnp.zeros(3), -inf, inf)) == 0.5


def _trace(margins):
    n, s = margins.shape
    z = np.zeros((n, s))
    z3 = np.zeros((n, s, 3))
    return Trace(
        time=np.tile(np.arange(s) * 0.01, (n, 1)),
        theta_t=z,
        theta_k=z,
        pc_error=z,
        pc_error_perp=z,
        pc_error_c=z3,
        pc_error_e1=z3,
        t_hat=z3,
        k_hat=z3,
        p_hat=z3,
        f=z3[:, :, None],
        tau=z3[:, :, None],
        force_peak=z,
        qdot_peak=z,
        limit_margin=margins,
        pc_cov=np.tile(np.eye(3), (n, s, 1, 1)),
        pc_radius=z,
        pc_nees=z,
        pc_nees_perp=z,
        theta_t_bound=z,
        theta_k_bound=z,
    )


def test_report_names_the_trials_that_reach_a_limit():
    margins = np.full((4, 3000), 0.2)
    margins[1, 2000] = 0.5 * report.LIMIT_HIT_MARGIN  # touches a limit once
    margins[3, 10] = -0.01  # beyond a limit, but the trial is non-finite: not counted
    finite = np.array([True, True, True, False])
    s = report.scenario_summary(get_scenario("translational"), _trace(margins), finite, 1.0)
    assert s["joint_limits"]["hit_trials"] == [1]
    assert s["joint_limits"]["min_margin"] == 0.5 * report.LIMIT_HIT_MARGIN


def test_nees_matches_numpy_and_stays_finite_for_a_collapsed_covariance():
    """eᵀΣ⁻¹e against NumPy for a well-conditioned Σ; finite, ≥ 0 and floored at
    NEES_FLOOR_M for a singular or rounded-indefinite Σ (a non-finite NEES would
    mark the trial's trace non-finite)."""
    rng = np.random.default_rng(5)
    for _ in range(10):
        a = rng.normal(size=(3, 3)) * 0.05
        S = a @ a.T + 1e-3 * np.eye(3)
        e = rng.normal(size=3) * 0.05
        got = float(metrics.nees(jnp.asarray(S), jnp.asarray(e)))
        assert abs(got - e @ np.linalg.solve(S, e)) < 1e-4 * max(1.0, abs(got))
    u = np.array([0.0, 0.6, 0.8])
    for S in (0.01 * np.outer(u, u), 0.01 * np.outer(u, u) - 1e-9 * np.eye(3)):
        e = np.array([0.01, 0.0, 0.0])  # off the only direction Σ spans
        got = np.asarray(metrics.nees(jnp.asarray(S, jnp.float32), jnp.asarray(e, jnp.float32)))
        assert np.isfinite(got) and got >= 0
        assert abs(float(got) - (0.01 / metrics.NEES_FLOOR_M) ** 2) < 1e-3 * float(got)
