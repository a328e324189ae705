"""Input validation: every check raises a ValueError that names the fix."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxident
from jaxident import validation
from jaxident.plants.analytic import AnalyticPlant
from jaxident.rollout import Horizon, all_finite, rollout


@pytest.fixture(scope="module")
def trials():
    return jax.tree_util.tree_map(np.asarray, jaxident.sample_trials(0, 4))


def _with(trials, **fields):
    """A copy of the trials with some fields replaced (obj.x / init.x by dotted name)."""
    obj, init = trials.obj._asdict(), trials.init._asdict()
    top = {}
    for name, v in fields.items():
        group, _, leaf = name.rpartition("__")
        {"obj": obj, "init": init, "": top}[group][leaf] = v
    return trials._replace(obj=trials.obj._replace(**obj), init=trials.init._replace(**init), **top)


# --- gains -------------------------------------------------------------------


def test_paper_gains_pass():
    validation.check_gains(jaxident.paper_gains())
    validation.check_gains(jaxident.paper_gains()._replace(beta_f=0.0, beta_tau=0.0, null_gain=0.0))


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("gamma_t", 0.0, r"gamma_t must be > 0"),
        ("gamma_k", -1.0, r"gamma_k must be > 0"),
        ("alpha_f", 0.0, r"alpha_f must be > 0.*stabilises"),
        ("alpha_tau", -0.5, r"alpha_tau must be > 0"),
        ("beta_f", -0.1, r"beta_f must be >= 0.*0 disables"),
        ("beta_tau", -0.1, r"beta_tau must be >= 0"),
        ("damping", 0.0, r"damping must be > 0"),
        ("null_gain", -1.0, r"null_gain must be >= 0"),
        ("f_d", -2.0, r"f_d must be >= 0"),
        ("alpha", 1.5, r"alpha .* must lie in \[0, 1\]"),
        ("alpha", -0.1, r"alpha .* must lie in \[0, 1\]"),
        ("gamma_t", np.nan, r"gamma_t must be finite"),
        ("beta_f", np.inf, r"beta_f must be finite"),
        ("Q", np.eye(2), r"Q .* must have shape \(3, 3\)"),
        ("Q", np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]), r"Q .* must be symmetric"),
        ("R", np.diag([1.0, 0.0, 1.0]), r"R .* must be positive definite.*identity"),
        ("Q", -np.eye(3), r"Q .* must be positive definite"),
        ("R", np.full((3, 3), np.nan), r"R must be finite"),
    ],
)
def test_bad_gains(field, value, match):
    gains = jaxident.paper_gains()._replace(**{field: jnp.asarray(value, jnp.float32)})
    with pytest.raises(ValueError, match=match):
        validation.check_gains(gains)


def test_batched_gains_checked_member_by_member():
    g = jaxident.paper_gains()
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), g)
    validation.check_gains(batch)
    bad = batch._replace(gamma_t=jnp.array([1000.0, -1.0]))
    with pytest.raises(ValueError, match="gamma_t must be > 0"):
        validation.check_gains(bad)


def test_traced_gains_are_refused():
    with pytest.raises(TypeError, match="before jax.jit"):
        jax.jit(validation.check_gains)(jaxident.paper_gains())


# --- trials ------------------------------------------------------------------


def test_sampled_trials_pass(trials):
    validation.check_trials(trials)


def test_trials_need_a_batch_axis(trials):
    one = jax.tree_util.tree_map(lambda x: x[0], trials)
    with pytest.raises(ValueError, match=r"leading batch axis.*\(n, 3\)"):
        validation.check_trials(one)


def test_trials_shapes_must_agree(trials):
    with pytest.raises(ValueError, match=r"R_e1 must have shape \(4, 3, 3\)"):
        validation.check_trials(_with(trials, R_e1=trials.R_e1[:3]))
    with pytest.raises(ValueError, match=r"key must have leading batch axis 4"):
        validation.check_trials(_with(trials, key=trials.key[:2]))


@pytest.mark.parametrize("field", ["obj__t_e2", "obj__k_e2", "init__t_hat_e2", "init__k_hat_e2"])
def test_zero_and_non_unit_axes(trials, field):
    group, leaf = field.split("__")
    v = np.array(getattr(getattr(trials, group), leaf))
    zero = v.copy()
    zero[2] = 0.0
    with pytest.raises(ValueError, match=rf"{leaf} is a zero vector in trials 2.*normalise it"):
        validation.check_trials(_with(trials, **{field: zero}))
    long = v.copy()
    long[1] *= 1.01
    with pytest.raises(ValueError, match=rf"{leaf} must be a unit vector.*trials 1 .*normalise"):
        validation.check_trials(_with(trials, **{field: long}))
    nan = v.copy()
    nan[3, 0] = np.nan
    with pytest.raises(ValueError, match=rf"{leaf} must be finite; trials 3"):
        validation.check_trials(_with(trials, **{field: nan}))
    # Within the tolerance is accepted (float32 renormalisation noise).
    validation.check_trials(_with(trials, **{field: v * (1 + 0.5 * validation.UNIT_TOL)}))


def test_collinear_t_and_k(trials):
    k = np.array(trials.obj.k_e2)
    k[1] = -trials.obj.t_e2[1]
    with pytest.raises(ValueError, match=r"must not be collinear.*trials 1"):
        validation.check_trials(_with(trials, obj__k_e2=k))


def test_initial_estimate_errors_below_half_pi(trials):
    t_hat = np.array(trials.init.t_hat_e2)
    t_hat[[0, 3]] = -t_hat[[0, 3]]  # π − 0.15 rad off
    with pytest.raises(ValueError, match=r"∠\(t, t̂\) must be below π/2.*trials 0, 3"):
        validation.check_trials(_with(trials, init__t_hat_e2=t_hat))
    k_hat = np.array(trials.init.k_hat_e2)
    k = trials.obj.k_e2[2]
    perp = np.cross(k, trials.obj.t_e2[2])
    perp /= np.linalg.norm(perp)
    k_hat[2] = np.cos(math.pi / 2 + 1e-3) * k + np.sin(math.pi / 2 + 1e-3) * perp
    with pytest.raises(ValueError, match=r"∠\(k, k̂\) must be below π/2.*trials 2"):
        validation.check_trials(_with(trials, init__k_hat_e2=k_hat))


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("init__pc_std0", 0.0, r"init.pc_std0 must be a positive length"),
        ("init__pc_std0", np.nan, r"init.pc_std0 must be a positive length"),
        ("init__sensor_std", [-0.3, 0.02], r"init.sensor_std must be positive noise levels"),
        ("init__angle_bound0", 4.0, r"init.angle_bound0 must be an angle in \(0, π\]"),
        ("init__angle_bound0", 0.0, r"init.angle_bound0 must be an angle"),
    ],
)
def test_priors_and_datasheet_are_checked(trials, field, value, match):
    bad = np.array(getattr(trials.init, field.split("__")[1]))
    bad[2] = value
    with pytest.raises(ValueError, match=match + r".*trials 2 "):
        validation.check_trials(_with(trials, **{field: bad}))


def test_rotations_must_be_orthonormal(trials):
    R = np.array(trials.R_e2)
    R[1] *= 1.01
    with pytest.raises(ValueError, match=r"R_e2 must be a rotation matrix.*trials 1"):
        validation.check_trials(_with(trials, R_e2=R))
    R = np.array(trials.R_e1)
    R[0] = -R[0]  # a reflection: orthogonal, det −1
    with pytest.raises(ValueError, match=r"R_e1 must be a rotation matrix.*trials 0"):
        validation.check_trials(_with(trials, R_e1=R))


def test_positions_must_be_finite(trials):
    p = np.array(trials.p_e2)
    p[2, 1] = np.inf
    with pytest.raises(ValueError, match=r"p_e2 must be finite; trials 2"):
        validation.check_trials(_with(trials, p_e2=p))


# --- rates -------------------------------------------------------------------


def test_good_rates():
    validation.check_rates(1e-3, 30.0, 100.0)
    validation.check_rates(1e-3, 2.5, 1000.0)
    validation.check_rates(2e-3, 0.01, 100.0)


@pytest.mark.parametrize(
    "dt, horizon, hz, match",
    [
        (0.0, 30.0, 100.0, r"dt must be positive"),
        (-1e-3, 30.0, 100.0, r"dt must be positive"),
        (1e-3, 0.0, 100.0, r"horizon must be positive"),
        (1e-3, math.inf, 100.0, r"horizon must be positive and finite"),
        (1e-3, 30.0, 0.0, r"record rate must be positive"),
        (1e-3, 30.0, 2000.0, r"exceeds the control rate"),
        (1e-3, 30.0, 300.0, r"whole multiple of the record rate.*divides"),
        (1e-3, 0.004, 100.0, r"shorter than one recording period"),
        (1e-3, 30.005, 100.0, r"whole number of recording periods.*use 30 s"),
    ],
)
def test_bad_rates(dt, horizon, hz, match):
    with pytest.raises(ValueError, match=match):
        validation.check_rates(dt, horizon, hz)


def test_horizon_layout_uses_check_rates():
    assert Horizon(30.0, 100.0).layout(1e-3) == (3000, 10)
    with pytest.raises(ValueError, match="whole multiple of the record rate"):
        Horizon(1.0, 300.0).layout(1e-3)


# --- non-finite trials -------------------------------------------------------


def test_nonfinite_trials_lists_indices():
    assert validation.nonfinite_trials(np.array([True, False, True, False])) == [1, 3]
    assert validation.nonfinite_trials([True, True]) == []
    with pytest.raises(ValueError, match="one flag per trial"):
        validation.nonfinite_trials(np.ones((2, 2), bool))


class _NaNPlant:
    """The analytic plant with NaN injected into the measured force of one trial at one step."""

    def __init__(self, inner, poison, at_step):
        self.inner, self.poison, self.at_step = inner, poison, at_step
        self.dt = inner.dt

    def reset(self, trial):
        return self.inner.reset(trial)

    def step(self, state, qdot):
        return self.inner.step(state, qdot)

    def truth(self, state):
        return self.inner.truth(state)

    def measure(self, state):
        m = self.inner.measure(state)
        hit = self.poison & (state.step == self.at_step)
        return m._replace(f=jnp.where(hit, jnp.nan, m.f))


@pytest.mark.slow  # a rollout compile of its own (~40 s)
@pytest.mark.usefixtures("strict")
def test_all_finite_flags_the_poisoned_trial_only():
    trials = jaxident.sample_trials(0, 4)
    poison = jnp.array([False, False, True, False])
    scenario = jaxident.get_scenario("simultaneous")
    gains = jaxident.paper_gains()

    def one(trial, flag):
        plant = _NaNPlant(AnalyticPlant(), flag, at_step=123)
        return rollout(plant, gains, trial, scenario, Horizon(0.3))

    trace = jax.jit(jax.vmap(one))(trials, poison)
    flags = np.asarray(all_finite(trace))
    assert flags.tolist() == [True, True, False, True]
    assert validation.nonfinite_trials(flags) == [2]
    # The NaN reached the estimates of trial 2 only (the filter consumed it).
    assert not np.all(np.isfinite(np.asarray(trace.p_hat)[2]))
    assert np.all(np.isfinite(np.asarray(trace.p_hat)[[0, 1, 3]]))
