"""The α sweep equals separate rollouts at each α (analytic plant, short horizon)."""

import jax
import numpy as np
import pytest

from jaxident import alpha_study, runner
from jaxident.plants.analytic import AnalyticPlant
from jaxident.rollout import Horizon
from jaxident.scenarios import get_scenario
from jaxident.trials import sample_trials
from jaxident.types import paper_gains

# The sweep and the runner compile different batch shapes, so float32
# rounding differs over 25 000 steps: ~1e-6 rad (m) in the errors at 25 s.
SWEEP_RTOL = 1e-4
SWEEP_ATOL = 1e-5
# Peak joint speeds are noise-driven (the PI loops pass the sensor noise to
# q̇ through the damped least squares): batching the gains alone moves them
# by up to 4e-5 rad/s in float32.
QDOT_ATOL = 1e-4
HORIZON = Horizon(seconds=25.5, record_hz=10.0)


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
def test_sweep_matches_one_rollout_per_alpha():
    plant = AnalyticPlant()
    sc = get_scenario("simultaneous")
    trials = sample_trials(5, 2, estimate_t=True, estimate_k=True)
    alphas = (0.0, 0.5, 1.0)
    res = alpha_study.alpha_sweep(plant, sc, trials, alphas, horizon=HORIZON)
    assert sorted(res) == list(alphas)
    for a in alphas:
        g = paper_gains()._replace(alpha=jax.numpy.asarray(a, np.float32))
        trace, finite, _ = runner.run(plant, g, trials, sc, HORIZON, chunk=2)
        assert finite.all() and res[a]["finite"] == 2
        at = int(np.searchsorted(trace.time[0], 25.0 - 1e-6))
        for f in ("theta_t", "theta_k", "pc_error"):
            np.testing.assert_allclose(
                res[a][f], getattr(trace, f)[:, at].mean(), SWEEP_RTOL, SWEEP_ATOL, err_msg=f
            )
        qd = np.max(trace.qdot_peak, -1)
        np.testing.assert_allclose(res[a]["qdot_peak"], qd.mean(), 0, QDOT_ATOL)
        np.testing.assert_allclose(res[a]["qdot_peak_max"], qd.max(), 0, QDOT_ATOL)
    # α only splits the motion between the arms: the split shows in the joint speeds.
    assert abs(res[0.0]["qdot_peak"] - res[0.5]["qdot_peak"]) > 100 * QDOT_ATOL


def test_sweep_rejects_alpha_outside_unit_interval_and_short_horizons():
    plant, sc = AnalyticPlant(), get_scenario("translational")
    trials = sample_trials(0, 1)
    with pytest.raises(ValueError, match=r"α must lie in \[0, 1\], got \[1\.5\]"):
        alpha_study.alpha_sweep(plant, sc, trials, [0.5, 1.5], horizon=HORIZON)
    with pytest.raises(ValueError, match="must reach 25 s"):
        alpha_study.alpha_sweep(plant, sc, trials, [0.5], horizon=Horizon(2.0))


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
def test_cli_writes_sweep_with_tuned_alpha(tmp_path):
    import json

    from jaxident import cli

    tuned = tmp_path / "tuned.json"
    tuned.write_text(json.dumps({"tuned": {"alpha": 0.3}}))
    argv = ["alpha", "--plant", "analytic", "--points", "3", "--trials", "2"]
    argv += ["--horizon", "25.5", "--tuned", str(tuned), "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    out = json.loads((tmp_path / "alpha_sweep.json").read_text())
    assert list(out["sweep"]) == ["0", "0.5", "1"] and list(out["tuned"]) == ["0.3"]
    assert out["sweep"]["0.5"]["finite"] == 2 and "theta_t" in out["tuned"]["0.3"]
    assert (tmp_path / "alpha_sweep.png").stat().st_size > 0
