"""Gradients through the MJX plant, and the CPU scheduler flag set on import.

Gradient loss: over a batch of 2 trials (vmap) of a 0.1 s simultaneous
rollout of the MJX plant at its 1 kHz control rate, recorded at 100 Hz,

    L = mean(θ_t + θ_k + ‖p_c − p̂_c‖) + w · mean(force_peak),

the estimation errors plus the per-period peak of the measured force (sensor
noise on, from fixed keys). The force peak makes the loss sensitive to the
ECTS linking number α: the MJX arms are servoed, not ideal velocity sources,
so how the motion is split between the arms changes the wrench. The six
gains of the adaptive laws and PI loops and α are perturbed in log space,
p = exp(u), as a tuner would parameterise them.

Reverse mode runs through MJX because the plant's solver makes one Newton
iteration (no ``while_loop``); the rollout checkpoints each recording period.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxident
from jaxident import jaxconfig
from jaxident.plants.factory import make_plant
from jaxident.rollout import Horizon, rollout
from jaxident.testing.finite_differences import central_differences

# Central differences in u = log p with step 1e-4. Measured in float64, the
# autodiff gradient agrees with them to ≤ 1e-5 relative for every parameter
# (worst: gamma_t, whose derivative is the smallest, ~5e-5); steps 1e-3 and
# 1e-5 give ≤ 1e-6 and ≤ 2e-5, so no argmax of the force peak switches within
# ±1e-3 and rounding stays small. The bound is 1e-3 relative.
_FD_STEP = 1e-4
_TOL_GRAD = 1e-3
_W_FORCE = 0.1  # [1/N]: the force peak (~2 N) weighs about as much as the angles

NAMES = ("gamma_t", "gamma_k", "alpha_f", "beta_f", "alpha_tau", "beta_tau", "alpha")
_SCENARIO = jaxident.get_scenario("simultaneous")
_N_TRIALS = 2
_HORIZON = Horizon(0.1, record_hz=100)  # 10 checkpointed periods of 10 control steps
_SHORT = Horizon(0.02, record_hz=100)  # 2 periods: the float32 finiteness check

_FLAG = jaxconfig.CPU_XLA_FLAGS


def _plant_and_trials(dtype):
    """The CLI's MJX plant (one sensor) and a batch of its trials.

    Call in the precision of the test: `MJXPlant.create` puts the model on
    the device at the dtype enabled at that moment.
    """
    plant, ranges = make_plant("mjx", None, 1)
    assert plant.mx.body_pos.dtype == dtype
    return plant, jaxident.sample_trials(0, _N_TRIALS, ranges, dtype=dtype)


def _gains(u):
    g = jaxident.paper_gains(u.dtype)
    return g._replace(**{n: jnp.exp(u[i]) for i, n in enumerate(NAMES)})


def _u0(dtype):
    g = jaxident.paper_gains(dtype)
    return jnp.log(jnp.stack([getattr(g, n) for n in NAMES]))


def _loss_fn(plant, horizon):
    def per_trial(u, trial):
        trace = rollout(plant, _gains(u), trial, _SCENARIO, horizon)
        est = jnp.mean(trace.theta_t + trace.theta_k + trace.pc_error)
        return est + _W_FORCE * jnp.mean(trace.force_peak)

    def loss(u, trials):
        return jnp.mean(jax.vmap(per_trial, in_axes=(None, 0))(u, trials))

    return loss


def _fd_and_grad(dtype=jnp.float64, step=_FD_STEP):
    """(autodiff gradient, central differences) of the loss at the paper's gains.

    One compilation (`jax.value_and_grad`): the differences use its loss value
    at the perturbed points, the gradient its reverse pass at u0.
    """
    plant, trials = _plant_and_trials(dtype)
    vg = jax.jit(jax.value_and_grad(_loss_fn(plant, _HORIZON)))
    u0 = _u0(dtype)
    g = np.asarray(vg(u0, trials)[1])
    fd = central_differences(lambda u: vg(jnp.asarray(u), trials)[0], u0, step)
    return g, fd


# Smallest |∂L/∂log α| / max_i |∂L/∂log gain_i| that counts as informative.
ALPHA_GRAD_MIN_RATIO = 1e-2


@pytest.fixture
def x64_mjx():
    """float64 without the ``x64`` fixture's rank-promotion error: MJX itself
    relies on implicit rank promotion (e.g. ``ximat * inert`` in ``com_pos``)."""
    with jax.enable_x64(True):
        yield


@pytest.mark.slow
@pytest.mark.usefixtures("x64_mjx")
def test_mjx_gradient_matches_finite_differences():
    g, fd = _fd_and_grad()
    assert np.all(np.isfinite(g)), g
    for i, name in enumerate(NAMES):
        assert abs(g[i] - fd[i]) <= _TOL_GRAD * abs(fd[i]), (
            f"dL/dlog {name}: autodiff {g[i]:.6e}, central differences {fd[i]:.6e}"
        )
    assert np.all(np.abs(fd) > 1e-7), f"a gain has no effect on the loss: {fd}"
    # α is not a spectator on MJX. On the analytic plant (an ideal velocity
    # source) ∂L/∂α is ~5e-5 of the largest component (docs/TUNING.md); on the
    # robot it is 3.4e-2 of it (servo lag and arm dynamics depend on which arm
    # moves). Require at least 200× the analytic ratio.
    assert abs(g[-1]) > ALPHA_GRAD_MIN_RATIO * np.abs(g).max(), g


@pytest.mark.slow
def test_mjx_gradient_is_finite_in_float32():
    """Tuning runs at the default precision: the gradient must stay finite there."""
    plant, trials = _plant_and_trials(jnp.float32)
    g = np.asarray(jax.jit(jax.grad(_loss_fn(plant, _SHORT)))(_u0(jnp.float32), trials))
    assert g.dtype == np.float32
    assert np.all(np.isfinite(g)), g
    assert np.all(g != 0.0), g


# --------------------------------------------------------- the CPU scheduler flag


def _run(code: str, env: dict, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        env=env,
        timeout=timeout,
    )


def _env_without_xla_flags() -> dict:
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    env["JAX_PLATFORMS"] = "cpu"
    return env


def test_import_leaves_user_xla_flags_alone():
    env = _env_without_xla_flags()
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=1"
    out = _run(
        """
        import os
        import jaxident
        print(repr(os.environ["XLA_FLAGS"]))
        """,
        env,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip() == repr("--xla_force_host_platform_device_count=1"), out.stdout


@pytest.mark.slow
def test_import_sets_scheduler_flag_and_big_mjx_batch_runs():
    """Without user flags, importing jaxident lets a vmapped batch of 1024 run on CPU,
    in float64 (x64) as in float32.

    On jaxlib 0.10 the first call of such a batch deadlocks under the
    concurrency-optimised scheduler; the timeout turns a deadlock into a failure.
    (One run for both properties: the big batch in float64 compiles once.)
    """
    out = _run(
        f"""
        import os
        assert "XLA_FLAGS" not in os.environ
        import jaxident
        assert os.environ["XLA_FLAGS"] == {_FLAG!r}, os.environ["XLA_FLAGS"]
        import jax, jax.numpy as jnp, numpy as np
        jax.config.update("jax_enable_x64", True)
        from jaxident.plants.mjx import MJXPlant
        p = MJXPlant.create(settle_steps=5)
        r = p.trial_ranges()
        tr = jaxident.sample_trials(0, 1024, r, dtype=jnp.float64)
        def run(t):
            s = p.reset(t)
            s = jax.lax.fori_loop(0, 5, lambda i, s: p.step(s, jnp.full(14, 0.01)), s)
            return p.measure(s), p.truth(s), p.weld_error(s)
        meas, truth, weld = jax.jit(jax.vmap(run))(tr)
        assert jax.devices()[0].platform == "cpu"
        assert meas.f.dtype == jnp.float64 and meas.f.shape == (1024, 1, 3)
        finite = meas._replace(q_lo=meas.q, q_hi=meas.q)  # the limits hold ±inf
        assert all(bool(jnp.isfinite(x).all()) for x in jax.tree_util.tree_leaves(finite))
        assert all(bool(jnp.isfinite(x).all()) for x in jax.tree_util.tree_leaves(truth))
        assert float(jnp.median(weld)) < 1e-4, float(jnp.median(weld))
        print("ok")
        """,
        _env_without_xla_flags(),
        timeout=1800,
    )
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr[-3000:]
