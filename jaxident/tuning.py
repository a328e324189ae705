"""Gradient-based gain tuning: loss, parameterisation, gradient and the optax loop.

The loss is a time-weighted mean of the identification errors over a batch of
randomized trials (docs/TUNING.md gives the definition, the defaults and why);
the gains are mapped to unconstrained coordinates so the optimiser cannot leave
their valid sets; the gradient flows through the whole closed loop (plant,
Kalman filter, adaptive laws, ECTS), one `jax.checkpoint`-ed recording period
at a time, optionally truncated every K periods.

Command line: ``jaxident tune`` (`add_parser`, `main`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import pickle
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxident.argtypes import positive_float, positive_int
from jaxident.report import report_index
from jaxident.rollout import CHECKPOINTS, Horizon, rollout
from jaxident.scenarios import Scenario, get_scenario
from jaxident.trials import sample_trials
from jaxident.types import Gains, Trace, TrialParams, paper_gains

Array = jax.Array

# ----------------------------------------------------------------------------
# Parameterisation
# ----------------------------------------------------------------------------

POSITIVE = ("gamma_t", "gamma_k", "alpha_f", "beta_f", "alpha_tau", "beta_tau")
COVARIANCES = ("Q", "R")
TUNABLE = POSITIVE + COVARIANCES + ("alpha",)
# α is left out by default: on the analytic plant its gradient is zero (a
# change of α adds a common rigid motion of both arms, which nothing measured
# in {h_e2} sees; docs/TUNING.md). Gains a scenario does not use (γ_k, α_τ,
# β_τ when only translating) get a zero gradient and Adam leaves them alone.
DEFAULT_FREE = POSITIVE + COVARIANCES

_LOWER = np.tril_indices(3, -1)


def parse_free(text: str | Sequence[str] | None) -> tuple[str, ...]:
    """The free parameters from ``"gamma_t,Q"`` (or a sequence); None: the default set.

    Raises:
      ValueError: for an unknown or repeated name; the message lists the valid names.
    """
    if text is None:
        return DEFAULT_FREE
    names = [n.strip() for n in text.split(",")] if isinstance(text, str) else list(text)
    names = [n for n in names if n]
    if not names:
        raise ValueError(f"no free parameters given; valid names: {', '.join(TUNABLE)}")
    unknown = [n for n in names if n not in TUNABLE]
    if unknown:
        raise ValueError(
            f"unknown free parameter(s) {', '.join(unknown)}; valid names: {', '.join(TUNABLE)}"
        )
    if len(set(names)) != len(names):
        raise ValueError(f"free parameters repeated in {names}")
    return tuple(n for n in TUNABLE if n in names)  # canonical order


def spd_to_unconstrained(S: Array) -> Array:
    """6 free numbers of an SPD 3×3 matrix: log of the Cholesky diagonal, then the
    strictly lower part of L / diag(L) (row-scaled, so it is dimensionless)."""
    L = jnp.linalg.cholesky(S)
    d = jnp.diagonal(L)
    M = L / d[:, None]
    return jnp.concatenate([jnp.log(d), M[_LOWER]])


def unconstrained_to_spd(u: Array) -> Array:
    """Inverse of `spd_to_unconstrained`: S = L Lᵀ, L = diag(e^l)(I + M), M strictly lower."""
    d = jnp.exp(u[:3])
    M = jnp.zeros((3, 3), u.dtype).at[_LOWER].set(u[3:])
    L = d[:, None] * (jnp.eye(3, dtype=u.dtype) + M)
    return L @ L.T


def to_unconstrained(gains: Gains, free: Sequence[str]) -> dict[str, Array]:
    """The free gains in unconstrained coordinates: log, Cholesky (see above), logit."""
    u = {}
    for name in free:
        x = getattr(gains, name)
        if name in POSITIVE:
            u[name] = jnp.log(x)
        elif name in COVARIANCES:
            u[name] = spd_to_unconstrained(x)
        else:  # alpha ∈ [0, 1]; the endpoints map to ±inf
            u[name] = jnp.log(x) - jnp.log1p(-x)
    return u


def from_unconstrained(u: dict[str, Array], fixed: Gains) -> Gains:
    """Gains with the entries of ``u`` mapped back to their valid sets, the rest from ``fixed``."""
    new = {}
    for name, v in u.items():
        if name in POSITIVE:
            new[name] = jnp.exp(v)
        elif name in COVARIANCES:
            new[name] = unconstrained_to_spd(v)
        elif name == "alpha":
            new[name] = jax.nn.sigmoid(v)
        else:
            raise ValueError(f"unknown parameter {name!r}; valid names: {', '.join(TUNABLE)}")
    return fixed._replace(**new)


# ----------------------------------------------------------------------------
# Loss
# ----------------------------------------------------------------------------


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


class Limits(NamedTuple):
    """Penalty thresholds, traced so that changing them does not recompile."""

    force: Array  # shape=(), N
    qdot: Array  # shape=(), rad/s or m/s (the plant's joint units)


def time_weights(times: Array, power: float) -> Array:
    """w(t) = (t / T)^power, normalised to sum to 1 over the samples (T: horizon end)."""
    T = times[-1] + (times[1] - times[0] if times.shape[0] > 1 else 1.0)
    w = (times / T) ** power if power else jnp.ones_like(times)
    return w / jnp.sum(w)


def trial_errors(trace: Trace, scenario: Scenario, cfg: LossConfig) -> Array:
    """Per-trial time-weighted error, shape = leading axes of ``trace`` without time."""
    w = time_weights(trace.time.reshape(-1, trace.time.shape[-1])[0], cfg.time_power)
    e = cfg.w_pc * trace.pc_error
    if scenario.translate:
        e = e + cfg.w_theta * trace.theta_t
    if scenario.rotate:
        e = e + cfg.w_theta * trace.theta_k
    return jnp.sum(e * w, axis=-1)


def peaks(trace: Trace) -> tuple[Array, Array]:
    """Per-trial max over time of ‖f‖ and of ‖q̇‖_∞."""
    return jnp.max(trace.force_peak, -1), jnp.max(trace.qdot_peak, -1)


def batch_loss(
    trace: Trace, scenario: Scenario, cfg: LossConfig, limits: Limits
) -> tuple[Array, dict[str, Array]]:
    """The tuning loss of a batch of traces (leading axis: trials) and its parts."""
    err = jnp.mean(trial_errors(trace, scenario, cfg))
    f_pk, qd_pk = peaks(trace)
    f_mean, qd_mean = jnp.mean(f_pk), jnp.mean(qd_pk)
    pen_f = cfg.w_force * jax.nn.relu(f_mean / limits.force - 1.0) ** 2 if cfg.w_force else 0.0
    pen_q = cfg.w_qdot * jax.nn.relu(qd_mean / limits.qdot - 1.0) ** 2 if cfg.w_qdot else 0.0
    loss = err + pen_f + pen_q
    aux = dict(error=err, force_peak=f_mean, qdot_peak=qd_mean, penalty=pen_f + pen_q)
    return loss, aux


@dataclasses.dataclass(frozen=True)
class Problem:
    """Everything static about a tuning problem (hashable: one compile per problem)."""

    plant: Any
    scenario: Scenario
    horizon: Horizon
    free: tuple[str, ...]
    loss: LossConfig = LossConfig()
    truncate_every: int | None = None
    checkpoint: str = "period"


def traces(problem: Problem, gains: Gains, trials: TrialParams) -> Trace:
    """Batched rollout (leading trial axis), with the problem's truncation."""
    fn = lambda tr: rollout(
        problem.plant,
        gains,
        tr,
        problem.scenario,
        problem.horizon,
        checkpoint=problem.checkpoint,
        truncate_every=problem.truncate_every,
    )
    return jax.vmap(fn)(trials)


