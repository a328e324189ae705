"""The closed loop of one trial, scanned over time (jit and vmap at the caller)."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from jaxident import controller, metrics, uncertainty
from jaxident.scenarios import Scenario, select
from jaxident.types import Gains, Trace, TrialParams
from jaxident.validation import check_rates

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class Horizon:
    """Static timing of a rollout.

    Attributes:
      seconds: simulated time [s].
      record_hz: rate of the recorded trace (≤ the control rate); one sample
        is taken at the start of each recording period, so samples sit at
        t = 0, 1/record_hz, …, seconds − 1/record_hz.
      unroll: unroll factor of the inner scan over the control steps of one
        recording period (`jax.lax.scan`'s ``unroll``): fewer loop iterations,
        a longer compile, the same values. On the analytic plant 10 was
        slower than 1 on CPU and GPU (benchmarks/README.md).
    """

    seconds: float = 30.0
    record_hz: float = 100.0
    unroll: int = 1

    def layout(self, dt: float) -> tuple[int, int]:
        """(number of recorded samples, control steps per sample)."""
        check_rates(dt, self.seconds, self.record_hz)
        per = round(1.0 / (dt * self.record_hz))
        n = round(self.seconds * self.record_hz)
        return n, per


def rollout(
    plant: Any,
    gains: Gains,
    trial: TrialParams,
    scenario: Scenario,
    horizon: Horizon = Horizon(),
    checkpoint: str = "period",
    truncate_every: int | None = None,
) -> Trace:
    """Run the closed loop measure → controller → plant for one trial.

    Each control step: the plant is measured, the errors of the current
    estimates are recorded (at the start of each recording period), the
    controller advances, and the plant executes q̇. With the default
    checkpointing, memory for reverse mode grows with the number of recorded
    samples only: each recording period is a `jax.checkpoint`-ed inner scan.

    Args:
      plant: an object with ``reset``, ``measure``, ``step``, ``truth``, ``dt``.
      gains: controller gains.
      trial: one trial (unbatched; vmap this function for batches).
      scenario: static scenario configuration.
      horizon: static timing.
      checkpoint: what reverse mode recomputes instead of storing.
        ``"period"`` (default): each recording period is rematerialised, so
        only its intermediates are held at a time. ``"step"``: in addition,
        each control step is rematerialised inside its period, so the
        backward pass stores only the carry of each step, not every
        intermediate (faster on a GPU at large batches, slower at small
        ones and on a CPU; benchmarks/README.md). ``"none"``: store
        everything (memory grows with the whole horizon). Forward values
        are the same.
      truncate_every: truncated backpropagation: if set to K, the carry is
        passed through `jax.lax.stop_gradient` at the start of every K-th
        recording period (0, K, 2K, …), so a gradient reaches back at most K
        periods. The forward values are unchanged; with K ≥ the number of
        periods the gradient is the full one (the initial carry does not
        depend on the gains). None (default): full backpropagation.

    Returns:
      A `Trace` whose leaves have a leading time axis of ``horizon`` samples.
    """
    # GPUs default to reduced-precision (TF32) float32 matmuls, which is too
    # coarse for rotations and the Riccati update: ask for full precision.
    with jax.default_matmul_precision("highest"):
        return _rollout(plant, gains, trial, scenario, horizon, checkpoint, truncate_every)


CHECKPOINTS = ("period", "step", "none")


def initial_carry(plant: Any, trial: TrialParams) -> tuple:
    """The scan carry at t = 0: (plant state, controller state) of one trial."""
    plant_state = plant.reset(trial)
    return plant_state, controller.init(plant.measure(plant_state), trial.init)


def period_body(plant: Any, gains: Gains, scenario: Scenario, horizon: Horizon, checkpoint: str):
    """``body(carry, _) -> (carry, Trace sample)``: one recording period of `rollout`.

    `rollout` scans it over the horizon; a caller may scan it over a part of
    the horizon from a carry of its own (`initial_carry`, or the carry a
    previous part returned) to run the horizon in segments.
    """
    if checkpoint not in CHECKPOINTS:
        raise ValueError(f"checkpoint must be one of {CHECKPOINTS}, got {checkpoint!r}")
    dt = plant.dt
    _, per = horizon.layout(dt)

    def control_step(carry, _):
        ps, cs = carry
        meas = plant.measure(ps)
        # Diagnostic: hand the true joint location over.
        cs = select(scenario.oracle_pc, lambda: cs._replace(p_hat=plant.truth(ps).p_c), lambda: cs)
        cs, qdot = controller.step(gains, cs, meas, scenario, dt)
        ps = plant.step(ps, qdot)
        peaks = (
            jnp.max(jnp.linalg.norm(meas.f, axis=-1)),
            jnp.max(jnp.abs(qdot)),
            metrics.limit_margin(meas.q, meas.q_lo, meas.q_hi),
        )
        return (ps, cs), peaks

    if checkpoint == "step":
        control_step = jax.checkpoint(control_step, prevent_cse=False)

    def record_period(carry, _):
        ps, cs = carry
        meas = plant.measure(ps)
        truth = plant.truth(ps)
        shown = select(scenario.oracle_pc, lambda: cs._replace(p_hat=truth.p_c), lambda: cs)
        err = metrics.errors(truth, shown, meas)
        bounds = controller.angle_bounds(shown, scenario)
        carry, (f_peak, qd_peak, margin) = jax.lax.scan(
            control_step, carry, None, length=per, unroll=horizon.unroll
        )
        sample = Trace(
            time=cs.time,
            theta_t=err["theta_t"],
            theta_k=err["theta_k"],
            pc_error=err["pc_error"],
            pc_error_perp=err["pc_error_perp"],
            pc_error_c=err["pc_error_c"],
            pc_error_e1=err["pc_error_e1"],
            t_hat=err["t_hat"],
            k_hat=err["k_hat"],
            p_hat=shown.p_hat,
            f=meas.f,
            tau=meas.tau,
            force_peak=jnp.max(f_peak),
            qdot_peak=jnp.max(qd_peak),
            limit_margin=jnp.min(margin),
            pc_cov=shown.unc.Sigma,
            pc_radius=uncertainty.region_radius(shown.unc.Sigma),
            pc_nees=err["pc_nees"],
            pc_nees_perp=err["pc_nees_perp"],
            theta_t_bound=bounds[0],
            theta_k_bound=bounds[1],
        )
        return carry, sample

    return record_period if checkpoint == "none" else jax.checkpoint(record_period)


def _rollout(plant, gains, trial, scenario, horizon, checkpoint, truncate_every) -> Trace:
    body = period_body(plant, gains, scenario, horizon, checkpoint)
    n_rec, _ = horizon.layout(plant.dt)
    plant_state, ctrl_state = initial_carry(plant, trial)
    if truncate_every is None:
        _, trace = jax.lax.scan(body, (plant_state, ctrl_state), None, length=n_rec)
        return trace
    if truncate_every < 1:
        raise ValueError(f"truncate_every must be a positive period count, got {truncate_every}")

    def truncated(carry, i):
        cut = i % truncate_every == 0
        carry = jax.tree_util.tree_map(lambda x: jnp.where(cut, jax.lax.stop_gradient(x), x), carry)
        return body(carry, None)

    _, trace = jax.lax.scan(truncated, (plant_state, ctrl_state), jnp.arange(n_rec))
    return trace


def joint_location_error(plant: Any, plant_state, p_hat: Array) -> Array:
    """p_c − p̂_c in the world frame, for evaluations that need the vector, not
    only the norm `Trace.pc_error` (e.g. the coverage of an uncertainty region)."""
    return plant.truth(plant_state).p_c - p_hat


def errors_now(plant: Any, plant_state, ctrl_state) -> dict[str, Array]:
    """`metrics.errors` of the controller's estimates at this instant, for evaluations
    that run their own loop (e.g. the coverage study's extra filter statistics)."""
    return metrics.errors(plant.truth(plant_state), ctrl_state, plant.measure(plant_state))


def all_finite(trace: Trace) -> Array:
    """True where every recorded value of a trial is finite (leading axes kept)."""
    leaves = jax.tree_util.tree_leaves(trace)
    n_lead = trace.time.ndim
    flags = [jnp.all(jnp.isfinite(x.reshape(x.shape[:n_lead] + (-1,))), -1) for x in leaves]
    return jnp.all(jnp.stack(flags), axis=(0, -1)) if n_lead else jnp.all(jnp.stack(flags))
