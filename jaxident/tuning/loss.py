"""The tuning loss: identification errors, peak penalties, a tail term (docs/TUNING.md).

Two objectives (`OBJECTIVES`): ``error``, the time-weighted errors; and
``tail-ratio``, the tail of one final error relative to its mean, with the
other errors and tails held at the start gains' (`tail_ratio_loss`).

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
import numpy as np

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
      objective: ``"error"`` (the errors above) or ``"tail-ratio"``
        (`tail_ratio_loss`: the tail of ``tail_target``'s final value over its
        mean; w_theta, w_pc, time_power and w_cvar are then unused).
      blocks: for a mixed batch, the ratio of its scenario blocks' sizes (in
        the order of the scenarios; () : equal blocks).
      tail_target: ``"SCENARIO:QUANTITY"`` whose ratio ``tail-ratio`` lowers;
        QUANTITY one of `TAIL_QUANTITIES`, estimated in that scenario.
      w_rms: weight of the same ratio of each trial's RMS of the target over
        the last ``rms_window`` seconds of the horizon.
      w_hold: weight of the hold penalties of ``tail-ratio``: each mean and
        each other tail term against the start gains' (`Limits`).
      hold_slack: how far each held tail term may rise before its penalty
        acts (a tail term of a few hundred trials is noisy); means have none.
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
    objective: str = "error"
    blocks: tuple[int, ...] = ()
    tail_target: str = "rotational:theta_k"
    w_rms: float = 0.5
    rms_window: float = 10.0
    w_hold: float = 10.0
    hold_slack: float = 0.05


PENALTIES = ("batch", "scenario")
OBJECTIVES = ("error", "tail-ratio")
# The final errors that `tail_ratio_loss` reads, in the column order of
# `Limits.mean` / `Limits.tail`; column `RMS_COLUMN` is the target's RMS.
TAIL_QUANTITIES = ("theta_t", "theta_k", "pc_error")
RMS_COLUMN = len(TAIL_QUANTITIES)
_OFF = np.float32(np.inf)  # a reference that no penalty reaches
_TINY = 1e-30  # floor under the logarithms of `tail_ratio`


class Limits(NamedTuple):
    """Penalty thresholds, traced so that changing them does not recompile."""

    force: Array  # shape=() or (scenarios,) with per-scenario penalties, N
    qdot: Array  # shape as force, rad/s or m/s (the plant's joint units)
    # `tail_ratio_loss`'s references, shape=(scenarios, RMS_COLUMN + 1) (or
    # one scenario's row): each final error's mean and tail term at the
    # start gains; inf where a scenario does not estimate the quantity.
    mean: Array = _OFF
    tail: Array = _OFF


def time_weights(times: Array, power: float) -> Array:
    """w(t) = (t / T)^power, normalised to sum to 1 over the samples (T: horizon end)."""
    T = times[-1] + (times[1] - times[0] if times.shape[0] > 1 else 1.0)
    w = (times / T) ** power if power else jnp.ones_like(times)
    return w / jnp.sum(w)


# A tuning problem's scenario: one `Scenario`, or several run as one mixed
# batch (`jaxident tune --scenario all`): the batch is split into equal,
# consecutive blocks, one per scenario, in this order.
Scenarios = Scenario | tuple[Scenario, ...]


def block_counts(n: int, n_blocks: int, weights: tuple[int, ...] = ()) -> tuple[int, ...]:
    """Sizes of the consecutive scenario blocks of a batch of ``n`` trials: in the
    ratio ``weights`` (`LossConfig.blocks`), equal when it is empty.

    Raises:
      ValueError: if ``n`` does not split so, naming the multiple to use.
    """
    if not weights:
        if n % n_blocks:
            raise ValueError(
                f"a batch of {n} trials does not split into {n_blocks} equal scenario blocks: "
                f"use a multiple of {n_blocks}"
            )
        return (n // n_blocks,) * n_blocks
    if len(weights) != n_blocks or min(weights) < 1:
        raise ValueError(
            f"block weights {list(weights)}: give {n_blocks} positive integers, one per scenario"
        )
    total = sum(weights)
    if n % total:
        raise ValueError(
            f"a batch of {n} trials does not split into blocks in the ratio "
            f"{':'.join(map(str, weights))}: use a multiple of {total}"
        )
    return tuple(n // total * w for w in weights)


def mixed_data(
    scenarios: tuple[Scenario, ...], n: int, weights: tuple[int, ...] = ()
) -> ScenarioData:
    """Per-trial scenario data of a mixed batch of ``n`` trials (`block_counts`)."""
    return ScenarioData.stack(scenarios, list(block_counts(n, len(scenarios), weights)))


def split_blocks(x: Array, counts: tuple[int, ...]) -> list[Array]:
    """``x`` cut along its leading (trial) axis into consecutive blocks of ``counts``."""
    starts = np.cumsum((0,) + tuple(counts))
    return [x[a:b] for a, b in zip(starts[:-1], starts[1:], strict=True)]


def trial_errors(trace: Trace, scenario: Scenarios, cfg: LossConfig) -> Array:
    """Per-trial time-weighted error, shape = leading axes of ``trace`` without time.

    Each trial counts θ_t and θ_k of the DOF its scenario estimates.
    """
    w = time_weights(trace.time.reshape(-1, trace.time.shape[-1])[0], cfg.time_power)
    e = cfg.w_pc * trace.pc_error
    if isinstance(scenario, tuple):  # per-trial flags, trials on the leading axis
        data = mixed_data(scenario, trace.pc_error.shape[0], cfg.blocks)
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


def _block_means(x: Array, counts: tuple[int, ...]) -> Array:
    """Each block's mean over its trials, shape (blocks,) + x.shape[1:]."""
    if len(set(counts)) == 1:
        return jnp.mean(x.reshape((len(counts), -1) + x.shape[1:]), 1)
    return jnp.stack([jnp.mean(b, 0) for b in split_blocks(x, counts)])


