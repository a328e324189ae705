"""Per-trial physics (`jaxident.physics`): defaults unchanged, draws, vmap, bad input, CLI.

- The default physics reproduces the results of the code before the physics
  became per-trial data: the fixture ``tests/data/default_physics.json``
  holds the final θ_t, θ_k, pc_error and force_peak of a short fixed
  workload (`_workload`), written by ``python tests/test_physics.py`` on
  that code (commit 08482e3, when the values were plant constants). The
  MJX plant is checked in float64 (``mjx_float64``, written on commit
  70b3faf, whose float32 values were still 08482e3's bit for bit): its
  0.3 s force peak in float32 moves by 0.2 % with any change to how XLA
  fuses the controller (float32 and float64 differ there by 6–9 %: the
  weld's first impulse amplifies rounding), which is no physics change.
- ``wide`` draws cover their ranges and differ per trial; default draws are
  the constants exactly; the other fields of a trial do not depend on them.
- vmap: trial i in a batch of mixed physics is trial i run with its physics
  as the only value.
- Bad ranges and unknown presets are ValueErrors that name the fix; the CLI
  takes ``--physics wide`` and refuses unknown names.
"""

from __future__ import annotations

import json
import pathlib
import sys
import types

import jax
import numpy as np
import pytest

import jaxident as ji
from jaxident import cli, physics, runner, study
from jaxident.physics import PHYSICS, PhysicsRanges, get_physics
from jaxident.plants.analytic import AnalyticPlant
from jaxident.plants.factory import make_plant
from jaxident.rollout import Horizon
from jaxident.trials import TrialRanges, checked_trials, sample_trials

FIXTURE = pathlib.Path(__file__).parent / "data" / "default_physics.json"
_KEYS = ("theta_t", "theta_k", "pc_error", "force_peak")
_SCENARIOS = ("translational", "rotational", "simultaneous")


def _final(trace) -> dict:
    return {k: np.asarray(getattr(trace, k))[:, -1].astype(float).tolist() for k in _KEYS}


def _workload(plant_name: str) -> dict:
    """The fixed workload: on the analytic plant 4 trials of each scenario for 3 s,
    on the MJX plant 2 simultaneous trials for 0.3 s; paper gains, seed 0.
    ``mjx_float64``: the MJX workload with 64-bit floats."""
    if plant_name == "mjx_float64":
        with jax.enable_x64(True):
            return _workload("mjx")
    plant, ranges = make_plant(plant_name)
    gains = ji.paper_gains()
    if plant_name == "analytic":
        runs = [
            (sc, checked_trials(plant, ranges, sc, 0, 4)[0])
            for sc in map(ji.get_scenario, _SCENARIOS)
        ]
        results, _ = runner.run_scenarios(plant, gains, runs, Horizon(3.0), chunk=12)
        return {sc.name: _final(trace) for (sc, _), (trace, _) in zip(runs, results, strict=True)}
    sc = ji.get_scenario("simultaneous")
    trials, _ = checked_trials(plant, ranges, sc, 0, 2)
    trace, _, _ = runner.run(plant, gains, trials, sc, Horizon(0.3), chunk=2)
    return {sc.name: _final(trace)}


# --- (a) the default physics changes nothing ---------------------------------

# Measured: both plants reproduce the fixture bit for bit on x86-64 CPU; the
# tolerances allow for another CPU (other SIMD widths, other FMA use).
_TOL = {"analytic": 1e-6, "mjx_float64": 1e-9}


def _check_fixture(name: str) -> None:
    want = json.loads(FIXTURE.read_text())[name]
    got = _workload(name)
    assert set(got) == set(want)
    for sc, values in want.items():
        for key in _KEYS:
            np.testing.assert_allclose(
                got[sc][key], values[key], rtol=0, atol=_TOL[name], err_msg=f"{name} {sc} {key}"
            )


@pytest.mark.slow  # ~20 s cold on 2 shared cores (sampler and rollout compiles)
def test_default_physics_reproduces_the_analytic_fixture():
    _check_fixture("analytic")


@pytest.mark.slow  # the MJX rollout compiles for ~3 min on 2 cores
def test_default_physics_reproduces_the_mjx_fixture():
    _check_fixture("mjx_float64")


# --- (b) draws ---------------------------------------------------------------

# Every draw here is of _N trials (the workload's size): the trial sampler
# compiles once per batch size (~8 s on 2 cores), so the file pays it once.
_N = 4
_N_DRAW = 256


def _draw(seed, ranges, count=_N):
    """Trials 0 … count − 1 of ``seed``, drawn _N at a time."""
    parts = [sample_trials(seed, _N, ranges, start=s) for s in range(0, count, _N)]
    return jax.tree.map(lambda *xs: np.concatenate(xs), *parts)