def loss_fn(
    u: dict[str, Array], fixed: Gains, trials: TrialParams, limits: Limits, problem: Problem
) -> tuple[Array, dict[str, Array]]:
    """Loss of the gains ``from_unconstrained(u, fixed)`` on a batch of trials."""
    gains = from_unconstrained(u, fixed)
    return batch_loss(traces(problem, gains, trials), problem.scenario, problem.loss, limits)


def trial_loss(u: dict[str, Array], fixed: Gains, trial: TrialParams, problem: Problem) -> Array:
    """Loss of one (unbatched) trial without the batch-level penalties."""
    gains = from_unconstrained(u, fixed)
    tr = rollout(
        problem.plant,
        gains,
        trial,
        problem.scenario,
        problem.horizon,
        checkpoint=problem.checkpoint,
        truncate_every=problem.truncate_every,
    )
    return trial_errors(tr, problem.scenario, problem.loss)


def value_and_grad(problem: Problem) -> Callable:
    """``f(u, fixed, trials, limits) -> ((loss, aux), grad_u)`` (not jitted)."""
    return jax.value_and_grad(
        lambda u, fixed, trials, limits: loss_fn(u, fixed, trials, limits, problem),
        has_aux=True,
    )


# ----------------------------------------------------------------------------
# Optimiser
# ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """What a tuning run is; a resumed run must match it (except ``steps``)."""

    plant: str = "analytic"
    scenario: str = "simultaneous"
    steps: int = 100
    batch: int = 8
    free: tuple[str, ...] = DEFAULT_FREE
    seed: int = 0
    horizon: float = 30.0
    record_hz: float = 10.0
    control_hz: float | None = None
    sensors: int = 1
    initial_error: float = 0.15
    lr: float = 0.05
    clip: float = 1.0
    val_every: int = 5
    val_trials: int = 16
    patience: int = 8
    truncate_every: int | None = None
    checkpoint: str = "period"  # rollout's checkpoint ("step": faster on a GPU at large batches)
    loss: LossConfig = LossConfig()
    start_gains: dict | None = None  # gains_json of where to start; None: the paper's

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["free"] = list(self.free)
        return d

    @staticmethod
    def from_json(d: dict) -> TuneConfig:
        d = dict(d)
        d["free"] = tuple(d["free"])
        d["loss"] = LossConfig(**d["loss"])
        return TuneConfig(**d)