def _peak_penalties(
    trace: Trace, counts: tuple[int, ...], cfg: LossConfig, limits: Limits
) -> tuple[Array, Array, Array]:
    """The peak-force and peak-speed penalty (`LossConfig`) and the mean peaks it reads:
    one per block with ``penalties="scenario"`` and several blocks, else of the batch."""
    f_pk, qd_pk = peaks(trace)
    if cfg.penalties == "scenario" and len(counts) > 1:
        f_mean, qd_mean = _block_means(f_pk, counts), _block_means(qd_pk, counts)
    else:
        f_mean, qd_mean = jnp.mean(f_pk), jnp.mean(qd_pk)
    hinge = lambda x, lim: jnp.sum(jax.nn.relu(x / lim - 1.0) ** 2)
    pen_f = cfg.w_force * hinge(f_mean, limits.force) if cfg.w_force else 0.0
    pen_q = cfg.w_qdot * hinge(qd_mean, limits.qdot) if cfg.w_qdot else 0.0
    return pen_f + pen_q, f_mean, qd_mean


def _scenarios_and_counts(trace: Trace, scenario: Scenarios, cfg: LossConfig):
    scs = scenario if isinstance(scenario, tuple) else (scenario,)
    return scs, block_counts(trace.pc_error.shape[0], len(scs), cfg.blocks if len(scs) > 1 else ())


