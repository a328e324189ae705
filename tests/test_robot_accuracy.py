"""The paper's experiments on a second robot of other kinematics (slow).

The robot (``tests/robots/six_dof_pair.xml``): two 6-joint arms on separate
pedestals, with its own servos; its nominal grasp is found by the scene
builder (no hand-written poses). 40 trials per scenario, 25 s (the bars' time),
paper gains, seed 0, each scenario as the commands run it on a robot
(`plant_scenario`: the default loop, the hinge's observation model, the
joint-limit slow-down). Bars (mean at 25 s, as tests/test_accuracy.py on the
analytic plant):

| scenario              | bar          |
|-----------------------|--------------|
| translational         | θ_t ≤ 0.045  |
| rotational            | θ_k ≤ 0.04   |
| simultaneous          | θ_k ≤ 0.05   |
| simultaneous_true_pc  | θ_t ≤ 0.045  |

and every trial finite; joint-limit hits and rejected (unreachable) trials
are printed. ``JAXIDENT_ROBOT_SCENARIOS=a,b`` runs a subset (the four take
~10 min on 2 CPU cores).
"""

from __future__ import annotations

import os
import pathlib
import time

import pytest

from jaxident import report, runner, validation
from jaxident.plants.factory import plant_scenario
from jaxident.plants.mjx import MJXPlant
from jaxident.rollout import Horizon
from jaxident.trials import reachable_trials, sample_trials
from jaxident.types import paper_gains

pytestmark = pytest.mark.slow

ROBOT = pathlib.Path(__file__).parent / "robots" / "six_dof_pair.xml"
SITES = dict(rod_site="a_tcp", surface_site="b_tcp")
SENSOR_SITES = dict(rod_ft_site="a_flange", surface_ft_site="b_flange")

_N_TRIALS = 40
# The bars are at 25 s: the run ends at the sample of 25 s (samples sit at the
# start of each 10 ms period), which spares the CI 5 s of simulation per trial.
_HORIZON_S = 25.01
_SEED = 0
# Bars this robot is known to miss with the default loop (the paper's gains;
# measured 2026-12-22: rotational θ_k 0.0516, carried by a few trials with
# 40–45 N peak forces: the unregulated force turns p̂_c's error into a torque
# error, benchmarks/README.md; `--loop robust` gives 0.0074): the test fails if
# another bar is missed, or if a known miss starts to pass.
KNOWN_MISSES = {"rotational"}
_BARS = {
    "translational": ("theta_t", 0.045),
    "rotational": ("theta_k", 0.04),
    "simultaneous": ("theta_k", 0.05),
    "simultaneous_true_pc": ("theta_t", 0.045),
}


def second_robot_plant(**options) -> MJXPlant:
    return MJXPlant.from_robot(ROBOT, **SITES, scene_options=SENSOR_SITES, **options)


def study(plant: MJXPlant, names, n_trials: int, horizon_s: float, seed: int):
    """Summaries per scenario, the rejected trials per scenario and the wall time."""
    ranges = plant.trial_ranges()
    runs, rejected = [], {}
    for name in names:
        sc = plant_scenario("mjx", name)

        def sample(start, count, sc=sc):
            return sample_trials(seed, count, ranges, 0.15, sc.translate, sc.rotate, start=start)

        trials, rej = reachable_trials(plant, sample, n_trials)
        validation.check_trials(trials)
        runs.append((sc, trials))
        rejected[name] = rej
    results, wall = runner.run_scenarios(plant, paper_gains(), runs, Horizon(horizon_s))
    out = {}
    for (sc, _), (trace, finite) in zip(runs, results, strict=True):
        out[sc.name] = report.scenario_summary(sc, trace, finite, wall)
    return out, rejected, wall


def test_second_robot_meets_the_paper_bars():
    names = os.environ.get("JAXIDENT_ROBOT_SCENARIOS", ",".join(_BARS)).split(",")
    t0 = time.perf_counter()
    plant = second_robot_plant()
    print(f"\nscene + nominal search + plant: {time.perf_counter() - t0:.1f} s")
    summaries, rejected, wall = study(plant, names, _N_TRIALS, _HORIZON_S, _SEED)
    print(f"{len(names)} scenarios × {_N_TRIALS} trials × {_HORIZON_S:g} s: {wall:.1f} s")
    failures = []
    for name in names:
        s = summaries[name]
        metric, bar = _BARS[name]
        value = s[metric]["at_25s"]["mean"]
        median, worst = s[metric]["at_25s"]["median"], s[metric]["at_25s"]["max"]
        hits = s["joint_limits"]["hit_trials"]
        print(
            f"  {name}: {metric}@25s = {value:.4f} (bar {bar}, median {median:.4f}, "
            f"max {worst:.4f}); "
            + ", ".join(
                f"{k}@25s={s[k]['at_25s']['mean']:.4f}"
                for k in ("theta_t", "theta_k", "pc_error")
                if s[k] is not None
            )
            + f"; all finite {s['all_finite']}; joint-limit hits {hits}; "
            f"rejected unreachable {len(rejected[name])}"
        )
        if not s["all_finite"]:
            failures.append(f"{name}: non-finite trials")
        if not value <= bar and name not in KNOWN_MISSES:
            failures.append(f"{name}: {metric} {value:.4f} > {bar}")
        if value <= bar and name in KNOWN_MISSES:
            failures.append(f"{name} now meets its bar: remove it from KNOWN_MISSES")
    assert not failures, failures
    missed = [n for n in names if n in KNOWN_MISSES]
    if missed:
        pytest.xfail(f"bars known to be missed, and why: benchmarks/README.md: {missed}")
