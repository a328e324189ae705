"""The one-sensor-or-two study (docs/STUDIES.md §2): its observability measure, its
convergence time, and the command's JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxident.studies import sensors

GRAMIAN_RTOL = 1e-9  # float64 NumPy on both sides


def test_gramian_of_one_force_direction_is_singular_and_of_two_is_not():
    """λ_min of Σ_s (|f_s|² I − f_s f_sᵀ): 0 for one fixed force (−S(f) has f in its
    null space); for f_1 = a e_x, f_2 = b e_y the sum is diag(b², a², a² + b²)."""
    t = np.linspace(0.0, 10.0, 101)
    a, b = 3.0, 2.0
    f = np.zeros((1, t.size, 2, 3))
    f[..., 0, 0], f[..., 1, 1] = a, b
    one = sensors.gramian_lambda_min(t, f[:, :, :1], times_s=(5.0,))
    two = sensors.gramian_lambda_min(t, f, times_s=(5.0, 10.0))
    assert abs(one["at_5s"]) < 1e-12
    # Σ_k over the samples up to T (cumulative sum times Δt), divided by T.
    for T in (5.0, 10.0):
        k = int(np.searchsorted(t, T - 1e-6))
        expected = min(a * a, b * b) * (k + 1) * (t[1] - t[0]) / t[k]
        np.testing.assert_allclose(two[f"at_{T:g}s"], expected, rtol=GRAMIAN_RTOL)
    assert sensors.force_angle_sine(f) == 1.0


def test_convergence_time_is_the_start_of_the_last_stay_below():
    t = np.arange(6.0)
    x = np.array([[0.2, 0.01, 0.2, 0.01, 0.01, 0.01], [0.2] * 6, [0.01] * 6])
    np.testing.assert_array_equal(sensors.convergence_time(t, x, 0.05), [3.0, np.inf, 0.0])
    summary = sensors.convergence_summary(t, x, 0.05)
    assert summary == {"converged": 2 / 3, "median_convergence_s": 3.0}


@pytest.mark.slow  # nine analytic compilations: about 60 s on the 2-core CPU
def test_the_command_writes_both_sensor_counts_with_its_settings(tmp_path):
    out = tmp_path / "sensors"
    argv = ["--trials", "2", "--horizon", "1", "--out", str(out)]
    assert sensors.main(argv) == 0
    data = json.loads((out / "sensors.json").read_text())
    # The analytic plant's defaults: the paper's observation, no joint-limit slow-down.
    assert (data["limit_stop"], data["loop"]) == (None, "safe")
    assert data["observation"] == dict.fromkeys(sensors.SCENARIOS, "paper")
    assert set(data["scenarios"]) == set(sensors.SCENARIOS)
    for rows in data["scenarios"].values():
        assert set(rows) == {"1_sensors", "2_sensors"}
        for row in rows.values():
            assert row["finite"] and row["pc_error"]["at_5s"] > 0
        assert "observability" in rows["2_sensors"]

    # `--sensors 2` alone runs the same trials: its rows are the two-sensor rows above.
    argv2 = ["--trials", "2", "--horizon", "1", "--sensors", "2", "--out", str(tmp_path / "two")]
    assert sensors.main(argv2) == 0
    only = json.loads((tmp_path / "two" / "sensors.json").read_text())
    assert only["sensors"] == "2"
    for name, rows in only["scenarios"].items():
        assert set(rows) == {"2_sensors"}
        full, alone = data["scenarios"][name]["2_sensors"], rows["2_sensors"]
        for q in ("theta_t", "theta_k", "pc_error"):
            assert alone.get(q) == full.get(q), (name, q)
