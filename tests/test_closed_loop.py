"""The scanned closed loop: reference agreement, convergence, batching, no leak.

- `jaxident.rollout` on the analytic plant, noise off, against
  `numpy_ref.closed_loop` on the same trials (float64);
- the convergence rate the theory predicts, θ(T) from sin θ(T) = sin θ(0)
  exp(−γ ∫ v_d² dt), for translation and (early, before the p̂_c bias
  dominates) rotation;
- trial i is the same in any batch, and a seed gives bit-identical results;
- the controller never reads the ground truth: replaying the measurements
  with a different hidden object changes the metrics, not the estimates.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import platform
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxident
from jaxident import controller, jaxconfig
from jaxident.geometry import so3_exp
from jaxident.plants.analytic import AnalyticPlant
from jaxident.rollout import Horizon, rollout
from jaxident.scenarios import Scenario, ScenarioData
from jaxident.testing import numpy_ref as nr
from jaxident.trials import TrialRanges
from jaxident.types import Gains, ObjectParams, TrialParams

# JAX vs NumPy in float64. Angles, estimates and the joint error are smooth
# functions of the state: a few hundred ulps after 3000 steps.
_TOL_STATE = 1e-10
# Measured wrenches: the stiff constraint (5000 N/m) and the Coulomb term
# tanh(v / 1e-3 m/s) multiply rounding of the poses by up to ~1e4.
_TOL_WRENCH = 1e-7
# Convergence rate vs the small-gain theory: relative margin on θ(T).
# Translation: the ideal-loop prediction within 5 %. Rotation: 10 %, as the
# p̂_c error already biases τ̃ a little by 2 s.
_RATE_MARGIN = {"translational": 0.05, "rotational": 0.10}

_REF_SECONDS = 2.0
_REF_TRIALS = 3


# --- conversions to numpy_ref's dicts ----------------------------------------


def _np_trial(tr: TrialParams) -> dict:
    a = lambda x: np.asarray(x, np.float64)
    return dict(
        obj={k: a(getattr(tr.obj, k)) for k in ObjectParams._fields},
        p_e2=a(tr.p_e2),
        R_e2=a(tr.R_e2),
        R_e1=a(tr.R_e1),
        t_hat0_e2=a(tr.init.t_hat_e2),
        k_hat0_e2=a(tr.init.k_hat_e2),
        sensor_bias=a(tr.sensor_bias),
    )


def _np_config(p: AnalyticPlant, trials: TrialParams) -> dict:
    """The reference's plant constants: the plant's structure, the trials' physics (n,)."""
    ph = {k: np.asarray(v, np.float64) for k, v in trials.physics._asdict().items()}
    return dict(
        K_t=ph["stiffness_t"],
        D_t=ph["damping_t"],
        F_t=ph["friction_t"],
        b_t=ph["viscous_t"],
        eps_v=p.friction_v_eps,
        K_r=ph["stiffness_r"],
        D_r=ph["damping_r"],
        F_r=ph["friction_r"],
        b_r=ph["viscous_r"],
        eps_w=p.friction_w_eps,
        backlash=ph["backlash"],
        backlash_width=p.backlash_width,
        line_offset=ph["line_offset"],
        sigma_f=ph["sigma_f"],
        sigma_tau=ph["sigma_tau"],
        n_sensors=p.n_sensors,
    )


def _np_gains(g: Gains) -> dict:
    return {k: np.asarray(v, np.float64) for k, v in g._asdict().items()}


def _np_scenario(s: Scenario) -> dict:
    return dataclasses.asdict(s)  # the reference reads the fields it implements


@functools.cache
def _rollout_fn(plant, scenario, horizon):
    """jit(vmap(rollout)) over trials, gains shared; one compile per configuration."""
    return jax.jit(
        jax.vmap(lambda g, t: rollout(plant, g, t, scenario, horizon), in_axes=(None, 0))
    )