def test_default_draws_are_the_constants_exactly():
    _, ranges = make_plant("analytic")
    assert ranges == TrialRanges()
    ph = _draw(3, ranges, 64).physics
    for name in physics.FIELDS:
        v = np.asarray(getattr(ph, name))
        assert v.dtype == np.float32 and np.all(v == np.float32(physics.DEFAULTS[name])), name


def _widened(preset, defaults, modelled):
    """field -> (low, high) of the fields the preset widens for that plant."""
    r = preset.ranges(defaults, modelled)
    return {k: getattr(r, k) for k in physics.FIELDS if getattr(r, k)[0] < getattr(r, k)[1]}


def test_wide_draws_cover_their_ranges_and_differ_per_trial():
    _, ranges = make_plant("analytic", physics="wide")
    wide = _widened(PHYSICS["wide"], physics.DEFAULTS, physics.FIELDS)
    assert set(wide) == set(physics.FIELDS)  # every field, on the analytic plant
    assert wide["friction_t"] == (0.0, 6.0) and wide["friction_r"] == (0.0, 0.3)
    assert wide["stiffness_t"] == (1500.0, 15000.0)
    np.testing.assert_allclose(wide["sigma_f"], (0.15, 0.9))
    assert (ranges.bias_f, ranges.bias_tau) == (0.3, 0.02)
    ph = _draw(0, ranges, _N_DRAW).physics
    for name, (lo, hi) in wide.items():
        v = np.asarray(getattr(ph, name), np.float64)
        span = hi - lo
        assert lo - 1e-6 * span <= v.min() and v.max() <= hi + 1e-6 * span, name
        # 256 uniform draws: the extreme ones lie within 5 % of the ends (P(miss) ≈ 2e-6).
        assert v.min() < lo + 0.05 * span and v.max() > hi - 0.05 * span, name
        assert np.unique(v).size == _N_DRAW, f"{name}: repeated values"
    # Each field is drawn on its own: no two fields move together.
    u = np.stack([(np.asarray(getattr(ph, k)) - lo) / (hi - lo) for k, (lo, hi) in wide.items()])
    corr = np.corrcoef(u)
    assert np.abs(corr[~np.eye(len(wide), dtype=bool)]).max() < 0.2


def test_wide_on_the_mjx_plant_widens_only_what_it_models():
    from jaxident.plants import mjx

    defaults = {**physics.DEFAULTS, **mjx.DEFAULT_PHYSICS, "viscous_t": 1.0, "viscous_r": 0.05}
    wide = _widened(PHYSICS["wide"], defaults, mjx.MODELLED)
    assert set(wide) == set(mjx.MODELLED)
    np.testing.assert_allclose(wide["sigma_tau"], (0.01, 0.06))  # ×0.5–×3 of the MJX 0.02
    r = PHYSICS["default"].ranges(defaults, mjx.MODELLED)
    assert r == PhysicsRanges.fixed(**defaults)


def test_physics_draws_leave_every_other_field_alone():
    """A trial's geometry, grasps, estimates, biases and noise key do not depend on its physics."""
    a = _draw(7, TrialRanges(), 16)
    b = _draw(7, TrialRanges(physics=PHYSICS["wide"].ranges()), 16)
    for field in ("obj", "init", "p_e2", "R_e2", "R_e1", "sensor_bias", "key"):
        xs, ys = jax.tree.leaves(getattr(a, field)), jax.tree.leaves(getattr(b, field))
        for x, y in zip(xs, ys, strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=field)
    assert not np.array_equal(np.asarray(a.physics.friction_t), np.asarray(b.physics.friction_t))


# --- (c) vmap: trial i of a mixed batch is trial i alone ---------------------

_MIXED = PhysicsRanges().replace(
    friction_t=(0.0, 6.0),
    viscous_t=(0.0, 5.0),
    friction_r=(0.0, 0.3),
    stiffness_t=(1500.0, 15000.0),
    stiffness_r=(60.0, 600.0),
    backlash=(0.0, 0.01),
    line_offset=(0.0, 0.02),
    sigma_f=(0.0, 0.9),
)


