"""The MJX trials that diverged with the paper's loop (docs/STUDIES.md §1), at CI size.

Seed 424242, drawn one by one as in the study: with the default `safe` loop
(the shipped preset: with its own loop, `robust`) and the plant's default
observation model and joint-limit slow-down every one stays finite, off its
joint limits and ends with
smaller errors than it started with; the paper's loop still diverges on one of
them (so the test can fail).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxident as ji
from jaxident import runner
from jaxident.gains_io import load_gains, loop_for
from jaxident.plants.factory import default_limit_stop, default_observation
from jaxident.plants.mjx import MJXPlant
from jaxident.report import LIMIT_HIT_MARGIN
from jaxident.stats import estimated

SEED = 424242
OBSERVATION = default_observation("mjx")  # what `--plant mjx` runs: "robust"
ROTATIONAL = (0, 460, 797, 3789, 6676, 7852)  # 0: a trial that never failed
SIMULTANEOUS = (1688, 3789, 6676, 7795)

pytestmark = pytest.mark.slow


def _draw(plant, sc, indices):
    one = [
        ji.sample_trials(SEED, 1, plant.trial_ranges(), 0.15, sc.translate, sc.rotate, start=i)
        for i in indices
    ]
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *one)


@pytest.fixture(scope="module")
def plant():
    return MJXPlant.create()


@pytest.mark.parametrize("gains", ["paper", "tuned"])
def test_safe_loop_keeps_the_worst_trials_finite_and_off_their_limits(plant, gains):
    """The paper's gains with the default loop; the shipped preset with its own loop."""
    loop = loop_for(gains)
    runs = [
        (
            ji.get_scenario(name)
            .with_loop(loop)
            .with_observation(OBSERVATION)
            .with_limit_stop(default_limit_stop("mjx", loop)),
            _draw(plant, ji.get_scenario(name), indices),
        )
        for name, indices in (("rotational", ROTATIONAL), ("simultaneous", SIMULTANEOUS))
    ]
    out, _ = runner.run_scenarios(plant, load_gains(gains), runs, ji.Horizon(30.0))
    # (The paper gains' simultaneous θ_t is not required here: the paper's loop
    # biases it through (19), docs/STUDIES.md §1.5.)
    for (sc, _), (trace, finite) in zip(runs, out, strict=True):
        names = [q for q in estimated(sc) if gains != "paper" or q != "theta_t"]
        assert finite.all(), f"{sc.name}: non-finite trials {np.nonzero(~finite)[0]}"
        margin = trace.limit_margin.min(axis=1)
        assert (margin >= LIMIT_HIT_MARGIN).all(), f"{sc.name}: joint-limit margins {margin}"
        for name in names:
            x = getattr(trace, name)
            assert (x[:, -1] <= x[:, 0]).all(), f"{sc.name} {name}: {x[:, 0]} -> {x[:, -1]}"


# A joint speed no arm reaches: the loop has diverged (the safe loop's trials
# peak below 1 rad/s, docs/STUDIES.md §1.3). Whether a diverged float32 run overflows to
# inf/NaN within 5 s depends on rounding (it did before the uncertainty was
# added to the controller state; since, trial 460 peaks at 2.5e4 rad/s and
# 9.9 kN, finite).
DIVERGED_QDOT = 1e3  # rad/s


def test_paper_loop_still_diverges_on_trial_460(plant):
    sc = ji.get_scenario("rotational")
    trials = _draw(plant, sc, (460,))
    trace, finite, _ = runner.run(
        plant, ji.paper_gains(), trials, sc.with_loop("paper"), ji.Horizon(5.0)
    )
    peak = float(np.nanmax(np.asarray(trace.qdot_peak)[0]))
    assert not finite[0] or peak > DIVERGED_QDOT, f"peak |q̇| {peak} rad/s"


# Translation on the MJX plant (docs/STUDIES.md §1.8): the hinge's transmitted
# torque, read as a lever arm by the paper's observation (12), walks p̂_c away
# from its start in a third of the trials; the robust observation, the MJX
# plant's default for that reason, does not.
TRANSLATIONAL_TRIALS = 8  # seed 0


def _translational(plant, observation):
    sc = ji.get_scenario("translational").with_observation(observation)
    trials = ji.sample_trials(0, TRANSLATIONAL_TRIALS, plant.trial_ranges(), 0.15, True, False)
    trace, finite, _ = runner.run(plant, ji.paper_gains(), trials, sc, ji.Horizon(30.0))
    assert np.asarray(finite).all()
    pc = np.asarray(trace.pc_error)
    return pc[:, 0], pc[:, -1]


def test_default_observation_keeps_the_translational_joint_estimate_below_its_start(plant):
    assert OBSERVATION == "robust"
    start, end = _translational(plant, OBSERVATION)
    assert (end <= start).all(), f"{start} -> {end}"


def test_paper_observation_walks_the_translational_joint_estimate_away(plant):
    """Why the MJX plant's default is not the paper's model (if this stops failing
    on these trials, revisit `JOINT_OBSERVATION`)."""
    start, end = _translational(plant, "paper")
    assert (end > start).any(), f"{start} -> {end}"


# Rotation drives the rod arm's wrist flex onto its upper limit in about 0.7 %
# of the MJX grasps (docs/STUDIES.md §1.5; trial 487 of the soak is one); the
# joint weighting cannot spare it, the reference slow-down (on by default on
# MJX) does.
LIMIT_TRIAL = 487
LIMIT_STOP = default_limit_stop("mjx", "safe")


def test_limit_stop_keeps_the_wrist_off_its_limit(plant):
    sc = ji.get_scenario("rotational").with_observation(OBSERVATION)
    trials = _draw(plant, sc, (LIMIT_TRIAL,))
    runs = [(sc, trials), (sc.with_limit_stop(LIMIT_STOP), trials)]
    (off, _), (on, finite) = runner.run_scenarios(plant, ji.paper_gains(), runs, ji.Horizon(30.0))[
        0
    ]
    assert float(np.min(off.limit_margin)) < LIMIT_HIT_MARGIN  # so the test can fail
    assert finite.all() and float(np.min(on.limit_margin)) >= LIMIT_HIT_MARGIN
    for name in estimated(sc):
        x = np.asarray(getattr(on, name))
        assert (x[:, -1] <= x[:, 0]).all(), f"{name}: {x[:, 0]} -> {x[:, -1]}"
