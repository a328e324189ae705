"""The friction-along-t study (docs/TUNING.md, the MJX held-out table): its trials
differ only in the friction, and the command's JSON shows the friction acting."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from jaxident.physics import FIELDS
from jaxident.plants.factory import make_plant, plant_scenario
from jaxident.studies import friction


def test_the_draws_differ_only_in_the_friction_along_t():
    plant, ranges = make_plant("analytic", physics="wide")
    sc = plant_scenario("analytic", "translational")
    low, high = jax.device_get(friction.friction_trials(plant, ranges, sc, (0.0, 6.0), 4))
    np.testing.assert_array_equal(low.physics.friction_t, 0.0)
    np.testing.assert_array_equal(high.physics.friction_t, 6.0)
    for name in FIELDS:
        if name != "friction_t":  # the wide preset draws these per trial: the same draws
            np.testing.assert_array_equal(getattr(low.physics, name), getattr(high.physics, name))
    for a, b in zip(
        jax.tree.leaves(low._replace(physics=None)),
        jax.tree.leaves(high._replace(physics=None)),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("bad", ["0,-1", "0,three", "nan"])
def test_a_bad_friction_is_refused(bad):
    with pytest.raises(SystemExit, match="--friction: need comma-separated finite values"):
        friction.main(["--friction", bad])


@pytest.mark.slow  # two analytic compilations: about 30 s on the 2-core CPU
def test_the_command_reports_each_friction_for_both_gain_sets(tmp_path):
    argv = ["--plant", "analytic", "--trials", "2", "--horizon", "5", "--out", str(tmp_path)]
    assert friction.main(argv) == 0
    data = json.loads((tmp_path / "friction.json").read_text())
    assert data["frictions"] == [0.0, 3.0, 6.0] and data["times_s"] == [5.0]
    assert data["limit_stop"] is None  # the analytic defaults
    assert set(data["gains"]) == set(friction.GAINS)
    assert {entry["observation"] for entry in data["gains"].values()} == {"paper"}
    for entry in data["gains"].values():
        rows = [entry["rows"][k] for k in ("0", "3", "6")]
        assert all(r["finite"] == 2 for r in rows)
        # Moving along t against more friction takes more force.
        peaks = [r["force_peak"] for r in rows]
        assert peaks[0] < peaks[1] < peaks[2], peaks