# Seeds of the trial sets: training minibatches use ``seed`` (trials
# step·B … step·B + B − 1); validation and the final held-out test use seeds
# that training never draws from.
VAL_SEED_OFFSET = 1_000_003
TEST_SEED_OFFSET = 2_000_006


def optimizer(cfg: TuneConfig) -> optax.GradientTransformation:
    """Adam on the unconstrained parameters, global-norm clipping, non-finite steps skipped."""
    inner = optax.chain(optax.clip_by_global_norm(cfg.clip), optax.adam(cfg.lr))
    # The counter never gives up: a non-finite step is always skipped.
    return optax.apply_if_finite(inner, max_consecutive_errors=2**30)


def nonfinite_count(opt_state) -> int:
    """Total non-finite steps skipped so far."""
    return int(opt_state.total_notfinite)


def make_train_step(problem: Problem, opt: optax.GradientTransformation) -> Callable:
    """``step(u, opt_state, fixed, trials, limits) -> (u, opt_state, loss, aux)`` (jitted).

    A non-finite loss makes the whole gradient non-finite, so that
    `optax.apply_if_finite` skips the update (and counts it) instead of
    letting NaN into the parameters.
    """
    vg = value_and_grad(problem)

    @jax.jit
    def step(u, opt_state, fixed, trials, limits):
        (loss, aux), g = vg(u, fixed, trials, limits)
        bad = ~jnp.isfinite(loss)
        g = jax.tree_util.tree_map(lambda x: jnp.where(bad, jnp.nan, x), g)
        updates, opt_state = opt.update(g, opt_state, u)
        return optax.apply_updates(u, updates), opt_state, loss, aux

    return step


def make_eval(problem: Problem) -> Callable:
    """``f(u, fixed, trials, limits) -> (loss, aux)`` (jitted, forward only)."""
    return jax.jit(lambda u, fixed, trials, limits: loss_fn(u, fixed, trials, limits, problem))


