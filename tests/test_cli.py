"""`jaxident reproduce` end to end at a tiny size: files, schema, agreement with the runner."""

import json

import numpy as np

import jaxident as ji
from jaxident import cli, runner
from jaxident.plants.analytic import AnalyticPlant


def test_reproduce_writes_summary_and_figures(tmp_path):
    rc = cli.main(["reproduce", "--trials", "2", "--horizon", "0.5", "--out", str(tmp_path)])
    assert rc == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    names = ["translational", "rotational", "simultaneous", "simultaneous_true_pc"]
    assert list(summary["scenarios"]) == names
    for name in names:
        assert (tmp_path / f"{name}.png").stat().st_size > 0
        s = summary["scenarios"][name]
        assert s["all_finite"] and s["joint_limits"] == {"min_margin": 0.5, "hit_trials": []}
    assert summary["scenarios"]["translational"]["theta_k"] is None
    assert "| simultaneous |" in (tmp_path / "summary.md").read_text()
    # The numbers are the runner's for the same trials (last sample: the run is short).
    sc = ji.get_scenario("rotational")
    trials = ji.sample_trials(0, 2, estimate_t=False, estimate_k=True)
    trace, _, _ = runner.run(AnalyticPlant(), ji.paper_gains(), trials, sc, ji.Horizon(0.5))
    got = summary["scenarios"]["rotational"]["theta_k"]["at_25s"]["mean"]
    np.testing.assert_allclose(got, trace.theta_k[:, -1].mean(), rtol=0, atol=1e-6)
