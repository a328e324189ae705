"""Evaluation and report of a tuning run: ``tuned.json``, the loss curve, before/after figures.

The plotting functions draw on their own figures and leave the matplotlib
backend alone (the ``jaxident`` command selects Agg).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxident import gains_io
from jaxident.gains_io import gains_from_json
from jaxident.report import report_index
from jaxident.rollout import Horizon
from jaxident.scenarios import Scenario
from jaxident.tuning.checkpoint import to_jax, to_numpy
from jaxident.tuning.loss import Problem, batch_loss, traces
from jaxident.tuning.optimise import (
    TEST_SEED_OFFSET,
    TuneConfig,
    TuneResult,
    json_finite,
    trials_for,
)
from jaxident.tuning.params import GAINS, REFERENCE, from_unconstrained, reference_values
from jaxident.types import Gains, Trace, TrialParams, paper_gains


def gains_json(g: Gains, names: Sequence[str] = GAINS) -> dict:
    """JSON-ready values (lists for Q and R) of the named gains (default: the tunable ones)."""
    return gains_io.gains_json(g, names)


def _at(trace: Trace, field: str, at_s: float) -> float:
    i = report_index(trace, at_s)
    return float(np.mean(np.asarray(getattr(trace, field))[:, i]))


def evaluate(
    plant: Any, gains: Gains, trials: TrialParams, scenario: Scenario, horizon: Horizon
) -> Trace:
    """Forward rollouts of a batch on the host (NumPy leaves)."""
    tr = jax.jit(lambda g, t: traces(Problem(plant, scenario, horizon, ()), g, t))(gains, trials)
    return to_numpy(tr)


def theta_summary(trace: Trace, scenario: Scenario) -> dict:
    """Mean θ (estimated DOF) and ‖p_c − p̂_c‖ at 10 s and 25 s (last sample if shorter)."""
    fields = ["theta_t"] * scenario.translate + ["theta_k"] * scenario.rotate + ["pc_error"]
    return {f"at_{s}s": {f: _at(trace, f, s) for f in fields} for s in (10, 25)}


def plot_loss_curve(path: Path, history: list) -> None:
    """Training loss per step and validation loss at the validation steps."""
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
    and the two figures. The tuned gains are those of the best validation loss, or
    with ``--average-from`` the mean of the parameters from that step on."""
    out = Path(out)
    scenarios = cfg.scenarios()
    fixed = res.fixed
    paper = paper_gains()
    tuned_u = res.best_u if res.avg_u is None else res.avg_u
    tuned = from_unconstrained(to_jax(tuned_u), fixed)
    compared = [("paper", paper), ("tuned", tuned)]
    if cfg.start_gains:
        compared.insert(1, ("start", gains_from_json(cfg.start_gains)))
    # A run that tunes the reference motion (one scenario) compares the
    # tuned motion too; the paper's and the start's are the scenario's own.
    tuned_ref = {k: v for k, v in tuned_u.items() if k in REFERENCE}

    def motion(name: str, sc: Scenario) -> Scenario:
        if name != "tuned" or not tuned_ref:
            return sc
        return dataclasses.replace(sc, **reference_values(to_jax(tuned_ref), sc))

    # Report at ≥ 30 s so the 25 s figure exists; the loss uses the first
    # `cfg.horizon` seconds of the same (causal) rollout.
    long = Horizon(seconds=max(cfg.horizon, 30.0), record_hz=cfg.record_hz)
    n_loss = round(cfg.horizon * cfg.record_hz)
    limits = res.limits

    def loss_of(tr: Trace, scenario: Scenario, j: int) -> float:
        """One scenario's loss, against its own limits when they are per scenario."""
        short = jax.tree_util.tree_map(lambda x: jnp.asarray(x[:, :n_loss]), tr)
        own = jax.tree_util.tree_map(lambda x: x[j] if jnp.ndim(x) else x, limits)
        return float(batch_loss(short, scenario, cfg.loss, own)[0])

    # Per scenario: its own training and held-out trials (val_trials each, or
    # a third each for `--scenario all`); a mixed run's losses are their sums.
    per = max(1, cfg.val_trials // len(scenarios))
    result = {name: gains_json(g) for name, g in compared}
    tr_loss = {name: 0.0 for name, _ in compared}
    ho_loss, ho_theta, ho_force, peaks = dict(tr_loss), {}, {}, {}
    test_traces = {}
    for j, sc in enumerate(scenarios):
        one = dataclasses.replace(cfg, scenario=sc.name)
        train = trials_for(one, ranges, cfg.seed, per, plant=plant)
        test = trials_for(one, ranges, cfg.seed + TEST_SEED_OFFSET, per, plant=plant)
        for name, g in compared:
            msc = motion(name, sc)
            tr_loss[name] += loss_of(evaluate(plant, g, train, msc, long), sc, j)
            tt = evaluate(plant, g, test, msc, long)
            test_traces[sc.name, name] = tt
            ho_loss[name] += loss_of(tt, sc, j)
            ho_theta.setdefault(name, {})[sc.name] = theta_summary(tt, sc)
            peaks.setdefault(name, []).append(np.max(tt.force_peak, -1))
    for name, _ in compared:
        ho_force[name] = float(np.mean(np.concatenate(peaks[name])))
        if len(scenarios) == 1:  # one scenario: the schema of single-scenario runs
            ho_theta[name] = ho_theta[name][scenarios[0].name]
    ho_force["ratio"] = ho_force["tuned"] / ho_force["paper"]
    if tuned_ref:
        result["reference"] = {
            name: {k: getattr(motion(name, scenarios[0]), k) for k in REFERENCE}
            for name, _ in compared
        }
    result.update(
        train_loss=tr_loss,
        heldout_loss=ho_loss,
        heldout_theta=ho_theta,
        heldout_force_peak=ho_force,
        config=cfg.to_json(),
        limits={
            name: json_finite(np.asarray(v, np.float64).tolist())
            for name, v in limits._asdict().items()
            # the holds' references (null: not held) only where they exist
            if name in ("force", "qdot") or cfg.loss.objective == "tail-ratio"
        },
        steps_done=len([h for h in res.history if h["step"] >= 0]),
        stopped_early=res.stopped_early,
        nonfinite_skipped=res.nonfinite_skipped,
    )
    (out / "tuned.json").write_text(json.dumps(result, indent=2, allow_nan=False))
    plot_loss_curve(out / "loss_curve.png", res.history)
    for sc in scenarios:
        plot_before_after(
            out / f"{sc.name}_before_after.png",
            sc,
            test_traces[sc.name, "paper"],
            test_traces[sc.name, "tuned"],
        )
    if log:
        for sc in scenarios:
            by = (lambda h: h) if len(scenarios) == 1 else (lambda h, n=sc.name: h[n])
            for s in ("at_10s", "at_25s"):
                p, t = by(ho_theta["paper"])[s], by(ho_theta["tuned"])[s]
                log(
                    f"held-out {sc.name} {s}: "
                    + "  ".join(f"{k} {p[k]:.4f} -> {t[k]:.4f}" for k in p)
                )
        log(
            f"held-out loss {ho_loss['paper']:.5f} -> {ho_loss['tuned']:.5f}; peak force "
            f"{ho_force['paper']:.2f} -> {ho_force['tuned']:.2f} N (x{ho_force['ratio']:.2f})"
        )
    return result