def _trials(cfg: TuneConfig, ranges, seed: int, n: int, start: int = 0) -> TrialParams:
    sc = get_scenario(cfg.scenario)
    return sample_trials(
        seed,
        n,
        ranges,
        cfg.initial_error,
        estimate_t=sc.translate,
        estimate_k=sc.rotate,
        start=start,
    )


def _to_numpy(tree):
    return jax.tree_util.tree_map(np.asarray, jax.device_get(tree))


def _to_jax(tree):
    return jax.tree_util.tree_map(jnp.asarray, tree)


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


_COMPILED: dict = {}

CONFIG_FILE = "config.json"
CHECKPOINT_FILE = "checkpoint.pkl"


def check_resume_config(saved: dict, cfg: TuneConfig) -> None:
    """Refuse to resume a run made with other settings.

    ``steps`` may change, and so may ``checkpoint`` (it changes how the
    gradient is computed, not its value).

    Raises:
      ValueError: naming each setting that differs, with both values.
    """
    now = json.loads(json.dumps(cfg.to_json()))
    diffs = []
    for key in sorted(set(saved) | set(now)):
        if key in ("steps", "checkpoint"):
            continue
        a, b = saved.get(key), now.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += [
                f"loss.{k}: saved {a.get(k)!r}, now {b.get(k)!r}"
                for k in sorted(set(a) | set(b))
                if a.get(k) != b.get(k)
            ]
        elif a != b:
            diffs.append(f"{key}: saved {a!r}, now {b!r}")
    if diffs:
        raise ValueError(
            "cannot resume: the run in the output directory was made with different "
            "settings (" + "; ".join(diffs) + "); use another --out or the same settings"
        )


@dataclasses.dataclass
class TuneResult:
    """What `tune` returns (also kept in the checkpoint)."""

    u: dict  # final unconstrained parameters
    best_u: dict  # parameters of the best validation loss
    fixed: Gains
    history: list  # one dict per step
    nonfinite_skipped: int
    limits: Limits
    stopped_early: bool