# --- JAX vs NumPy reference --------------------------------------------------

_PLANT = AnalyticPlant()
_QUIET = TrialRanges().with_physics(sigma_f=0.0, sigma_tau=0.0)  # default friction_t = 3 N
_REF_CASES = {
    "translational": ("translational", _PLANT, _QUIET),
    "rotational": ("rotational", _PLANT, _QUIET),
    "simultaneous": ("simultaneous", _PLANT, _QUIET),
    # Rotational Coulomb and viscous friction, viscous friction along t.
    "rotational_friction": (
        "rotational",
        _PLANT,
        _QUIET.with_physics(friction_r=0.05, viscous_r=0.1, viscous_t=2.0),
    ),
    # Both wrists measured, constant sensor biases, a line contact.
    "simultaneous_two_sensors_bias": (
        "simultaneous",
        AnalyticPlant(n_sensors=2),
        dataclasses.replace(_QUIET, bias_f=0.2, bias_tau=0.02).with_physics(line_offset=0.01),
    ),
    "rotational_backlash": ("rotational", _PLANT, _QUIET.with_physics(backlash=0.01)),
    # --observation robust (the torque about k̂ only) under a line contact, one
    # sensor and two (the reference updates with scalar rows, the library with
    # projected ones: docs/ALGORITHM.md §2.8).
    "rotational_robust_line_contact": (
        jaxident.get_scenario("rotational").with_observation("robust"),
        _PLANT,
        _QUIET.with_physics(line_offset=0.02, friction_r=0.05),
    ),
    "simultaneous_two_sensors_robust": (
        jaxident.get_scenario("simultaneous").with_observation("robust"),
        AnalyticPlant(n_sensors=2),
        _QUIET.with_physics(line_offset=0.01),
    ),
}
# The backlash law of docs/ALGORITHM.md §3 is shifted to vanish at δ = 0, so the
# plant and the reference agree there although they treat ‖δ‖ ~ 1e-17 differently.
_KNOWN_DISCREPANCY: dict[str, str] = {}


# Cases run with the slow set only (the quick run stays under its 10 minutes).
_SLOW_CASES = {"simultaneous_two_sensors_robust"}


def _ref_case_params():
    for case in _REF_CASES:
        marks = ()
        if case in _KNOWN_DISCREPANCY:
            marks = pytest.mark.xfail(strict=True, reason=_KNOWN_DISCREPANCY[case])
        elif case in _SLOW_CASES:
            marks = pytest.mark.slow
        yield pytest.param(case, marks=marks, id=case)


@pytest.mark.usefixtures("x64")
@pytest.mark.parametrize("seed", [0, 1])
def test_plant_wrench_matches_reference(seed):
    """The analytic plant's measurement after random motions, every term switched on.

    Backlash, rotational and translational Coulomb/viscous friction, a line
    contact, two sensors and sensor biases; the misalignments here are far
    from the edge of the backlash dead zone.
    """
    plant = AnalyticPlant(n_sensors=2)
    ranges = TrialRanges(bias_f=0.2, bias_tau=0.02).with_physics(
        backlash=0.01,
        friction_r=0.05,
        viscous_r=0.1,
        viscous_t=2.0,
        line_offset=0.02,
        sigma_f=0.0,
        sigma_tau=0.0,
    )
    trials = jaxident.sample_trials(seed, 4, ranges, dtype=jnp.float64)
    qdots = np.random.default_rng(seed).normal(size=(3, 4, 12)) * np.array(
        [0.05] * 3 + [5.0] * 3 + [0.05] * 3 + [5.0] * 3
    )
    state = jax.vmap(plant.reset)(trials)
    ref_trial = _np_trial(trials)
    ref_state = nr.plant_reset(
        ref_trial["obj"], ref_trial["p_e2"], ref_trial["R_e2"], ref_trial["R_e1"]
    )
    config = dict(_np_config(plant, trials), sensor_bias=ref_trial["sensor_bias"])
    for qd in qdots:
        state = jax.vmap(plant.step)(state, jnp.asarray(qd))
        ref_state = nr.plant_step(ref_state, qd, plant.dt)
    meas = jax.vmap(plant.measure)(state)
    ref = nr.plant_measure(ref_state, ref_trial["obj"], config, np.zeros((4, 2, 6)))
    for field in ("p1", "R1", "v1", "p2", "R2", "v2", "f", "tau"):
        np.testing.assert_allclose(
            np.asarray(getattr(meas, field)), ref[field], rtol=0, atol=_TOL_WRENCH, err_msg=field
        )
    assert np.min(np.linalg.norm(ref["tau"], axis=-1)) > 1e-3  # the constraints are loaded
    p_c, t, k = nr.plant_truth(ref_state, ref_trial["obj"])
    truth = jax.vmap(plant.truth)(state)
    np.testing.assert_allclose(np.asarray(truth.p_c), p_c, atol=_TOL_STATE)
    np.testing.assert_allclose(np.asarray(truth.t), t, atol=_TOL_STATE)
    np.testing.assert_allclose(np.asarray(truth.k), k, atol=_TOL_STATE)