def batch_loss(
    trace: Trace, scenario: Scenarios, cfg: LossConfig, limits: Limits
) -> tuple[Array, dict[str, Array]]:
    """The tuning loss of a batch of traces (leading axis: trials) and its parts.

    A mixed batch's error is the sum over its scenarios of their mean errors
    (with equal blocks: the number of scenarios × the batch mean). With
    ``cfg.w_cvar`` the loss adds w_cvar × the sum over the blocks of their
    CVaR (`cvar`), reported as ``aux["tail"]`` (unweighted). With
    ``cfg.objective == "tail-ratio"``: `tail_ratio_loss`.
    """
    if cfg.objective == "tail-ratio":
        return tail_ratio_loss(trace, scenario, cfg, limits)
    scs, counts = _scenarios_and_counts(trace, scenario, cfg)
    e = trial_errors(trace, scenario, cfg)
    if len(set(counts)) == 1:
        err = len(scs) * jnp.mean(e)
    else:
        err = sum(jnp.mean(b) for b in split_blocks(e, counts))
    penalty, f_mean, qd_mean = _peak_penalties(trace, counts, cfg, limits)
    loss = err + penalty
    aux = dict(error=err, force_peak=f_mean, qdot_peak=qd_mean, penalty=penalty)
    if cfg.w_cvar:
        aux["tail"] = sum(cvar(b, cfg.cvar) for b in split_blocks(e, counts))
        loss = loss + cfg.w_cvar * aux["tail"]
    return loss, aux


def parse_tail_target(target: str) -> tuple[str, str]:
    """``"SCENARIO:QUANTITY"`` as (scenario name, quantity in `TAIL_QUANTITIES`).

    Raises:
      ValueError: for another form or quantity, naming the valid ones.
    """
    name, sep, quantity = target.partition(":")
    if not sep or not name or quantity not in TAIL_QUANTITIES:
        raise ValueError(
            f"tail target {target!r}: give SCENARIO:QUANTITY with QUANTITY one of "
            f"{', '.join(TAIL_QUANTITIES)} (e.g. rotational:theta_k)"
        )
    return name, quantity


def tail_columns(scenario: Scenario) -> tuple[int, ...]:
    """The columns of `TAIL_QUANTITIES` that ``scenario`` estimates (‖p_c − p̂_c‖ always)."""
    est = {"theta_t": scenario.translate, "theta_k": scenario.rotate, "pc_error": True}
    return tuple(i for i, q in enumerate(TAIL_QUANTITIES) if est[q])


def tail_ratio(x: Array, fraction: float) -> Array:
    """log CVaR − log mean of the last axis of ``x`` (positive errors): how far the
    worst ``fraction`` of the trials lies above the mean, scale-free."""
    log = lambda v: jnp.log(jnp.maximum(v, _TINY))
    return log(cvar(x, fraction)) - log(jnp.mean(x, axis=-1))


def window_rms(x: Array, times: Array, window: float) -> Array:
    """Each trial's RMS of ``x`` (trials, time) over the samples later than the last
    one less ``window`` seconds."""
    w = (times > times[-1] - window).astype(x.dtype)
    return jnp.sqrt(jnp.maximum(jnp.sum(w * x**2, -1) / jnp.sum(w), _TINY))


def tail_parts(trace: Trace, scenario: Scenarios, cfg: LossConfig) -> tuple[Array, Array]:
    """Per block and column (`TAIL_QUANTITIES`, then the target's RMS over the last
    ``cfg.rms_window`` s): the mean of the final values and their `tail_ratio`,
    each shape (blocks, `RMS_COLUMN` + 1); 0 where the block has no such value."""
    scs, counts = _scenarios_and_counts(trace, scenario, cfg)
    name, quantity = parse_tail_target(cfg.tail_target)
    times = trace.time.reshape(-1, trace.time.shape[-1])[0]
    zero = jnp.zeros((), trace.pc_error.dtype)
    blocks = {q: split_blocks(getattr(trace, q), counts) for q in TAIL_QUANTITIES}
    means, tails = [], []
    for b, sc in enumerate(scs):
        cols = tail_columns(sc)
        row_m, row_t = [zero] * (RMS_COLUMN + 1), [zero] * (RMS_COLUMN + 1)
        for i, q in enumerate(TAIL_QUANTITIES):
            if i in cols:
                x = blocks[q][b][:, -1]
                row_m[i], row_t[i] = jnp.mean(x), tail_ratio(x, cfg.cvar)
        if sc.name == name:
            r = window_rms(blocks[quantity][b], times, cfg.rms_window)
            row_m[RMS_COLUMN], row_t[RMS_COLUMN] = jnp.mean(r), tail_ratio(r, cfg.cvar)
        means.append(jnp.stack(row_m))
        tails.append(jnp.stack(row_t))
    return jnp.stack(means), jnp.stack(tails)