def tune(
    cfg: TuneConfig,
    plant: Any,
    ranges: Any,
    out: Path | None = None,
    resume: bool = False,
    start_gains: Gains | None = None,
    log: Callable[[str], None] | None = print,
    stop_after: int | None = None,
) -> TuneResult:
    """Run the optimiser loop; checkpoint after every step when ``out`` is given.

    Args:
      cfg: the run's configuration.
      plant, ranges: from `jaxident.cli.make_plant`.
      out: output directory (config.json and checkpoint.pkl go there).
      resume: continue from ``out``'s checkpoint (its config must match ``cfg``).
      start_gains: where to start (default: ``cfg.start_gains``, else the paper's gains).
      log: called with one progress line per step (None: silent).
      stop_after: stop after this step index (for tests of interruption).
    """
    scenario = get_scenario(cfg.scenario)
    horizon = Horizon(seconds=cfg.horizon, record_hz=cfg.record_hz)
    problem = Problem(
        plant, scenario, horizon, cfg.free, cfg.loss, cfg.truncate_every, cfg.checkpoint
    )
    if start_gains is None:
        start_gains = gains_from_json(cfg.start_gains) if cfg.start_gains else paper_gains()
    fixed = start_gains
    opt = optimizer(cfg)
    key = (problem, cfg.lr, cfg.clip)
    if key not in _COMPILED:  # one trace per problem in a process
        _COMPILED[key] = (make_train_step(problem, opt), make_eval(problem))
    step_fn, eval_fn = _COMPILED[key]
    val = _trials(cfg, ranges, cfg.seed + VAL_SEED_OFFSET, cfg.val_trials)

    state = None
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        cfg_path, ck_path = out / CONFIG_FILE, out / CHECKPOINT_FILE
        if resume and ck_path.exists():
            check_resume_config(json.loads(cfg_path.read_text()), cfg)
            with open(ck_path, "rb") as fh:
                state = pickle.load(fh)
        elif not resume and ck_path.exists():
            raise ValueError(f"{out} already holds a tuning run; pass --resume or another --out")
        cfg_path.write_text(json.dumps(cfg.to_json(), indent=2))

    if state is None:
        u0 = to_unconstrained(fixed, cfg.free)
        # Penalty thresholds from the paper's gains on the validation trials
        # (the allowance is relative to the paper, wherever the run starts).
        big = jnp.asarray(jnp.inf, fixed.alpha.dtype)
        paper = paper_gains()
        _, aux0 = eval_fn(to_unconstrained(paper, cfg.free), paper, val, Limits(big, big))
        L = cfg.loss
        limits = Limits(
            jnp.asarray(L.force_limit or L.force_ratio * float(aux0["force_peak"]), big.dtype),
            jnp.asarray(L.qdot_limit or L.qdot_ratio * float(aux0["qdot_peak"]), big.dtype),
        )
        val0, _ = eval_fn(u0, fixed, val, limits)
        state = dict(
            step=0,
            u=_to_numpy(u0),
            opt_state=_to_numpy(opt.init(u0)),
            fixed=_to_numpy(fixed),
            limits=_to_numpy(limits),
            best_u=_to_numpy(u0),
            best_val=float(val0),
            bad_vals=0,
            history=[dict(step=-1, loss=None, val=float(val0))],
            stopped_early=False,
        )
        if log:
            log(f"step    0/{cfg.steps}  val {float(val0):.5f} (starting gains)")

    u = _to_jax(state["u"])
    opt_state = _to_jax(state["opt_state"])
    fixed = Gains(*_to_jax(tuple(state["fixed"])))
    limits = Limits(*_to_jax(tuple(state["limits"])))

    while state["step"] < cfg.steps and not state["stopped_early"]:
        k = state["step"]
        t0 = time.perf_counter()
        trials = _trials(cfg, ranges, cfg.seed, cfg.batch, start=k * cfg.batch)
        u, opt_state, loss, aux = step_fn(u, opt_state, fixed, trials, limits)
        loss = float(loss)
        rec = dict(
            step=k,
            loss=loss if math.isfinite(loss) else None,
            **{n: float(v) for n, v in aux.items()},
        )
        msg = f"step {k + 1:4d}/{cfg.steps}  loss {loss:.5f}"
        if (k + 1) % cfg.val_every == 0 or k + 1 == cfg.steps:
            v, _ = eval_fn(u, fixed, val, limits)
            v = float(v)
            rec["val"] = v
            if math.isfinite(v) and v < state["best_val"]:
                state["best_val"], state["best_u"], state["bad_vals"] = v, _to_numpy(u), 0
            else:
                state["bad_vals"] += 1
                if state["bad_vals"] >= cfg.patience:
                    state["stopped_early"] = True
            msg += f"  val {v:.5f} (best {state['best_val']:.5f})"
        skipped = nonfinite_count(opt_state)
        if skipped:
            msg += f"  non-finite skipped {skipped}"
        msg += f"  {time.perf_counter() - t0:.1f} s"
        rec["nonfinite_skipped"] = skipped
        state["history"].append(
            {k2: (v2 if v2 is None or math.isfinite(v2) else None) for k2, v2 in rec.items()}
        )
        state["step"] = k + 1
        state["u"], state["opt_state"] = _to_numpy(u), _to_numpy(opt_state)
        if out is not None:
            _atomic_write(out / CHECKPOINT_FILE, pickle.dumps(state))
        if log:
            log(msg + ("  early stop" if state["stopped_early"] else ""))
        if stop_after is not None and state["step"] >= stop_after:
            break

    return TuneResult(
        u=state["u"],
        best_u=state["best_u"],
        fixed=fixed,
        history=state["history"],
        nonfinite_skipped=nonfinite_count(opt_state),
        limits=limits,
        stopped_early=state["stopped_early"],
    )


# ----------------------------------------------------------------------------
# Evaluation and report
# ----------------------------------------------------------------------------


def gains_json(g: Gains, names: Sequence[str] = TUNABLE) -> dict:
    """JSON-ready values (lists for Q and R) of the named gains."""
    return {n: np.asarray(getattr(g, n), np.float64).tolist() for n in names}


