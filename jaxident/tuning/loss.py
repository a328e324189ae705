"""The tuning loss: identification errors, peak penalties, a tail term (docs/TUNING.md).

The gradient flows through the whole closed loop (plant, Kalman filter,
adaptive laws, ECTS), one `jax.checkpoint`-ed recording period at a time,
optionally truncated every K periods.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxident.rollout import Horizon, rollout
from jaxident.scenarios import Scenario, ScenarioData
from jaxident.tuning.params import from_unconstrained, reference_from_unconstrained
from jaxident.types import Gains, Trace, TrialParams

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """Weights of the tuning loss (docs/TUNING.md says why these defaults).

    Attributes:
      w_theta: weight of θ_t and θ_k [1/rad] (each DOF the scenario estimates).
      w_pc: weight of ‖p_c − p̂_c‖ [1/m]; 2 makes 1 cm of joint-location error
        count like 0.02 rad of angle error.
      time_power: w(t) = (t / T)^time_power; 1: linear, so the initial error
        (which no gain can change) has no weight and late accuracy counts most.
      w_force: weight of the peak-wrench penalty
        relu(mean_i max_t ‖f_i(t)‖ / force_limit − 1)².
      force_ratio: force_limit = force_ratio × the same batch-mean peak under
        the starting gains on the validation trials, unless force_limit is set.
      force_limit: absolute limit [N]; overrides force_ratio.
      w_qdot: weight of the same penalty on max_t ‖q̇‖_∞ (0: off).
      qdot_ratio, qdot_limit: as for the force.
      w_cvar: weight of the tail term: each scenario block's CVaR (`cvar`, the
        mean of its worst trials' errors) added to its mean error (0: off).
      cvar: the worst trials' share of each block, in (0, 1]: the mean of
        its ⌈cvar · n⌉ largest per-trial errors.
      penalties: for a mixed batch (``--scenario all``), ``"scenario"``
        (default): one penalty per scenario block on its own mean peak
        against its own limit (the paper gains' peak in that scenario × the
        ratio), summed, so that no scenario can spend the allowance another
        leaves unused; ``"batch"``: one on the whole batch's mean peak (runs
        recorded before the option existed). The same for a single scenario.
    """

    w_theta: float = 1.0
    w_pc: float = 2.0
    time_power: float = 1.0
    w_force: float = 10.0
    force_ratio: float = 1.2
    force_limit: float | None = None
    w_qdot: float = 0.0
    qdot_ratio: float = 1.5
    qdot_limit: float | None = None
    penalties: str = "scenario"
    w_cvar: float = 0.0
    cvar: float = 0.05


PENALTIES = ("batch", "scenario")


class Limits(NamedTuple):
    """Penalty thresholds, traced so that changing them does not recompile."""

    force: Array  # shape=() or (scenarios,) with per-scenario penalties, N
    qdot: Array  # shape as force, rad/s or m/s (the plant's joint units)


def time_weights(times: Array, power: float) -> Array:
    """w(t) = (t / T)^power, normalised to sum to 1 over the samples (T: horizon end)."""
    T = times[-1] + (times[1] - times[0] if times.shape[0] > 1 else 1.0)
    w = (times / T) ** power if power else jnp.ones_like(times)
    return w / jnp.sum(w)


# A tuning problem's scenario: one `Scenario`, or several run as one mixed
# batch (`jaxident tune --scenario all`): the batch is split into equal,
# consecutive blocks, one per scenario, in this order.
Scenarios = Scenario | tuple[Scenario, ...]


def mixed_data(scenarios: tuple[Scenario, ...], n: int) -> ScenarioData:
    """Per-trial scenario data of a mixed batch of ``n`` trials (equal blocks)."""
    if n % len(scenarios):
        raise ValueError(
            f"a batch of {n} trials does not split into {len(scenarios)} equal scenario blocks: "
            f"use a multiple of {len(scenarios)}"
        )
    return ScenarioData.stack(scenarios, [n // len(scenarios)] * len(scenarios))


def trial_errors(trace: Trace, scenario: Scenarios, cfg: LossConfig) -> Array:
    """Per-trial time-weighted error, shape = leading axes of ``trace`` without time.

    Each trial counts θ_t and θ_k of the DOF its scenario estimates.
    """
    w = time_weights(trace.time.reshape(-1, trace.time.shape[-1])[0], cfg.time_power)
    e = cfg.w_pc * trace.pc_error
    if isinstance(scenario, tuple):  # per-trial flags, trials on the leading axis
        data = mixed_data(scenario, trace.pc_error.shape[0])
        tr = data.translate.reshape((-1,) + (1,) * (e.ndim - 1))
        ro = data.rotate.reshape(tr.shape)
        theta = jnp.where(tr, trace.theta_t, 0.0) + jnp.where(ro, trace.theta_k, 0.0)
        e = e + cfg.w_theta * theta
    else:
        if scenario.translate:
            e = e + cfg.w_theta * trace.theta_t
        if scenario.rotate:
            e = e + cfg.w_theta * trace.theta_k
    return jnp.sum(e * w, axis=-1)


def tail_count(fraction: float, n: int) -> int:
    """How many of ``n`` trials are the worst ``fraction``: ⌈fraction · n⌉, at least 1."""
    return max(1, min(n, math.ceil(round(fraction * n, 9))))


def cvar(x: Array, fraction: float) -> Array:
    """The conditional value at risk of the last axis of ``x``: the mean of its
    `tail_count` largest entries (the worst ``fraction`` of the trials)."""
    k = tail_count(fraction, x.shape[-1])
    return jnp.mean(jax.lax.top_k(x, k)[0], axis=-1)


def peaks(trace: Trace) -> tuple[Array, Array]:
    """Per-trial max over time of ‖f‖ and of ‖q̇‖_∞."""
    return jnp.max(trace.force_peak, -1), jnp.max(trace.qdot_peak, -1)


def batch_loss(
    trace: Trace, scenario: Scenarios, cfg: LossConfig, limits: Limits
) -> tuple[Array, dict[str, Array]]:
    """The tuning loss of a batch of traces (leading axis: trials) and its parts.

    A mixed batch's error is the sum over its scenarios of their mean errors
    (the blocks are equal, so: the number of scenarios × the batch mean). With
    ``cfg.w_cvar`` the loss adds w_cvar × the sum over the blocks of their
    CVaR (`cvar`), reported as ``aux["tail"]`` (unweighted).
    """
    n_sc = len(scenario) if isinstance(scenario, tuple) else 1
    e = trial_errors(trace, scenario, cfg)
    err = n_sc * jnp.mean(e)
    f_pk, qd_pk = peaks(trace)
    if cfg.penalties == "scenario" and n_sc > 1:  # each block's mean, shape (n_sc,)
        f_mean, qd_mean = (jnp.mean(x.reshape((n_sc, -1) + x.shape[1:]), 1) for x in (f_pk, qd_pk))
    else:
        f_mean, qd_mean = jnp.mean(f_pk), jnp.mean(qd_pk)
    hinge = lambda x, lim: jnp.sum(jax.nn.relu(x / lim - 1.0) ** 2)
    pen_f = cfg.w_force * hinge(f_mean, limits.force) if cfg.w_force else 0.0
    pen_q = cfg.w_qdot * hinge(qd_mean, limits.qdot) if cfg.w_qdot else 0.0
    loss = err + pen_f + pen_q
    aux = dict(error=err, force_peak=f_mean, qdot_peak=qd_mean, penalty=pen_f + pen_q)
    if cfg.w_cvar:
        aux["tail"] = jnp.sum(cvar(e.reshape(n_sc, -1), cfg.cvar))
        loss = loss + cfg.w_cvar * aux["tail"]
    return loss, aux


@dataclasses.dataclass(frozen=True)
class Problem:
    """Everything static about a tuning problem (hashable: one compile per problem)."""

    plant: Any
    scenario: Scenarios
    horizon: Horizon
    free: tuple[str, ...]
    loss: LossConfig = LossConfig()
    truncate_every: int | None = None
    checkpoint: str = "period"


def traces(
    problem: Problem, gains: Gains, trials: TrialParams, scenario: Scenarios | None = None
) -> Trace:
    """Batched rollout (leading trial axis), with the problem's truncation.

    ``scenario`` (default: the problem's) may carry traced reference-motion
    fields (`tuning.params.reference_from_unconstrained`). A mixed problem
    runs its scenarios as per-trial data in one batch.
    """
    scenario = problem.scenario if scenario is None else scenario
    fn = lambda tr, sc: rollout(
        problem.plant,
        gains,
        tr,
        sc,
        problem.horizon,
        checkpoint=problem.checkpoint,
        truncate_every=problem.truncate_every,
    )
    if isinstance(scenario, tuple):
        n = jax.tree_util.tree_leaves(trials)[0].shape[0]
        return jax.vmap(fn)(trials, mixed_data(scenario, n))
    return jax.vmap(lambda tr: fn(tr, scenario))(trials)


def loss_fn(
    u: dict[str, Array], fixed: Gains, trials: TrialParams, limits: Limits, problem: Problem
) -> tuple[Array, dict[str, Array]]:
    """Loss of the gains ``from_unconstrained(u, fixed)`` on a batch of trials, with the
    problem's reference motion or ``u``'s entries of it."""
    gains = from_unconstrained(u, fixed)
    scenario = reference_from_unconstrained(u, problem.scenario)
    return batch_loss(traces(problem, gains, trials, scenario), scenario, problem.loss, limits)


def trial_loss(u: dict[str, Array], fixed: Gains, trial: TrialParams, problem: Problem) -> Array:
    """Loss of one (unbatched) trial without the batch-level penalties (one scenario)."""
    if isinstance(problem.scenario, tuple):
        raise ValueError("trial_loss needs a single-scenario problem, not --scenario all")
    gains = from_unconstrained(u, fixed)
    scenario = reference_from_unconstrained(u, problem.scenario)
    tr = rollout(
        problem.plant,
        gains,
        trial,
        scenario,
        problem.horizon,
        checkpoint=problem.checkpoint,
        truncate_every=problem.truncate_every,
    )
    return trial_errors(tr, scenario, problem.loss)


def value_and_grad(problem: Problem) -> Callable:
    """``f(u, fixed, trials, limits) -> ((loss, aux), grad_u)`` (not jitted)."""
    return jax.value_and_grad(
        lambda u, fixed, trials, limits: loss_fn(u, fixed, trials, limits, problem),
        has_aux=True,
    )