def tail_mask(scenario: Scenarios, cfg: LossConfig) -> tuple[np.ndarray, np.ndarray]:
    """Static masks over `tail_parts`' entries: (held means, held tail terms). Every
    entry a block has is a held mean; every one but the target's two is a held tail."""
    scs = scenario if isinstance(scenario, tuple) else (scenario,)
    name, quantity = parse_tail_target(cfg.tail_target)
    has = np.zeros((len(scs), RMS_COLUMN + 1), bool)
    for b, sc in enumerate(scs):
        has[b, list(tail_columns(sc))] = True
        has[b, RMS_COLUMN] = sc.name == name
    held_tail = has.copy()
    for b, sc in enumerate(scs):
        if sc.name == name:
            held_tail[b, TAIL_QUANTITIES.index(quantity)] = held_tail[b, RMS_COLUMN] = False
    return has, held_tail


def tail_ratio_loss(
    trace: Trace, scenario: Scenarios, cfg: LossConfig, limits: Limits
) -> tuple[Array, dict[str, Array]]:
    """The ``tail-ratio`` objective (docs/TUNING.md): for the block and quantity of
    ``cfg.tail_target``, `tail_ratio` of the final values plus ``w_rms`` × that of
    the trials' RMS over the last ``rms_window`` s; plus ``w_hold`` × the squared
    hinges relu(mean / its reference − 1)² of every mean (`tail_parts`) and
    relu(tail − its reference − ``hold_slack``)² of every other tail term, the
    references `Limits.mean` / `Limits.tail`; plus the peak penalties of
    `batch_loss`. A block without the target scenario has only the holds.
    ``aux``: ``error`` the target's term, ``tail`` its final `tail_ratio`,
    ``penalty``, ``force_peak``, ``qdot_peak``, ``means`` and ``tails``."""
    scs, counts = _scenarios_and_counts(trace, scenario, cfg)
    name, quantity = parse_tail_target(cfg.tail_target)
    means, tails = tail_parts(trace, scenario, cfg)
    shape = means.shape
    ref_m, ref_t = jnp.broadcast_to(limits.mean, shape), jnp.broadcast_to(limits.tail, shape)
    has, held_tail = tail_mask(scenario, cfg)
    hinge = jax.nn.relu
    hold = jnp.sum(jnp.where(has, hinge(means / jnp.where(has, ref_m, 1.0) - 1.0) ** 2, 0.0))
    over = tails - jnp.where(held_tail, ref_t, 0.0) - cfg.hold_slack
    hold = hold + jnp.sum(jnp.where(held_tail, hinge(over) ** 2, 0.0))
    err, tail = jnp.zeros((), means.dtype), jnp.zeros((), means.dtype)
    for b, sc in enumerate(scs):
        if sc.name == name:
            tail = tails[b, TAIL_QUANTITIES.index(quantity)]
            err = tail + cfg.w_rms * tails[b, RMS_COLUMN]
    penalty, f_mean, qd_mean = _peak_penalties(trace, counts, cfg, limits)
    penalty = penalty + cfg.w_hold * hold
    aux = dict(
        error=err,
        tail=tail,
        force_peak=f_mean,
        qdot_peak=qd_mean,
        penalty=penalty,
        means=means,
        tails=tails,
    )
    return err + penalty, aux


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
        return jax.vmap(fn)(trials, mixed_data(scenario, n, problem.loss.blocks))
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