def _ref_inputs(case):
    name, plant, ranges = _REF_CASES[case]
    scenario = name if isinstance(name, Scenario) else jaxident.get_scenario(name)
    trials = jaxident.sample_trials(
        11,
        _REF_TRIALS,
        ranges,
        estimate_t=scenario.translate,
        estimate_k=scenario.rotate,
        dtype=jnp.float64,
    )
    return scenario, plant, trials


# The one-sensor quick cases run as one mixed batch (the scenarios as per-trial
# `ScenarioData`, as `jaxident reproduce` runs them): one compilation for all.
# The others run alone, with the scenario static.
_MIXED_CASES = tuple(
    c for c, (_, plant, _) in _REF_CASES.items() if plant is _PLANT and c not in _SLOW_CASES
)


@functools.cache
def _mixed_batch():
    """{case: its block of the mixed-batch trace} (float64)."""
    with jax.enable_x64(True):
        inputs = [_ref_inputs(c) for c in _MIXED_CASES]
        trials = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *[t for _, _, t in inputs])
        data = ScenarioData.stack(
            [sc for sc, _, _ in inputs], [_REF_TRIALS] * len(inputs), dtype=np.float64
        )
        horizon = Horizon(_REF_SECONDS, 100.0)
        gains = jaxident.paper_gains(jnp.float64)
        run = jax.jit(jax.vmap(lambda t, d: rollout(_PLANT, gains, t, d, horizon)))
        out = jax.device_get(run(trials, data))
    n = _REF_TRIALS
    return {
        c: jax.tree_util.tree_map(lambda x, i=i: x[i * n : (i + 1) * n], out)
        for i, c in enumerate(_MIXED_CASES)
    }


