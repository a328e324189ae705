"""Excitation design (docs/STUDIES.md §5): a tuning run of the reference motion, then the study."""

import json

import numpy as np
import pytest

from jaxident.cli import main as cli_main
from jaxident.studies import excitation


def test_reached_and_stays_below():
    t = np.arange(6.0)
    assert excitation.reached(t, np.array([5.0, 3.0, 1.0, 2.0, 0.5, 0.4]), 1.0) == 2.0
    assert excitation.reached(t, np.full(6, 2.0), 1.0) is None
    assert excitation.stays_below(t, np.array([5.0, 0.5, 2.0, 1.0, 0.5, 0.4]), 1.0) == 3.0
    assert excitation.stays_below(t, np.array([5.0, 0.5, 0.5, 0.5, 0.5, 2.0]), 1.0) is None


def test_study_refuses_a_run_without_a_tuned_motion(tmp_path):
    (tmp_path / "tuned.json").write_text(json.dumps({"tuned": {}}))
    with pytest.raises(SystemExit, match="tuned no reference motion; tune with --free v_amp"):
        excitation.main(["--run", str(tmp_path), "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="no tuned.json"):
        excitation.main(["--run", str(tmp_path / "none")])


@pytest.mark.slow  # a tuning run (grad compile) and a study batch: ~2.5 min on 2 cores
def test_tune_the_motion_then_compare_it(tmp_path, capsys):
    run = tmp_path / "run"
    args = "tune --scenario simultaneous --free v_amp,w_amp,freq_hz,w_freq_ratio --time-power 0"
    args += f" --horizon 2 --batch 2 --steps 2 --val-trials 2 --val-every 1 --out {run}"
    assert cli_main(args.split()) == 0
    tuned = json.loads((run / "tuned.json").read_text())
    ref = tuned["reference"]
    assert ref["paper"] == {"v_amp": 0.01, "w_amp": 0.05, "freq_hz": 0.1, "w_freq_ratio": 2.0}
    moved = [k for k in ref["paper"] if abs(ref["tuned"][k] / ref["paper"][k] - 1) > 1e-3]
    assert moved, f"two Adam steps moved no reference parameter: {ref}"
    # The gains were not free: the tuned gains are the paper's.
    assert tuned["tuned"] == tuned["paper"]

    out = tmp_path / "study"
    assert (
        excitation.main(["--run", str(run), "--trials", "4", "--horizon", "3", "--out", str(out)])
        == 0
    )
    res = json.loads((out / "excitation.json").read_text())
    assert res["motions"]["tuned"] == pytest.approx(ref["tuned"])
    for name in ("paper", "tuned"):
        row = res["results"][name]
        assert row["finite"] == 4
        for q in ("theta_t", "theta_k", "pc_error"):
            assert np.isfinite(row[q]["at_5s"])
    # The paper motion reaches its own 25 s level (here: the last sample's) by definition.
    assert res["results"]["paper"]["theta_t"]["mean_reaches_paper_25s_at_s"] is not None
    assert (out / "excitation.png").stat().st_size > 10_000
