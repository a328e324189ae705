"""The optimiser loop of ``jaxident tune``: Adam on the unconstrained gains (docs/TUNING.md).

Training minibatches are fresh randomized trials every step; a validation
set decides the best parameters and early stopping; the run checkpoints
after every step (`jaxident.tuning.checkpoint`) and can resume.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxident.gains_io import gains_from_json
from jaxident.rollout import Horizon
from jaxident.scenarios import get_scenario
from jaxident.trials import reachable_trials, sample_trials
from jaxident.tuning import checkpoint
from jaxident.tuning.checkpoint import LEGACY_DEFAULTS, LEGACY_LOSS_DEFAULTS, to_jax, to_numpy
from jaxident.tuning.loss import (
    OBJECTIVES,
    PENALTIES,
    TAIL_QUANTITIES,
    Limits,
    LossConfig,
    Problem,
    block_counts,
    loss_fn,
    parse_tail_target,
    tail_columns,
    tail_mask,
    value_and_grad,
)
from jaxident.tuning.params import DEFAULT_FREE, reference_names, to_unconstrained
from jaxident.types import Gains, TrialParams, paper_gains

# `--scenario all`: one gain set tuned on the paper's three experiments at once.
ALL = "all"
ALL_SCENARIOS = ("translational", "rotational", "simultaneous")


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
    loop: str = "safe"  # scenarios.LOOPS; a run saved before loops existed used "paper"
    max_force: float | None = None  # force limit of the references [N] (ALGORITHM.md §2.6)
    physics: str = "default"  # physics.PHYSICS preset of the trials (ALGORITHM.md §3)
    observation: str = "paper"  # scenarios.OBSERVATIONS model of the filter (ALGORITHM.md §2.8)
    limit_stop: float | None = None  # joint-limit slow-down width (ALGORITHM.md §2.6; None: off)
    robot: str | None = None  # robot MJCF of the mjx plant (None: the packaged robot)
    rod_site: str | None = None
    surface_site: str | None = None
    average_from: int | None = None  # report the mean of the parameters from this step on

    def robot_args(self) -> tuple:
        """(robot, rod_site, surface_site) for `plants.factory.make_plant`."""
        return self.robot, self.rod_site, self.surface_site

    def scenario_object(self):
        """The `Scenario` this run tunes on, with the loop and force limit; for
        ``scenario="all"`` the tuple of the paper's three (one mixed batch)."""
        names = ALL_SCENARIOS if self.scenario == ALL else (self.scenario,)
        scs = tuple(
            get_scenario(n)
            .with_loop(self.loop, self.max_force)
            .with_observation(self.observation)
            .with_limit_stop(self.limit_stop)
            for n in names
        )
        return scs if self.scenario == ALL else scs[0]

    def scenarios(self) -> tuple:
        """The scenarios of the run as a tuple (one, or the three of ``"all"``)."""
        sc = self.scenario_object()
        return sc if isinstance(sc, tuple) else (sc,)

    def check(self) -> None:
        """Refuse settings that cannot run, naming the fix."""
        sc = self.scenario_object()  # unknown names raise here
        if self.loss.penalties not in PENALTIES:
            raise ValueError(
                f"unknown --penalties {self.loss.penalties!r}; choose one of {', '.join(PENALTIES)}"
            )
        if not self.loss.w_cvar >= 0.0:
            raise ValueError(f"--w-cvar {self.loss.w_cvar}: give a weight >= 0 (0: no tail term)")
        if not 0.0 < self.loss.cvar <= 1.0:
            raise ValueError(
                f"--cvar {self.loss.cvar}: give the worst trials' share of each scenario's "
                "block, in (0, 1] (e.g. 0.05: the worst 5 %)"
            )
        ref = reference_names(self.free)
        if ref and isinstance(sc, tuple):
            raise ValueError(
                f"--free {','.join(ref)}: reference-motion parameters need one --scenario, not "
                "'all' (the three experiments command different motions)"
            )
        self._check_objective(sc)
        scs = sc if isinstance(sc, tuple) else (sc,)
        if self.loss.blocks and len(scs) == 1:
            raise ValueError("--block-weights needs --scenario all (one block per scenario)")
        w = self.loss.blocks
        if w and (len(w) != len(scs) or min(w) < 1):
            raise ValueError(
                f"--block-weights {','.join(map(str, w))}: give {len(scs)} positive integers, "
                f"one per scenario ({', '.join(s.name for s in scs)})"
            )
        m = sum(w) if w else len(scs)
        k = len(scs)
        how = (
            f"the {k} scenarios' blocks in the ratio {':'.join(map(str, w))}"
            if w
            else f"equal blocks of the {k} scenarios"
        )
        for what, n in (("--batch", self.batch), ("--val-trials", self.val_trials)):
            if n % m:
                raise ValueError(
                    f"{what} {n} with --scenario {self.scenario}: use a multiple of {m} ({how})"
                )
        if self.average_from is not None and not 1 <= self.average_from <= self.steps:
            raise ValueError(
                f"--average-from {self.average_from}: give a step in 1..--steps ({self.steps}), "
                "the first whose parameters enter the mean"
            )

    def _check_objective(self, sc) -> None:
        L = self.loss
        if L.objective not in OBJECTIVES:
            raise ValueError(
                f"unknown --objective {L.objective!r}; choose one of {', '.join(OBJECTIVES)}"
            )
        if L.objective != "tail-ratio":
            return
        name, quantity = parse_tail_target(L.tail_target)
        scs = sc if isinstance(sc, tuple) else (sc,)
        target = [s for s in scs if s.name == name]
        if not target:
            raise ValueError(
                f"--tail-target {L.tail_target}: the run tunes on "
                f"{', '.join(s.name for s in scs)}; name one of them"
            )
        if TAIL_QUANTITIES.index(quantity) not in tail_columns(target[0]):
            raise ValueError(
                f"--tail-target {L.tail_target}: the {name} experiment does not estimate "
                f"{quantity}; name a quantity it estimates"
            )
        weights = (("--w-rms", L.w_rms), ("--w-hold", L.w_hold), ("--hold-slack", L.hold_slack))
        for what, v in weights:
            if not v >= 0.0:
                raise ValueError(f"{what} {v}: give a value >= 0")
        if not 0.0 < L.rms_window <= self.horizon:
            raise ValueError(
                f"--rms-window {L.rms_window}: give seconds in (0, --horizon {self.horizon:g}]"
            )

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["free"] = list(self.free)
        return d

    @staticmethod
    def from_json(d: dict) -> TuneConfig:
        d = dict(d)
        d["free"] = tuple(d["free"])
        loss = {**LEGACY_LOSS_DEFAULTS, **d["loss"]}
        loss["blocks"] = tuple(loss.get("blocks", ()))
        d["loss"] = LossConfig(**loss)
        return TuneConfig(**{**LEGACY_DEFAULTS, **d})