@pytest.mark.usefixtures("x64")
@pytest.mark.parametrize("case", list(_ref_case_params()))
def test_rollout_matches_numpy_reference(case):
    scenario, plant, trials = _ref_inputs(case)
    gains = jaxident.paper_gains(jnp.float64)
    horizon = Horizon(_REF_SECONDS, 100.0)
    if case in _MIXED_CASES:
        out = _mixed_batch()[case]
    else:
        out = _rollout_fn(plant, scenario, horizon)(gains, trials)
    n_steps = round(_REF_SECONDS / plant.dt)
    per = round(1.0 / (plant.dt * horizon.record_hz))
    ref = nr.closed_loop(
        _np_trial(trials),
        _np_gains(gains),
        _np_scenario(scenario),
        _np_config(plant, trials),
        plant.dt,
        n_steps,
        per,
    )
    checks = [
        ("time", _TOL_STATE),
        ("theta_t", _TOL_STATE),
        ("theta_k", _TOL_STATE),
        ("pc_error", _TOL_STATE),
        ("pc_error_perp", _TOL_STATE),
        ("t_hat", _TOL_STATE),
        ("k_hat", _TOL_STATE),
        ("p_hat", _TOL_STATE),
        ("f", _TOL_WRENCH),
        ("tau", _TOL_WRENCH),
    ]
    for field, tol in checks:
        got = np.moveaxis(np.asarray(getattr(out, field)), 0, 1)  # (time, trial, ...)
        want = ref[field]
        assert got.shape == want.shape, f"{field}: {got.shape} vs {want.shape}"
        err = np.abs(got - want)
        scale = max(1.0, float(np.max(np.abs(want))))
        worst = np.unravel_index(np.argmax(err), err.shape)
        assert err.max() <= tol * scale, (
            f"{case}: {field} differs by {err.max():.3e} (> {tol:.0e} × {scale:.3g}) "
            f"at sample {worst[0]}, trial {worst[1]}"
        )
    # Something happened: the estimates moved and the contact is loaded.
    theta = np.asarray(out.theta_t if scenario.translate else out.theta_k)
    assert np.all(np.abs(theta[:, -1] - theta[:, 0]) > 1e-3)
    assert np.all(np.asarray(out.force_peak) > 0.5)


# --- convergence at the rate the theory predicts -----------------------------


def _int_sin2(amp, freq_hz, T):
    """∫₀ᵀ (amp sin 2πft)² dt."""
    w = 2.0 * math.pi * freq_hz
    return amp**2 * (T / 2.0 - math.sin(2.0 * w * T) / (4.0 * w))


def _predicted_angle(theta0, gain, amp, freq_hz, T):
    """θ(T) of the ideal loop: d/dt ln sin θ = −γ s², s the reference speed.

    With perfect force (torque) tracking the commanded velocity ends on the
    true axis, and (16)/(18) give ṫ̂ = γ s (s / cos θ) P̄(t̂) t, so
    d(cos θ)/dt = γ s² sin² θ / cos θ and sin θ(T) = sin θ(0) exp(−γ ∫ s² dt).
    """
    return math.asin(math.sin(theta0) * math.exp(-gain * _int_sin2(amp, freq_hz, T)))


@pytest.mark.usefixtures("strict")
@pytest.mark.parametrize(
    "name, check_s",
    # Translation: the whole 10 s. Rotation: 2 s, while the joint estimate is
    # still close to its start; later the p̂_c error biases τ̃ (the paper's
    # Sec. V: a bias of a few hundredths of a radian), checked by the final
    # bound below.
    [
        ("translational", 10.0),
        # a compile of its own (~35 s): with the slow set
        pytest.param("rotational", 2.0, marks=pytest.mark.slow),
    ],
)
def test_convergence_rate_matches_theory(name, check_s):
    scenario = jaxident.get_scenario(name)
    gains = jaxident.paper_gains()
    n, T = 8, 10.0
    trials = jaxident.sample_trials(5, n, estimate_t=scenario.translate, estimate_k=scenario.rotate)
    out = _rollout_fn(AnalyticPlant(), scenario, Horizon(T))(gains, trials)
    theta = np.asarray(out.theta_t if scenario.translate else out.theta_k)
    assert np.all(np.isfinite(theta))
    i = round(check_s * 100.0) - 1  # the last sample at or before check_s
    t_i = float(out.time[0, i])
    if scenario.translate:
        want = _predicted_angle(0.15, float(gains.gamma_t), scenario.v_amp, scenario.freq_hz, t_i)
    else:
        want = _predicted_angle(0.15, float(gains.gamma_k), scenario.w_amp, scenario.freq_hz, t_i)
    np.testing.assert_allclose(theta[:, 0], 0.15, rtol=1e-5)
    got = float(np.mean(theta[:, i]))
    margin = _RATE_MARGIN[name]
    assert abs(got - want) <= margin * want, (
        f"{name}: mean θ({t_i:.2f} s) = {got:.4f}, theory {want:.4f} (margin {margin:.0%})"
    )
    if not scenario.translate:  # later, bias-limited, but well below the start
        assert np.mean(theta[:, -1]) < 0.3 * 0.15