def gains_from_json(values: dict) -> Gains:
    """The paper's gains with the entries of ``values`` (as written by `gains_json`)."""
    g = paper_gains()
    unknown = sorted(set(values) - set(g._fields))
    if unknown:
        raise ValueError(f"unknown gains {unknown}; valid: {', '.join(g._fields)}")
    return g._replace(**{k: jnp.asarray(v, getattr(g, k).dtype) for k, v in values.items()})


def _at(trace: Trace, field: str, at_s: float) -> float:
    i = report_index(trace, at_s)
    return float(np.mean(np.asarray(getattr(trace, field))[:, i]))


def evaluate(
    plant: Any, gains: Gains, trials: TrialParams, scenario: Scenario, horizon: Horizon
) -> Trace:
    """Forward rollouts of a batch on the host (NumPy leaves)."""
    tr = jax.jit(lambda g, t: traces(Problem(plant, scenario, horizon, ()), g, t))(gains, trials)
    return _to_numpy(tr)


def theta_summary(trace: Trace, scenario: Scenario) -> dict:
    """Mean θ (estimated DOF) and ‖p_c − p̂_c‖ at 10 s and 25 s (last sample if shorter)."""
    fields = ["theta_t"] * scenario.translate + ["theta_k"] * scenario.rotate + ["pc_error"]
    return {f"at_{s}s": {f: _at(trace, f, s) for f in fields} for s in (10, 25)}


def plot_loss_curve(path: Path, history: list) -> None:
    """Training loss per step and validation loss at the validation steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = [(h["step"] + 1, h["loss"]) for h in history if h.get("loss") is not None]
    va = [(h["step"] + 1, h["val"]) for h in history if h.get("val") is not None]
    fig, ax = plt.subplots(figsize=(6, 3.2))
    if tr:
        ax.plot(*zip(*tr, strict=True), color="0.6", lw=1, label="training minibatch")
    if va:
        ax.plot(*zip(*va, strict=True), "k-o", ms=3, label="validation")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_before_after(path: Path, scenario: Scenario, before: Trace, after: Trace) -> None:
    """Fig. 4–6 style, paper gains (left) and tuned gains (right): trials gray, mean black."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("theta_t", r"$\theta_t$ [rad]")] * scenario.translate
    panels += [("theta_k", r"$\theta_k$ [rad]")] * scenario.rotate
    panels += [("pc_error", r"$\|p_c - \hat p_c\|$ [m]"), ("force_peak", r"peak $\|f\|$ [N]")]
    fig, axes = plt.subplots(
        len(panels), 2, figsize=(10, 2.2 * len(panels)), sharex=True, sharey="row", squeeze=False
    )
    for col, (tr, title) in enumerate(((before, "paper gains"), (after, "tuned gains"))):
        t = np.asarray(tr.time)[0]
        for row, (field, label) in enumerate(panels):
            ax = axes[row, col]
            y = np.asarray(getattr(tr, field))
            ax.plot(t, y.T, color="0.7", lw=0.6)
            ax.plot(t, y.mean(0), color="k", lw=1.5)
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(label)
        axes[0, col].set_title(f"{scenario.name}, {title}: {y.shape[0]} held-out trials")
        axes[-1, col].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(
    out: Path, cfg: TuneConfig, plant: Any, ranges: Any, res: TuneResult, log=print
) -> dict:
    """Evaluate paper and tuned gains on training and held-out trials; write tuned.json
    and the two figures. The tuned gains are those of the best validation loss."""
    out = Path(out)
    scenario = get_scenario(cfg.scenario)
    fixed = res.fixed
    paper = paper_gains()
    tuned = from_unconstrained(_to_jax(res.best_u), fixed)
    compared = [("paper", paper), ("tuned", tuned)]
    if cfg.start_gains:
        compared.insert(1, ("start", gains_from_json(cfg.start_gains)))
    # Report at ≥ 30 s so the 25 s figure exists; the loss uses the first
    # `cfg.horizon` seconds of the same (causal) rollout.
    long = Horizon(seconds=max(cfg.horizon, 30.0), record_hz=cfg.record_hz)
    n_loss = round(cfg.horizon * cfg.record_hz)
    limits = res.limits
    train = _trials(cfg, ranges, cfg.seed, cfg.val_trials)
    test = _trials(cfg, ranges, cfg.seed + TEST_SEED_OFFSET, cfg.val_trials)

    def loss_of(tr: Trace) -> float:
        short = jax.tree_util.tree_map(lambda x: jnp.asarray(x[:, :n_loss]), tr)
        return float(batch_loss(short, scenario, cfg.loss, limits)[0])

    result = {name: gains_json(g) for name, g in compared}
    tr_loss, ho_loss, ho_theta, ho_force = {}, {}, {}, {}
    test_traces = {}
    for name, g in compared:
        tr_loss[name] = loss_of(evaluate(plant, g, train, scenario, long))
        tt = evaluate(plant, g, test, scenario, long)
        test_traces[name] = tt
        ho_loss[name] = loss_of(tt)
        ho_theta[name] = theta_summary(tt, scenario)
        ho_force[name] = float(np.mean(np.max(tt.force_peak, -1)))
    ho_force["ratio"] = ho_force["tuned"] / ho_force["paper"]
    result.update(
        train_loss=tr_loss,
        heldout_loss=ho_loss,
        heldout_theta=ho_theta,
        heldout_force_peak=ho_force,
        config=cfg.to_json(),
        limits={"force": float(limits.force), "qdot": float(limits.qdot)},
        steps_done=len([h for h in res.history if h["step"] >= 0]),
        stopped_early=res.stopped_early,
        nonfinite_skipped=res.nonfinite_skipped,
    )
    (out / "tuned.json").write_text(json.dumps(result, indent=2, allow_nan=False))
    plot_loss_curve(out / "loss_curve.png", res.history)
    plot_before_after(
        out / f"{scenario.name}_before_after.png",
        scenario,
        test_traces["paper"],
        test_traces["tuned"],
    )
    if log:
        for s in ("at_10s", "at_25s"):
            p, t = ho_theta["paper"][s], ho_theta["tuned"][s]
            log(f"held-out {s}: " + "  ".join(f"{k} {p[k]:.4f} -> {t[k]:.4f}" for k in p))
        log(
            f"held-out loss {ho_loss['paper']:.5f} -> {ho_loss['tuned']:.5f}; peak force "
            f"{ho_force['paper']:.2f} -> {ho_force['tuned']:.2f} N (x{ho_force['ratio']:.2f})"
        )
    return result


