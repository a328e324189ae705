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