# --- batching and determinism -----------------------------------------------


_BATCH_SCENARIO = "simultaneous"
_BATCH_SECONDS = 0.5


def _batch_pair(dtype):
    scenario = jaxident.get_scenario(_BATCH_SCENARIO)
    fn = _rollout_fn(AnalyticPlant(), scenario, Horizon(_BATCH_SECONDS))
    run = functools.partial(fn, jaxident.paper_gains(dtype))
    big = jaxident.sample_trials(4, 8, dtype=dtype)
    small = jaxident.sample_trials(4, 3, start=2, dtype=dtype)
    return big, small, run


def test_trials_do_not_depend_on_the_batch():
    big, small, _ = _batch_pair(jnp.float32)
    leaves = zip(
        jax.tree_util.tree_leaves_with_path(big), jax.tree_util.tree_leaves(small), strict=True
    )
    for (path, a), b in leaves:
        assert np.array_equal(np.asarray(a)[2:5], np.asarray(b)), jax.tree_util.keystr(path)


@pytest.mark.slow  # two float64 compiles (~70 s); quick keeps test_runner's float32 check
@pytest.mark.usefixtures("x64")
def test_rollout_does_not_depend_on_the_batch():
    """Trial i's trace is the same in a batch of 3 or of 8.

    Not bit for bit: XLA:CPU vectorises the batch loop, and where the batch
    fills a SIMD register it contracts a·b + c into fused multiply-adds that
    the scalar remainder loop of a batch of 3 does not use (one ulp per
    operation; the stiff contact amplifies it in f). With FMA off
    (``--xla_cpu_max_isa=AVX``) the traces are bit-identical, see
    `test_rollout_batch_bit_identical_without_fma`. Here: agreement to
    rounding in float64.
    """
    big, small, run = _batch_pair(jnp.float64)
    a, b = run(big), run(small)
    for field in a._fields:
        x, y = np.asarray(getattr(a, field))[2:5], np.asarray(getattr(b, field))
        tol = _TOL_WRENCH if field in ("f", "tau", "force_peak") else _TOL_STATE
        scale = max(1.0, float(np.max(np.abs(y))))
        assert np.max(np.abs(x - y)) <= tol * scale, field


_BIT_IDENTITY_SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np, jaxident
    from jaxident.plants.analytic import AnalyticPlant
    sc = jaxident.get_scenario("simultaneous")
    run = jax.jit(jax.vmap(lambda t: jaxident.rollout(
        AnalyticPlant(), jaxident.paper_gains(), t, sc, jaxident.Horizon(0.5))))
    a = run(jaxident.sample_trials(4, 8))
    b = run(jaxident.sample_trials(4, 3, start=2))
    bad = [f for f in a._fields
           if not np.array_equal(np.asarray(getattr(a, f))[2:5], np.asarray(getattr(b, f)))]
    print("DIFFERENT:" + ",".join(bad) if bad else "IDENTICAL")
    """
)


@pytest.mark.slow
@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="x86 ISA flag")
def test_rollout_batch_bit_identical_without_fma():
    """With FMA contraction unavailable to XLA, batch size changes nothing at all."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = jaxconfig.xla_flags("--xla_cpu_max_isa=AVX")
    env.pop("JAX_ENABLE_X64", None)
    res = subprocess.run(
        [sys.executable, "-c", _BIT_IDENTITY_SCRIPT],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip().splitlines()[-1] == "IDENTICAL", res.stdout


@pytest.mark.slow  # shares the float64 batch-of-3 compile of the batch test
@pytest.mark.usefixtures("x64")
def test_same_seed_is_bit_identical():
    _, small, run = _batch_pair(jnp.float64)
    a = run(small)
    b = run(jaxident.sample_trials(4, 3, start=2, dtype=jnp.float64))
    for field in a._fields:
        assert np.array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field))), field
    c = run(jaxident.sample_trials(5, 3, start=2, dtype=jnp.float64))  # another seed differs
    assert not np.array_equal(np.asarray(a.theta_t), np.asarray(c.theta_t))