def json_finite(v):
    """``v`` (None, a number or a list of them) with non-finite numbers as None."""
    if isinstance(v, list):
        return [json_finite(x) for x in v]
    return v if v is None or math.isfinite(v) else None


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


_COMPILED: dict = {}


def trials_for(
    cfg: TuneConfig, ranges, seed: int, n: int, start: int = 0, plant: Any = None
) -> TrialParams:
    """Trials ``start …`` of ``seed`` for the run's scenario.

    With ``plant``, draws it cannot run are replaced by the following ones
    (`jaxident.trials.reachable_trials`, counted on stderr): a batch
    gradient never sees an unreachable grasp. For ``--scenario all``: ``n / 3``
    trials per scenario (or in the ratio ``cfg.loss.blocks``), the first draws
    of ``seed`` under each scenario's estimate flags, in consecutive blocks
    (`tuning.loss.mixed_data`).
    """
    scs = cfg.scenarios()
    if len(scs) > 1:
        counts = block_counts(n, len(scs), cfg.loss.blocks)
        one = lambda s: dataclasses.replace(
            cfg, scenario=s.name, loss=dataclasses.replace(cfg.loss, blocks=())
        )
        blocks = [
            trials_for(one(s), ranges, seed, c, start, plant)
            for s, c in zip(scs, counts, strict=True)
        ]
        return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *blocks)
    sc = scs[0]

    def sample(s: int, count: int) -> TrialParams:
        return sample_trials(
            seed,
            count,
            ranges,
            cfg.initial_error,
            estimate_t=sc.translate,
            estimate_k=sc.rotate,
            start=start + s,
        )

    if plant is None:
        return sample(0, n)
    trials, rejected = reachable_trials(plant, sample, n)
    if rejected:
        print(
            f"seed {seed}: {len(rejected)} unreachable draw(s) replaced "
            f"(indices {[start + i for i in rejected][:20]})",
            file=sys.stderr,
        )
    return trials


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
    # the mean of the parameters after steps ``average_from`` … (None: not averaged)
    avg_u: dict | None = None