@pytest.mark.slow  # a rollout compile of its own (~40 s)
def test_mixed_physics_batch_equals_each_trial_alone():
    """Trial i of a batch whose physics differs per trial is trial i run where its
    physics is the only value (every trial of the batch has it): same lane, same
    program, so bit for bit."""
    plant, sc, n = AnalyticPlant(), ji.get_scenario("simultaneous"), _N
    run = jax.jit(runner.batched_rollout(plant, sc, Horizon(0.2)))
    gains = ji.paper_gains()
    mixed = sample_trials(2, n, TrialRanges(physics=_MIXED))
    got, finite = run(gains, mixed)
    assert np.all(np.asarray(finite))
    peaks = np.asarray(got.force_peak).max(-1)
    assert np.unique(peaks).size == n  # the physics matters
    for i in range(n):
        values = {k: float(np.asarray(v)[i]) for k, v in mixed.physics._asdict().items()}
        alone = sample_trials(2, n, TrialRanges(physics=PhysicsRanges.fixed(**values)))
        np.testing.assert_array_equal(np.asarray(alone.p_e2[i]), np.asarray(mixed.p_e2[i]))
        want, _ = run(gains, alone)
        for field in ("theta_t", "theta_k", "pc_error", "f", "tau", "force_peak"):
            np.testing.assert_array_equal(
                np.asarray(getattr(got, field))[i],
                np.asarray(getattr(want, field))[i],
                err_msg=f"trial {i}: {field}",
            )


def test_mjx_friction_is_per_trial_in_jax_and_in_mujoco_c():
    """Each trial's joint friction: the MJX plant's model fields and friction damping, and
    the MuJoCo-C reference's per-trial models and damping, agree trial by trial."""
    from jaxident import models
    from jaxident.plants.mjx import MJXPlant
    from jaxident.testing import mujoco_c as mc

    plant = MJXPlant.create(settle_steps=0)
    ids = plant.ids
    ranges = plant.trial_ranges().with_physics(
        friction_t=(0.0, 6.0), viscous_t=(0.0, 5.0), friction_r=(0.0, 0.3), viscous_r=(0.0, 0.2)
    )
    trials = _draw(0, ranges)
    qvel = np.random.default_rng(0).normal(0.0, 3e-3, (_N, plant.mj_model.nv))

    def damping(trial, v):
        m = plant.model(models.trial_fields(plant.mx, ids, trial))
        return plant._friction_damping(m, types.SimpleNamespace(qvel=v), trial.physics).dof_damping

    got = np.asarray(jax.jit(jax.vmap(damping))(trials, qvel.astype(np.float32)))
    ref = mc.LoopPlant(plant, trials, q_ik=np.zeros((_N, plant.n_joints)))
    ph = trials.physics
    np.testing.assert_allclose(ref.base_damping[:, ids.dof_slide], ph.viscous_t, rtol=1e-6)
    np.testing.assert_allclose(ref.base_damping[:, ids.dof_hinge], ph.viscous_r, rtol=1e-6)
    for i in range(_N):
        np.testing.assert_allclose(got[i], ref.damping(qvel[i], i), rtol=1e-4, err_msg=f"{i}")
    assert np.unique(got[:, ids.dof_slide]).size == _N  # per trial, not shared


# --- (d) bad input -------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"friction_t": (5.0, 1.0)}, r"physics.friction_t = \(5, 1\) has low > high.*\(1, 5\)"),
        ({"friction_r": (-0.1, 0.3)}, r"friction_r.*cannot be negative; give a range within"),
        ({"viscous_t": (-1.0, -1.0)}, r"viscous_t.*cannot be negative"),
        ({"sigma_f": (-0.3, 0.3)}, r"sigma_f.*force-sensor noise.*cannot be negative"),
        ({"sigma_tau": (-1e-3, 0.0)}, r"sigma_tau.*cannot be negative"),
        ({"stiffness_t": (0.0, 5000.0)}, r"stiffness_t.*must be > 0.*give a positive range"),
        ({"stiffness_r": (-200.0, 200.0)}, r"stiffness_r.*must be > 0"),
        ({"backlash": (float("nan"), 0.01)}, r"backlash.*must be finite"),
        ({"friction_t": 3.0}, r"friction_t must be a \(low, high\) pair.*fixed\(friction_t="),
    ],
)
def test_bad_ranges_name_the_field_and_the_fix(kwargs, words):
    with pytest.raises(ValueError, match=words):
        PhysicsRanges(**kwargs)


def test_bad_values_through_the_helpers():
    with pytest.raises(ValueError, match=r"stiffness_t.*must be > 0"):
        TrialRanges().with_physics(stiffness_t=0.0)
    with pytest.raises(ValueError, match=r"friction_t.*cannot be negative"):
        PhysicsRanges.fixed(friction_t=-1.0)
    with pytest.raises(ValueError, match=r"unknown physics field\(s\) frictoin_t; choose from"):
        PhysicsRanges().replace(frictoin_t=(0.0, 1.0))


def test_unknown_preset_lists_the_valid_names():
    with pytest.raises(ValueError, match=r"preset 'wild'; choose one of default, wide"):
        get_physics("wild")
    with pytest.raises(ValueError, match=r"choose one of default, wide"):
        make_plant("analytic", physics="wild")


