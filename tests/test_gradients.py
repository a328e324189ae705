"""Gradients of a closed-loop loss with respect to the tunable gains.

Loss: mean of θ_t + θ_k over the last second of a 2 s simultaneous rollout
of a batch of 3 trials (sensor noise on, from fixed keys). The six gains of
the adaptive laws and PI loops are perturbed in log space, p = exp(u), as a
tuner would parameterise them; dL/du = p dL/dp.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxident
from jaxident.plants.analytic import AnalyticPlant
from jaxident.rollout import Horizon, rollout
from jaxident.testing.finite_differences import central_differences

# Central differences in u = log p with step 1e-4: truncation O(1e-8 L''') and
# rounding 1e-16 / 1e-4; measured agreement is ~1e-6, the bound 1e-3.
_FD_STEP = 1e-4
_TOL_GRAD = 1e-3
# grad(mean ∘ vmap) and mean(vmap(grad)) sum the same terms in another order,
# and each per-trial gradient is a sum over 2 000 steps whose terms largely
# cancel (α_f, α_τ), so the order shows at ~1e-12 relative in float64. The
# bound is that rounding floor measured on the batched gradient itself (the
# same batch, trials permuted) times this factor; a vmap error is O(1).
_VMAP_FACTOR = 10.0
_VMAP_MIN_REL = 1e-14  # floor of the floor, should a permutation change nothing

NAMES = ("gamma_t", "gamma_k", "alpha_f", "beta_f", "alpha_tau", "beta_tau")
_SCENARIO = jaxident.get_scenario("simultaneous")
_PLANT = AnalyticPlant()
_HORIZON = Horizon(2.0)
_LAST = 100  # samples in the last second at 100 Hz
_N_TRIALS = 3

_traces = {"per_trial": 0}


def _gains(u, dtype):
    g = jaxident.paper_gains(dtype)
    return g._replace(**{n: jnp.exp(u[i]) for i, n in enumerate(NAMES)})


def _per_trial(u, trial):
    _traces["per_trial"] += 1
    trace = rollout(_PLANT, _gains(u, u.dtype), trial, _SCENARIO, _HORIZON)
    return jnp.mean(trace.theta_t[-_LAST:] + trace.theta_k[-_LAST:])


def _loss(u, trials):
    return jnp.mean(jax.vmap(_per_trial, in_axes=(None, 0))(u, trials))


def _u0(dtype):
    g = jaxident.paper_gains(dtype)
    return jnp.log(jnp.stack([getattr(g, n) for n in NAMES]))


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
@pytest.mark.usefixtures("x64")
def test_gradient_matches_finite_differences_and_vmap():
    trials = jaxident.sample_trials(0, _N_TRIALS, dtype=jnp.float64)
    u0 = _u0(jnp.float64)
    vg = jax.jit(jax.value_and_grad(_loss))  # one compilation for the loss and its gradient
    grad = lambda u, tr: vg(u, tr)[1]  # noqa: E731
    g = np.asarray(grad(u0, trials))
    assert np.all(np.isfinite(g)), g

    fd = central_differences(lambda u: vg(jnp.asarray(u), trials)[0], u0, _FD_STEP)
    for i, name in enumerate(NAMES):
        assert abs(g[i] - fd[i]) <= _TOL_GRAD * abs(fd[i]), (
            f"dL/dlog {name}: autodiff {g[i]:.6e}, central differences {fd[i]:.6e}"
        )
    assert np.all(np.abs(fd) > 1e-7), "a gain has no effect on the loss: the check is void"

    # grad of the batched loss = mean of the per-trial gradients.
    per_trial = jax.jit(jax.vmap(jax.grad(_per_trial), in_axes=(None, 0)))(u0, trials)
    per_trial = np.asarray(per_trial)
    assert per_trial.shape == (_N_TRIALS, len(NAMES))
    permuted = jax.tree_util.tree_map(lambda x: x[::-1], trials)
    floor = np.max(np.abs(np.asarray(grad(u0, permuted)) - g) / np.abs(g))
    rel = np.abs(per_trial.mean(0) - g) / np.abs(g)
    assert np.all(rel <= _VMAP_FACTOR * max(floor, _VMAP_MIN_REL)), (rel, floor)
    assert not np.allclose(per_trial[0], per_trial[1])  # trials do differ

    # A second call with new gain values does not retrace.
    before = _traces["per_trial"]
    grad(u0 + 0.1, trials).block_until_ready()
    assert _traces["per_trial"] == before, "grad retraced for new gain values"


@pytest.mark.usefixtures("strict")
def test_gradient_is_finite_in_float32():
    """Tuning runs at the default precision: the gradient must stay finite there."""
    trials = jaxident.sample_trials(0, _N_TRIALS)
    g = np.asarray(jax.jit(jax.grad(_loss))(_u0(jnp.float32), trials))
    assert g.dtype == np.float32
    assert np.all(np.isfinite(g)), g
    assert np.all(g != 0.0)


# The three checkpointing modes differentiate the same program; XLA may
# reassociate sums differently in each: measured agreement ~1e-15, bound 1e-10.
_TOL_MODES = 1e-10


def _mode_loss(u, trials, mode):
    def one(trial):
        tr = rollout(_PLANT, _gains(u, u.dtype), trial, _SCENARIO, Horizon(0.3), checkpoint=mode)
        return jnp.mean(tr.theta_t + tr.theta_k + tr.pc_error)

    return jnp.mean(jax.vmap(one)(trials))


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
@pytest.mark.usefixtures("x64")
@pytest.mark.parametrize("mode", ["step", "none"])
def test_checkpoint_modes_give_the_same_gradient(mode):
    trials = jaxident.sample_trials(1, 2, dtype=jnp.float64)
    u0 = _u0(jnp.float64)
    grad = jax.jit(jax.grad(_mode_loss), static_argnums=2)
    reference = np.asarray(grad(u0, trials, "period"))
    assert np.all(np.abs(reference) > 0), reference
    np.testing.assert_allclose(grad(u0, trials, mode), reference, rtol=_TOL_MODES)


def test_checkpoint_mode_is_checked():
    trial = jaxident.sample_trials(0, 1)
    one = jax.tree_util.tree_map(lambda x: x[0], trial)
    with pytest.raises(ValueError, match="checkpoint must be one of"):
        rollout(_PLANT, jaxident.paper_gains(), one, _SCENARIO, Horizon(0.1), checkpoint=True)