def initial_limits(
    cfg: TuneConfig, eval_fn: Callable, u0: dict, fixed: Gains, val: TrialParams, scenario
) -> Limits:
    """The penalty thresholds of a new run, on the validation trials ``val``.

    Objective ``error``: the peaks' limits are ``force_ratio`` / ``qdot_ratio`` ×
    the paper's gains' mean peaks (the allowance is relative to the paper,
    wherever the run starts). ``tail-ratio``: they are relative to the start
    gains ``fixed`` instead, whose means and tail terms are also the references
    of the holds (inf where a block has no such value: `tuning.loss.tail_mask`).
    """
    L = cfg.loss
    big = jnp.asarray(jnp.inf, fixed.alpha.dtype)
    off = Limits(big, big)
    if L.objective == "tail-ratio":
        _, aux0 = eval_fn(u0, fixed, val, off)
        has, held_tail = tail_mask(scenario, L)
        mean = np.where(has, np.asarray(aux0["means"]), np.inf)
        tail = np.where(held_tail, np.asarray(aux0["tails"]), np.inf)
    else:
        paper = paper_gains()
        _, aux0 = eval_fn(to_unconstrained(paper, cfg.free, scenario), paper, val, off)
        mean = tail = np.inf
    return Limits(
        jnp.asarray(L.force_limit or L.force_ratio * np.asarray(aux0["force_peak"]), big.dtype),
        jnp.asarray(L.qdot_limit or L.qdot_ratio * np.asarray(aux0["qdot_peak"]), big.dtype),
        jnp.asarray(mean, big.dtype),
        jnp.asarray(tail, big.dtype),
    )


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
      plant, ranges: e.g. from `jaxident.plants.factory.make_plant`.
      out: output directory (`checkpoint.CONFIG_FILE` and `checkpoint.CHECKPOINT_FILE`
        go there).
      resume: continue from ``out``'s checkpoint (its config must match ``cfg``).
      start_gains: where to start (default: ``cfg.start_gains``, else the paper's gains).
      log: called with one progress line per step (None: silent).
      stop_after: stop after this step index (for tests of interruption).
    """
    cfg.check()
    scenario = cfg.scenario_object()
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
    val = trials_for(cfg, ranges, cfg.seed + VAL_SEED_OFFSET, cfg.val_trials, plant=plant)

    state = None
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        if checkpoint.exists(out):
            if not resume:
                raise ValueError(
                    f"{out} already holds a tuning run; pass --resume or another --out"
                )
            checkpoint.check_resume_config(checkpoint.read_config(out), cfg)
            template = opt.init(to_unconstrained(fixed, cfg.free, scenario))
            state = checkpoint.load_state(out, template, fixed)
        checkpoint.write_config(out, cfg.to_json())

    if state is None:
        u0 = to_unconstrained(fixed, cfg.free, scenario)
        # Penalty thresholds and references on the validation trials.
        limits = initial_limits(cfg, eval_fn, u0, fixed, val, scenario)
        val0, _ = eval_fn(u0, fixed, val, limits)
        state = dict(
            step=0,
            u=to_numpy(u0),
            opt_state=to_numpy(opt.init(u0)),
            fixed=to_numpy(fixed),
            limits=to_numpy(limits),
            best_u=to_numpy(u0),
            best_val=float(val0),
            bad_vals=0,
            history=[dict(step=-1, loss=None, val=float(val0))],
            stopped_early=False,
            avg_u={},
            avg_n=0,
        )
        if log:
            log(f"step    0/{cfg.steps}  val {float(val0):.5f} (starting gains)")

    u = to_jax(state["u"])
    opt_state = to_jax(state["opt_state"])
    fixed = to_jax(state["fixed"])
    limits = to_jax(state["limits"])

    while state["step"] < cfg.steps and not state["stopped_early"]:
        k = state["step"]
        t0 = time.perf_counter()
        trials = trials_for(cfg, ranges, cfg.seed, cfg.batch, start=k * cfg.batch, plant=plant)
        u, opt_state, loss, aux = step_fn(u, opt_state, fixed, trials, limits)
        loss = float(loss)
        rec = dict(
            step=k,
            loss=loss if math.isfinite(loss) else None,
            # scalars, or one value per scenario (per-scenario peaks)
            **{n: np.asarray(v, np.float64).tolist() for n, v in aux.items()},
        )
        msg = f"step {k + 1:4d}/{cfg.steps}  loss {loss:.5f}"
        if (k + 1) % cfg.val_every == 0 or k + 1 == cfg.steps:
            v, _ = eval_fn(u, fixed, val, limits)
            v = float(v)
            rec["val"] = v
            if math.isfinite(v) and v < state["best_val"]:
                state["best_val"], state["best_u"], state["bad_vals"] = v, to_numpy(u), 0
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
        state["history"].append({k2: json_finite(v2) for k2, v2 in rec.items()})
        state["step"] = k + 1
        state["u"], state["opt_state"] = to_numpy(u), to_numpy(opt_state)
        if cfg.average_from is not None and k + 1 >= cfg.average_from:
            sums = state["avg_u"] or {n: np.zeros_like(v) for n, v in state["u"].items()}
            state["avg_u"] = {n: sums[n] + state["u"][n] for n in sums}
            state["avg_n"] += 1
        if out is not None:
            checkpoint.save_state(out, state)
        if log:
            log(msg + ("  early stop" if state["stopped_early"] else ""))
        if stop_after is not None and state["step"] >= stop_after:
            break

    n_avg = state.get("avg_n", 0)
    return TuneResult(
        u=state["u"],
        best_u=state["best_u"],
        avg_u={n: v / n_avg for n, v in state["avg_u"].items()} if n_avg else None,
        fixed=fixed,
        history=state["history"],
        nonfinite_skipped=nonfinite_count(opt_state),
        limits=limits,
        stopped_early=state["stopped_early"],
    )
