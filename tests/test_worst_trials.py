"""The MJX trials that diverged with the paper's loop (docs/STUDIES.md §1), at CI size.

Seed 424242, drawn one by one as in the study: with the default `safe` loop
(the shipped preset: with its own loop, `tracking`) and the plant's default
observation model and joint-limit slow-down for the loop every one stays finite, off its
joint limits and ends with
smaller errors than it started with; the paper's loop still diverges on one of
them (so the test can fail).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxident as ji
from jaxident.gains_io import load_gains, loop_for
from jaxident.plants.factory import default_limit_stop, default_observation, plant_scenario
from jaxident.plants.mjx import MJXPlant
from jaxident.report import LIMIT_HIT_MARGIN
from jaxident.rollout import all_finite
from jaxident.scenarios import ScenarioData
from jaxident.stats import estimated

SEED = 424242
OBSERVATION = default_observation("mjx")  # what `--plant mjx` runs: "robust"
ROTATIONAL = (0, 460, 797, 3789, 6676, 7852)  # 0: a trial that never failed
SIMULTANEOUS = (1688, 3789, 6676, 7795)

pytestmark = pytest.mark.slow


# Every run of this file, as (case, gains, scenario, the trials' indices or seed):
# all of them go through the MJX rollout as one batch (the scenarios as per-trial
# `ScenarioData`, the gains per trial too), so the file costs one compilation and
# one pass over the 30 s instead of six (on the CPU a pass costs about as much
# at 40 trials as at 1).
HORIZON = ji.Horizon(30.0)
# A joint speed no arm reaches: the loop has diverged (the safe loop's trials
# peak below 1 rad/s, docs/STUDIES.md §1.3). Whether a diverged float32 run
# overflows to inf/NaN depends on rounding (it did before the uncertainty was
# added to the controller state; since, trial 460 peaks at 2.5e4 rad/s and
# 9.9 kN within 5 s, finite).
DIVERGED_QDOT = 1e3  # rad/s
# Translation on the MJX plant (docs/STUDIES.md §1.8): the hinge's transmitted
# torque, read as a lever arm by the paper's observation (12), walks p̂_c away
# from its start in a third of the trials; the robust observation, the MJX
# plant's default for that reason, does not.
TRANSLATIONAL_TRIALS = 8  # seed 0
# Rotation drives the rod arm's wrist flex onto its upper limit in about 0.7 %
# of the MJX grasps (docs/STUDIES.md §1.5; trial 487 of the soak is one); the
# joint weighting cannot spare it, the reference slow-down (on by default on
# MJX) does.
LIMIT_TRIAL = 487
LIMIT_STOP = default_limit_stop("mjx", "safe")


def _default(name, gains):
    """Scenario ``name`` as ``--plant mjx --gains gains`` runs it."""
    return plant_scenario("mjx", name, loop_for(gains))


def _cases():
    rot, trans = ji.get_scenario("rotational"), ji.get_scenario("translational")
    cases = []
    for gains in ("paper", "tuned"):
        cases.append((f"{gains}/rotational", gains, _default("rotational", gains), ROTATIONAL))
        cases.append(
            (f"{gains}/simultaneous", gains, _default("simultaneous", gains), SIMULTANEOUS)
        )
    cases += [
        ("paper loop/460", "paper", rot.with_loop("paper"), (460,)),
        ("translational/robust", "paper", trans.with_observation(OBSERVATION), None),
        ("translational/paper", "paper", trans.with_observation("paper"), None),
        ("limit/off", "paper", rot.with_observation(OBSERVATION), (LIMIT_TRIAL,)),
        (
            "limit/on",
            "paper",
            rot.with_observation(OBSERVATION).with_limit_stop(LIMIT_STOP),
            (LIMIT_TRIAL,),
        ),
    ]
    return cases


def _draw(plant, sc, indices):
    if indices is None:  # the first trials of seed 0
        return ji.sample_trials(
            0, TRANSLATIONAL_TRIALS, plant.trial_ranges(), 0.15, sc.translate, sc.rotate
        )
    one = [
        ji.sample_trials(SEED, 1, plant.trial_ranges(), 0.15, sc.translate, sc.rotate, start=i)
        for i in indices
    ]
    return _cat(one)


def _cat(trees):
    """The trees' leaves joined along the leading (trial) axis."""
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *trees)


