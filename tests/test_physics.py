"""Per-trial physics (`jaxident.physics`): draws, defaults, vmap, bad input, CLI.

The fixture ``tests/data/default_physics.json`` holds the final θ_t, θ_k,
pc_error and force_peak of a short fixed workload (`_workload`), written by
``python tests/test_physics.py`` on the code before the physics became
per-trial data (plant constants): the default physics must reproduce it.
"""

from __future__ import annotations

import json
import pathlib
import sys

import numpy as np

import jaxident as ji
from jaxident import runner
from jaxident.plants.factory import make_plant
from jaxident.rollout import Horizon
from jaxident.trials import checked_trials

FIXTURE = pathlib.Path(__file__).parent / "data" / "default_physics.json"
_KEYS = ("theta_t", "theta_k", "pc_error", "force_peak")
_SCENARIOS = ("translational", "rotational", "simultaneous")


def _final(trace) -> dict:
    return {k: np.asarray(getattr(trace, k))[:, -1].astype(float).tolist() for k in _KEYS}


def _workload(plant_name: str) -> dict:
    """The fixed workload: on the analytic plant 4 trials of each scenario for 3 s,
    on the MJX plant 2 simultaneous trials for 0.3 s; paper gains, seed 0."""
    plant, ranges = make_plant(plant_name)
    gains = ji.paper_gains()
    if plant_name == "analytic":
        runs = [
            (sc, checked_trials(plant, ranges, sc, 0, 4))
            for sc in map(ji.get_scenario, _SCENARIOS)
        ]
        results, _ = runner.run_scenarios(plant, gains, runs, Horizon(3.0), chunk=12)
        return {sc.name: _final(trace) for (sc, _), (trace, _) in zip(runs, results, strict=True)}
    sc = ji.get_scenario("simultaneous")
    trials = checked_trials(plant, ranges, sc, 0, 2)
    trace, _, _ = runner.run(plant, gains, trials, sc, Horizon(0.3), chunk=2)
    return {sc.name: _final(trace)}


if __name__ == "__main__":  # write the fixture (on the code it pins)
    which = sys.argv[1:] or ["analytic", "mjx"]
    data = json.loads(FIXTURE.read_text()) if FIXTURE.exists() else {}
    for name in which:
        data[name] = _workload(name)
        print(name, json.dumps(data[name]))
    FIXTURE.parent.mkdir(exist_ok=True)
    FIXTURE.write_text(json.dumps(data, indent=1) + "\n")