def test_check_trials_refuses_bad_physics():
    from jaxident import validation

    tr = _draw(0, TrialRanges())
    validation.check_trials(tr)
    for name, value, words in [
        ("stiffness_t", 0.0, r"stiffness_t must be finite and > 0; trials 2 are not"),
        ("friction_r", -0.1, r"friction_r must be finite and >= 0; trials 2 are not"),
        ("sigma_f", np.nan, r"sigma_f must be finite"),
    ]:
        v = np.array(getattr(tr.physics, name))
        v[2] = value
        with pytest.raises(ValueError, match=words):
            validation.check_trials(tr._replace(physics=tr.physics._replace(**{name: v})))


def test_mjx_refuses_physics_it_does_not_model():
    from jaxident.plants import mjx

    stub = types.SimpleNamespace(physics_modelled=mjx.MODELLED)
    ok = _draw(0, TrialRanges().with_physics(friction_t=(0.0, 6.0)))
    mjx.check_physics(stub, ok)  # friction: modelled
    bad = _draw(0, TrialRanges().with_physics(backlash=(0.0, 0.01)))
    with pytest.raises(ValueError, match=r"does not model physics.backlash.*use the analytic"):
        mjx.check_physics(stub, bad)


# --- (e) the command line --------------------------------------------------------


@pytest.mark.slow  # a reproduce run compiles its rollout (~30 s on 2 cores)
def test_reproduce_takes_physics_wide(tmp_path):
    argv = ["reproduce", "--physics", "wide", "--trials", "2", "--horizon", "0.5"]
    assert cli.main([*argv, "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["physics"] == "wide"
    assert all(s["all_finite"] for s in summary["scenarios"].values())


@pytest.mark.parametrize("command", ["reproduce", "tune", "alpha", "study"])
def test_every_command_takes_physics_and_refuses_unknown_names(command, capsys):
    parser = cli.build_parser()
    extra = ["--out", "x"] if command == "study" else []
    assert parser.parse_args([command, "--physics", "wide", *extra]).physics == "wide"
    assert parser.parse_args([command, *extra]).physics == "default"
    with pytest.raises(SystemExit) as e:
        parser.parse_args([command, "--physics", "wild", *extra])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--physics: invalid choice: 'wild'" in err and "'default', 'wide'" in err


def test_settings_record_the_physics(tmp_path):
    """tune's config (old ones load as "default"); a study resumed with other physics is refused."""
    from jaxident.tuning import checkpoint
    from jaxident.tuning.optimise import TuneConfig

    cfg = TuneConfig(physics="wide")
    assert TuneConfig.from_json(cfg.to_json()).physics == "wide"
    old = {k: v for k, v in TuneConfig().to_json().items() if k != "physics"}
    assert TuneConfig.from_json(old).physics == "default"
    checkpoint.check_resume_config(old, TuneConfig())  # an old run resumes
    with pytest.raises(ValueError, match="physics: saved 'default', now 'wide'"):
        checkpoint.check_resume_config(old, TuneConfig(physics="wide"))

    kw = dict(
        plant="analytic",
        scenarios=["rotational"],
        trials=2,
        seed=0,
        horizon_s=1.0,
        initial_error=0.15,
        gains=ji.paper_gains(),
        dt=1e-3,
        sensors=1,
        chunk=2,
        report_s=1.0,
    )
    wide = study.settings_for(**kw, physics="wide")
    assert wide["physics"] == "wide"
    (tmp_path / study.SETTINGS).write_text(json.dumps(wide))
    assert study.prepare(tmp_path, wide)["physics"] == "wide"
    with pytest.raises(ValueError, match="physics: wide → default"):
        study.prepare(tmp_path, study.settings_for(**kw))
    legacy = {k: v for k, v in study.settings_for(**kw).items() if k != "physics"}
    (tmp_path / study.SETTINGS).write_text(json.dumps(legacy))
    assert study.prepare(tmp_path, study.settings_for(**kw))["physics"] == "default"
    with pytest.raises(ValueError, match="unknown physics preset"):
        study.settings_for(**kw, physics="wild")


if __name__ == "__main__":  # write the fixture (on the code it pins)
    which = sys.argv[1:] or ["analytic", "mjx_float64"]
    data = json.loads(FIXTURE.read_text()) if FIXTURE.exists() else {}
    for name in which:
        data[name] = _workload(name)
        print(name, json.dumps(data[name]))
    FIXTURE.parent.mkdir(exist_ok=True)
    FIXTURE.write_text(json.dumps(data, indent=1) + "\n")