# ----------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``tune`` to the ``jaxident`` subcommands."""
    d = TuneConfig()
    L = LossConfig()
    p = subparsers.add_parser(
        "tune",
        help="tune the gains by gradient descent through the closed loop",
        description="Tune the gains by Adam on a loss of the identification errors over "
        "freshly randomized trials (docs/TUNING.md); writes DIR/tuned.json, "
        "DIR/loss_curve.png and a before/after figure, and checkpoints every step.",
    )
    p.add_argument("--plant", choices=["analytic", "mjx"], default=d.plant)
    p.add_argument("--scenario", default=d.scenario, help="default: %(default)s")
    p.add_argument("--steps", type=positive_int, default=d.steps, help="default: %(default)s")
    p.add_argument(
        "--batch", type=positive_int, default=d.batch, help="trials per step (default: %(default)s)"
    )
    p.add_argument(
        "--free",
        default=",".join(DEFAULT_FREE),
        help=f"comma-separated free gains out of {','.join(TUNABLE)} (default: %(default)s)",
    )
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", type=Path, default=Path("tuned"))
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument(
        "--start-gains",
        type=Path,
        default=None,
        help="start from these gains (a JSON file such as another run's tuned.json) instead "
        "of the paper's",
    )
    p.add_argument(
        "--horizon", type=positive_float, default=d.horizon, help="seconds (default: %(default)s)"
    )
    p.add_argument("--record-hz", type=positive_float, default=d.record_hz)
    p.add_argument("--control-hz", type=positive_float, default=None)
    p.add_argument("--sensors", type=int, choices=[1, 2], default=d.sensors)
    p.add_argument("--initial-error", type=float, default=d.initial_error)
    p.add_argument("--val-every", type=positive_int, default=d.val_every)
    p.add_argument("--val-trials", type=positive_int, default=d.val_trials)
    p.add_argument(
        "--patience",
        type=positive_int,
        default=d.patience,
        help="validations without improvement before stopping",
    )
    p.add_argument("--lr", type=positive_float, default=d.lr)
    p.add_argument("--clip", type=positive_float, default=d.clip)
    p.add_argument(
        "--truncate-every",
        type=positive_int,
        default=None,
        help="truncated backprop every K recording periods",
    )
    p.add_argument(
        "--checkpoint",
        choices=CHECKPOINTS,
        default=d.checkpoint,
        help="what reverse mode recomputes: each recording period (default), also each "
        "control step (faster on a GPU at batches of ~16k, slower on a CPU), or nothing",
    )
    p.add_argument("--w-theta", type=float, default=L.w_theta)
    p.add_argument("--w-pc", type=float, default=L.w_pc)
    p.add_argument("--time-power", type=float, default=L.time_power)
    p.add_argument("--w-force", type=float, default=L.w_force)
    p.add_argument("--force-ratio", type=positive_float, default=L.force_ratio)
    p.add_argument("--w-qdot", type=float, default=L.w_qdot)
    p.add_argument("--qdot-ratio", type=positive_float, default=L.qdot_ratio)
    p.set_defaults(func=main)
    return p


