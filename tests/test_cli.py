"""`jaxident reproduce` end to end at a tiny size: files, schema, agreement with the runner."""

import json

import numpy as np
import pytest

import jaxident as ji
from jaxident import cli, runner
from jaxident.gains_io import load_gains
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
    assert summary["loop"] == "safe"  # the paper's gains run the default loop
    assert summary["observation"] == "paper"  # the model of the analytic plant's joint
    assert summary["limit_stop"] is None  # the analytic plant has no joint limits
    # The numbers are the runner's for the same trials (last sample: the run is short).
    sc = ji.get_scenario("rotational")
    trials = ji.sample_trials(0, 2, estimate_t=False, estimate_k=True)
    trace, _, _ = runner.run(AnalyticPlant(), ji.paper_gains(), trials, sc, ji.Horizon(0.5))
    got = summary["scenarios"]["rotational"]["theta_k"]["at_25s"]["mean"]
    np.testing.assert_allclose(got, trace.theta_k[:, -1].mean(), rtol=0, atol=1e-6)


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
def test_reproduce_reports_at_another_time(tmp_path, capsys):
    """--report-at adds the errors at that time (and takes the tails there)."""
    args = ["reproduce", "--trials", "2", "--horizon", "1", "--scenarios", "rotational"]
    assert cli.main([*args, "--report-at", "0.5", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["report_at_s"] == 0.5
    s = summary["scenarios"]["rotational"]
    sc = ji.get_scenario("rotational")
    trials = ji.sample_trials(0, 2, estimate_t=False, estimate_k=True)
    trace, _, _ = runner.run(AnalyticPlant(), ji.paper_gains(), trials, sc, ji.Horizon(1.0))
    half = int(np.searchsorted(np.asarray(trace.time[0]), 0.5 - 1e-6))
    want = np.asarray(trace.theta_k)[:, half]
    np.testing.assert_allclose(s["theta_k"]["at_report"]["mean"], want.mean(), atol=1e-6)
    tail = s["tails"]["errors_at_report"]["theta_k"]
    np.testing.assert_allclose(tail["max"], want.max(), atol=1e-6)
    assert "## Mean at 0.5 s" in (tmp_path / "summary.md").read_text()
    # The preset runs the loop its file names, and the summary says so.
    assert cli.main([*args, "--gains", "tuned", "--out", str(tmp_path / "t")]) == 0
    tuned = json.loads((tmp_path / "t" / "summary.json").read_text())
    assert tuned["loop"] == "tracking"
    trace, _, _ = runner.run(
        AnalyticPlant(), load_gains("tuned"), trials, sc.with_loop("tracking"), ji.Horizon(1.0)
    )
    np.testing.assert_allclose(
        tuned["scenarios"]["rotational"]["theta_k"]["at_25s"]["mean"],
        np.asarray(trace.theta_k)[:, -1].mean(),
        atol=1e-6,
    )
    # Beyond the horizon: a one-line error naming the fix.
    assert cli.main([*args, "--report-at", "2", "--out", str(tmp_path / "b")]) == 2
    assert "raise --horizon or lower --report-at" in capsys.readouterr().err


def test_limit_stop_must_be_a_fraction_of_the_range(capsys):
    with pytest.raises(SystemExit):
        cli.main(["reproduce", "--limit-stop", "5"])
    err = capsys.readouterr().err
    assert "must be a fraction of the joint range in (0, 0.5), e.g. 0.05" in err and "'off'" in err