@pytest.fixture(scope="module")
def plant():
    return MJXPlant.create()


@pytest.fixture(scope="module")
def runs(plant):
    """{case: (scenario, trace, all_finite)} of the one batch."""
    cases = _cases()
    trials = [_draw(plant, sc, idx) for _, _, sc, idx in cases]
    counts = [int(t.p_e2.shape[0]) for t in trials]
    gains = _cat(
        [
            jax.tree_util.tree_map(
                lambda x, n=n: jnp.broadcast_to(x, (n, *jnp.shape(x))), load_gains(g)
            )
            for (_, g, _, _), n in zip(cases, counts, strict=True)
        ]
    )
    data = ScenarioData.stack([sc for _, _, sc, _ in cases], counts)

    def one(g, trial, scenario):
        trace = ji.rollout(plant, g, trial, scenario, HORIZON)
        return trace, all_finite(trace)

    trace, finite = jax.device_get(jax.jit(jax.vmap(one))(gains, _cat(trials), data))
    bounds = np.cumsum([0, *counts])
    return {
        name: (sc, jax.tree_util.tree_map(lambda x, a=a, b=b: x[a:b], trace), finite[a:b])
        for (name, _, sc, _), a, b in zip(cases, bounds[:-1], bounds[1:], strict=True)
    }


def _finite_off_limits_and_better(sc, trace, finite, names):
    assert finite.all(), f"{sc.name}: non-finite trials {np.nonzero(~finite)[0]}"
    margin = trace.limit_margin.min(axis=1)
    assert (margin >= LIMIT_HIT_MARGIN).all(), f"{sc.name}: joint-limit margins {margin}"
    for name in names:
        x = getattr(trace, name)
        assert (x[:, -1] <= x[:, 0]).all(), f"{sc.name} {name}: {x[:, 0]} -> {x[:, -1]}"


@pytest.mark.parametrize("gains", ["paper", "tuned"])
def test_safe_loop_keeps_the_worst_trials_finite_and_off_their_limits(runs, gains):
    """The paper's gains with the default loop; the shipped preset with its own loop."""
    # (The paper gains' simultaneous θ_t is not required here: the paper's loop
    # biases it through (19), docs/STUDIES.md §1.5.)
    for name in ("rotational", "simultaneous"):
        sc, trace, finite = runs[f"{gains}/{name}"]
        names = [q for q in estimated(sc) if gains != "paper" or q != "theta_t"]
        _finite_off_limits_and_better(sc, trace, finite, names)


def test_paper_loop_still_diverges_on_trial_460(runs):
    _, trace, finite = runs["paper loop/460"]
    peak = float(np.nanmax(np.asarray(trace.qdot_peak)[0]))
    assert not finite[0] or peak > DIVERGED_QDOT, f"peak |q̇| {peak} rad/s"


def _translational(runs, observation):
    _, trace, finite = runs[f"translational/{observation}"]
    assert np.asarray(finite).all()
    pc = np.asarray(trace.pc_error)
    return pc[:, 0], pc[:, -1]


def test_default_observation_keeps_the_translational_joint_estimate_below_its_start(runs):
    assert OBSERVATION == "robust"
    start, end = _translational(runs, "robust")
    assert (end <= start).all(), f"{start} -> {end}"


def test_paper_observation_walks_the_translational_joint_estimate_away(runs):
    """Why the MJX plant's default is not the paper's model (if this stops failing
    on these trials, revisit `JOINT_OBSERVATION`)."""
    start, end = _translational(runs, "paper")
    assert (end > start).any(), f"{start} -> {end}"


def test_limit_stop_keeps_the_wrist_off_its_limit(runs):
    _, off, _ = runs["limit/off"]
    sc, on, finite = runs["limit/on"]
    assert float(np.min(off.limit_margin)) < LIMIT_HIT_MARGIN  # so the test can fail
    _finite_off_limits_and_better(sc, on, finite, estimated(sc))