def config_from_args(args) -> TuneConfig:
    """The run configuration from parsed arguments (validates ``--free`` and the scenario)."""
    get_scenario(args.scenario)
    loss = LossConfig(
        w_theta=args.w_theta,
        w_pc=args.w_pc,
        time_power=args.time_power,
        w_force=args.w_force,
        force_ratio=args.force_ratio,
        w_qdot=args.w_qdot,
        qdot_ratio=args.qdot_ratio,
    )
    start = None
    if args.start_gains is not None:
        from jaxident.cli import load_gains

        start = gains_json(load_gains(args.start_gains))
    return TuneConfig(
        start_gains=start,
        plant=args.plant,
        scenario=args.scenario,
        steps=args.steps,
        batch=args.batch,
        free=parse_free(args.free),
        seed=args.seed,
        horizon=args.horizon,
        record_hz=args.record_hz,
        control_hz=args.control_hz,
        sensors=args.sensors,
        initial_error=args.initial_error,
        lr=args.lr,
        clip=args.clip,
        val_every=args.val_every,
        val_trials=args.val_trials,
        patience=args.patience,
        truncate_every=args.truncate_every,
        checkpoint=args.checkpoint,
        loss=loss,
    )


def main(args) -> int:
    """``jaxident tune``: run (or resume) the optimiser loop and write the report."""
    from jaxident.cli import enable_compilation_cache, make_plant

    cfg = config_from_args(args)
    enable_compilation_cache()
    plant, ranges = make_plant(cfg.plant, cfg.control_hz, cfg.sensors)
    Horizon(cfg.horizon, cfg.record_hz).layout(plant.dt)  # fail early on bad rates
    out = Path(args.out)
    print(
        f"tuning {', '.join(cfg.free)} on {cfg.scenario} ({cfg.plant} plant): {cfg.steps} steps "
        f"× {cfg.batch} trials × {cfg.horizon:g} s; validation {cfg.val_trials} trials every "
        f"{cfg.val_every} steps; checkpoints in {out}",
        flush=True,
    )
    log = lambda s: print(s, flush=True)
    res = tune(cfg, plant, ranges, out=out, resume=args.resume, log=log)
    write_report(out, cfg, plant, ranges, res, log=log)
    print(f"wrote {out}/tuned.json, {out}/loss_curve.png, {out}/{cfg.scenario}_before_after.png")
    if res.nonfinite_skipped:
        print(f"WARNING: {res.nonfinite_skipped} non-finite step(s) were skipped", file=sys.stderr)
    return 0