# --- the controller never sees the ground truth ------------------------------


class _ReplayPlant:
    """Returns recorded measurements by step index; the hidden object only sets the truth.

    Its truth is that of an object rigidly attached as the trial's
    ObjectParams say, at the recorded end-effector poses.
    """

    def __init__(self, recorded, dt):
        self.recorded = recorded
        self.dt = dt

    def reset(self, trial):
        return (jnp.zeros((), jnp.int32), trial.obj)

    def measure(self, state):
        k, _ = state
        return jax.tree_util.tree_map(lambda x: x[k], self.recorded)

    def step(self, state, qdot):
        k, obj = state
        return (k + 1, obj)

    def truth(self, state):
        k, obj = state
        m = self.measure(state)
        return jaxident.Truth(p_c=m.p1 + m.R1 @ obj.r1_e1, t=m.R2 @ obj.t_e2, k=m.R2 @ obj.k_e2)


def _record_measurements(plant, gains, trial, scenario, n_steps):
    """The Measurement of every control step of the closed loop."""
    ps = plant.reset(trial)
    cs = controller.init(plant.measure(ps), trial.init)

    def body(carry, _):
        ps, cs = carry
        meas = plant.measure(ps)
        cs, qdot = controller.step(gains, cs, meas, scenario, plant.dt)
        return (plant.step(ps, qdot), cs), meas

    _, meas = jax.lax.scan(body, (ps, cs), None, length=n_steps)
    return meas


@pytest.mark.usefixtures("strict")
def test_no_ground_truth_leak():
    scenario = jaxident.get_scenario("simultaneous")
    plant = AnalyticPlant()
    gains = jaxident.paper_gains()
    horizon = Horizon(1.0)
    trial = jax.tree_util.tree_map(lambda x: x[0], jaxident.sample_trials(6, 1))
    n_steps = round(horizon.seconds / plant.dt)
    recorded = jax.jit(lambda t: _record_measurements(plant, gains, t, scenario, n_steps))(trial)

    obj = trial.obj
    rot = so3_exp(jnp.array([0.3, -0.2, 0.1]))
    hidden = obj._replace(
        r1_e1=obj.r1_e1 + jnp.array([0.05, -0.03, 0.02]),
        t_e2=rot @ obj.t_e2,
        k_e2=rot @ obj.k_e2,
    )
    replay = _ReplayPlant(recorded, plant.dt)
    run = jax.jit(lambda t: rollout(replay, gains, t, scenario, horizon))
    true_run = run(trial)
    other_run = run(trial._replace(obj=hidden))
    for field in ("t_hat", "k_hat", "p_hat", "f", "tau", "qdot_peak"):
        a, b = np.asarray(getattr(true_run, field)), np.asarray(getattr(other_run, field))
        assert np.array_equal(a, b), f"{field} depends on the hidden ground truth"
    for field in ("theta_t", "theta_k", "pc_error"):
        a, b = np.asarray(getattr(true_run, field)), np.asarray(getattr(other_run, field))
        assert np.max(np.abs(a - b)) > 1e-2, f"{field} did not see the hidden ground truth"

    # The replay serves the recorded measurements at the recorded steps.
    per = round(1.0 / (plant.dt * horizon.record_hz))
    np.testing.assert_array_equal(np.asarray(true_run.f), np.asarray(recorded.f)[::per])
