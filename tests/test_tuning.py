"""Gain tuning: gradients against finite differences, vmap/grad, truncation,
parameterisation, resume, non-finite steps and CLI errors (the notebook:
tests/test_notebooks.py)."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from fractions import Fraction
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from jaxident import gains_io, tuning
from jaxident.cli import tune as cli_tune
from jaxident.plants.analytic import AnalyticPlant
from jaxident.rollout import Horizon
from jaxident.scenarios import get_scenario
from jaxident.testing.finite_differences import central_differences
from jaxident.trials import TrialRanges, sample_trials
from jaxident.tuning import checkpoint
from jaxident.types import Trace, paper_gains

FD_RTOL = 1e-3  # the bound on |grad − FD| / |FD|
FD_STEP = 1e-4  # central-difference step in the unconstrained coordinates
# With the penalties on, the loss is ~500× larger and its max-over-time terms
# have kinks; a component below this fraction of the largest one (R, whose
# gradient is ~1e-7 of it) is compared at that absolute level.
FD_FLOOR = 1e-6

# Few, fixed, small shapes: 2 trials × 0.2 s at 1 kHz, recorded at 20 Hz.
HORIZON = Horizon(seconds=0.2, record_hz=20.0)
N_REC = 4
BATCH = 2
SCENARIO = get_scenario("simultaneous")


def analytic():
    return AnalyticPlant(), TrialRanges()


# Any plant with the rollout interface can be added here (e.g. the MJX plant).
PLANTS = {"analytic": analytic}


def _trials64(ranges, scenario=SCENARIO, n=BATCH, seed=11):
    if isinstance(scenario, tuple):  # a mixed batch: n trials per scenario, in blocks
        blocks = [_trials64(ranges, s, n, seed) for s in scenario]
        return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *blocks)
    return sample_trials(
        seed, n, ranges, 0.15, scenario.translate, scenario.rotate, dtype=jnp.float64
    )


def check_fd_gradient(plant, ranges, scenario=SCENARIO, free=tuning.TUNABLE, loss=None):
    """Compare the reverse-mode gradient with central differences, per free parameter.

    Two checks on one compiled loss: the identification error alone (every
    component within FD_RTOL relative), then with the peak-force and
    peak-velocity penalties made active by low limits. α is set to 0.4 for the
    second: at α = 0.5 both arms move equally fast and max ‖q̇‖_∞ has a kink
    exactly there. Returns the relative errors per coordinate label.
    """
    loss = tuning.LossConfig(w_qdot=1.0) if loss is None else loss
    problem = tuning.Problem(plant, scenario, HORIZON, tuple(free), loss)
    trials = _trials64(ranges, scenario)
    ev = jax.jit(tuning.make_eval(problem))
    vg = jax.jit(tuning.value_and_grad(problem))
    inf = jnp.asarray(np.inf)
    errors = {}
    for case, alpha in (("error", 0.5), ("penalties", 0.4)):
        fixed = paper_gains(jnp.float64)._replace(alpha=jnp.asarray(alpha))
        u0 = tuning.to_unconstrained(fixed, free, scenario)
        limits = tuning.Limits(inf, inf)
        if case == "penalties":
            _, aux = ev(u0, fixed, trials, limits)
            limits = tuning.Limits(0.8 * aux["force_peak"], 0.8 * aux["qdot_peak"])
        (_, aux), g = vg(u0, fixed, trials, limits)
        assert (float(aux["penalty"]) > 0.0) == (case == "penalties")
        flat, unravel = ravel_pytree(u0)
        gflat = np.asarray(ravel_pytree(g)[0])
        # the compiled evaluation at the 2n perturbed points (no compilation of its own)
        f = lambda x, fx=fixed, lim=limits, unr=unravel: ev(unr(jnp.asarray(x)), fx, trials, lim)[0]  # noqa: E731
        fd = central_differences(f, flat, FD_STEP)
        floor = FD_FLOOR * np.max(np.abs(fd)) if case == "penalties" else 0.0
        err = np.abs(gflat - fd) / np.maximum(np.abs(fd), max(floor, 1e-300))
        # ravel_pytree flattens a dict in sorted key order.
        labels = [f"{n}[{i}]" for n in sorted(u0) for i in range(np.size(u0[n]))]
        bad = [
            f"{lab}: grad {a:.6e}, fd {b:.6e}, rel {e:.2e}"
            for lab, a, b, e in zip(labels, gflat, fd, err, strict=True)
            if e > FD_RTOL
        ]
        assert not bad, f"{case}: gradient disagrees with finite differences:\n" + "\n".join(bad)
        errors[case] = dict(zip(labels, err.tolist(), strict=True))
    return errors


@pytest.mark.slow  # the core gains' FD check runs by default in test_gradients.py
@pytest.mark.parametrize("plant_name", sorted(PLANTS))
def test_gradient_matches_finite_differences(plant_name):
    plant, ranges = PLANTS[plant_name]()
    with jax.enable_x64(True):
        check_fd_gradient(plant, ranges)


ALL = tuple(get_scenario(n) for n in tuning.ALL_SCENARIOS)
_MIXED_RTOL = 1e-5  # float32: per-trial flags (jnp.where) against static branches


@pytest.mark.slow  # a grad compile of the mixed batch (~1 min on 2 cores)
def test_mixed_gradient_matches_finite_differences():
    """`--scenario all`: the gradient of the summed loss against central differences."""
    plant, ranges = analytic()
    with jax.enable_x64(True):
        check_fd_gradient(plant, ranges, scenario=ALL, free=("gamma_t", "gamma_k", "alpha"))


@pytest.mark.slow  # a grad compile of the mixed batch (~1 min on 2 cores)
def test_tail_term_gradient_matches_finite_differences():
    """--w-cvar: the gradient through each block's worst trial (cvar 0.5 of 2)."""
    plant, ranges = analytic()
    loss = tuning.LossConfig(w_qdot=1.0, w_cvar=1.0, cvar=0.5)
    with jax.enable_x64(True):
        check_fd_gradient(plant, ranges, scenario=ALL, free=("gamma_t", "gamma_k", "Q"), loss=loss)


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
@pytest.mark.parametrize("penalties", ["batch", "scenario"])
def test_mixed_loss_is_the_sum_of_the_scenarios_losses(penalties):
    """The mixed batch's loss equals the sum of the single-scenario losses of its
    blocks: without penalties (infinite limits), and with per-scenario penalties
    active (each block against its own limits)."""
    plant, ranges = analytic()
    cfg = _cfg(scenario="all", batch=3 * BATCH)
    trials = tuning.trials_for(cfg, ranges, cfg.seed, 3 * BATCH)
    fixed = paper_gains()
    u = tuning.to_unconstrained(fixed, cfg.free)
    if penalties == "batch":
        limits = tuning.Limits(jnp.asarray(np.inf), jnp.asarray(np.inf))
    else:  # below every scenario's peaks: every block's penalty is active
        limits = tuning.Limits(jnp.asarray([0.2, 0.3, 0.25]), jnp.asarray([1e-4, 2e-4, 3e-4]))
    loss = tuning.LossConfig(penalties=penalties, w_qdot=1.0)
    mixed = tuning.Problem(plant, cfg.scenario_object(), HORIZON, cfg.free, loss)
    got, aux = tuning.make_eval(mixed)(u, fixed, trials, limits)
    want = 0.0
    for j, sc in enumerate(cfg.scenarios()):
        block = jax.tree_util.tree_map(lambda x, j=j: x[j * BATCH : (j + 1) * BATCH], trials)
        alone = tuning.trials_for(_cfg(scenario=sc.name), ranges, cfg.seed, BATCH)
        flat = jax.tree_util.tree_leaves
        for a, b in zip(flat(block), flat(alone), strict=True):
            np.testing.assert_array_equal(a, b)  # the blocks are the scenarios' own draws
        one = tuning.Problem(plant, sc, HORIZON, cfg.free, loss)
        own = jax.tree_util.tree_map(lambda x, j=j: x[j] if x.ndim else x, limits)
        want += float(tuning.make_eval(one)(u, fixed, block, own)[0])
    if penalties == "scenario":
        assert float(aux["penalty"]) > 0.1 * float(got)  # the penalties are in the sum
    np.testing.assert_allclose(float(got), want, rtol=_MIXED_RTOL)


def test_unknown_penalties_name_the_choices():
    loss = tuning.LossConfig(penalties="trial")
    with pytest.raises(
        ValueError, match="unknown --penalties 'trial'; choose one of batch, scenario"
    ):
        _cfg(loss=loss).check()


def test_scenario_all_needs_multiples_of_three():
    with pytest.raises(ValueError, match="--batch 4 with --scenario all: use a multiple of 3"):
        _cfg(scenario="all", batch=4, val_trials=3).check()
    with pytest.raises(ValueError, match="--val-trials 2 with --scenario all"):
        _cfg(scenario="all", batch=3, val_trials=2).check()
    with pytest.raises(ValueError, match="unknown scenario 'everything'"):
        _cfg(scenario="everything").check()


_TAIL_RTOL = 1e-6  # float32 sums of a few hundred terms


def _worst_mean(x: np.ndarray, fraction: float) -> np.ndarray:
    """NumPy reference CVaR: the mean of the ⌈fraction · n⌉ largest (exact rational ceiling)."""
    n = x.shape[-1]
    k = max(1, math.ceil(Fraction(str(fraction)) * n))
    return np.sort(x, axis=-1)[..., n - k :].mean(-1)


@pytest.mark.parametrize("fraction, n", [(0.02, 500), (0.07, 100), (0.05, 10), (1.0, 7), (1e-4, 9)])
def test_cvar_is_the_mean_of_the_worst_share(fraction, n):
    x = np.random.default_rng(n).lognormal(size=(3, n)).astype(np.float32)
    got = np.asarray(tuning.cvar(jnp.asarray(x), fraction))
    np.testing.assert_allclose(got, _worst_mean(x, fraction), rtol=_TAIL_RTOL)


def _synthetic_trace(rng, b: int, n_rec: int):
    """A Trace with the fields the loss reads (times, errors, peaks); the rest None."""
    t = np.broadcast_to(np.arange(1, n_rec + 1) / 10.0, (b, n_rec))
    f = lambda: jnp.asarray(rng.lognormal(size=(b, n_rec)), jnp.float32)  # noqa: E731
    none = Trace(*[None] * len(Trace._fields))
    return none._replace(
        time=jnp.asarray(t, jnp.float32),
        theta_t=f(),
        theta_k=f(),
        pc_error=f(),
        force_peak=f(),
        qdot_peak=f(),
    )


def test_tail_term_adds_each_scenarios_cvar():
    """--w-cvar: the loss of a mixed batch is Σ_s mean_s + w Σ_s CVaR_s of the
    per-trial time-weighted errors (a NumPy reference, blocks in order)."""
    rng = np.random.default_rng(3)
    per, n_rec = 40, 6
    tr = _synthetic_trace(rng, 3 * per, n_rec)
    cfg = tuning.LossConfig(w_cvar=0.5, cvar=0.1, time_power=2.0)
    inf = tuning.Limits(jnp.asarray(np.inf), jnp.asarray(np.inf))
    got, aux = tuning.batch_loss(tr, ALL, cfg, inf)
    t = np.asarray(tr.time[0], np.float64)
    T = t[-1] + (t[1] - t[0])
    w = (t / T) ** 2 / np.sum((t / T) ** 2)
    want_mean, want_tail = 0.0, 0.0
    for j, sc in enumerate(ALL):
        rows = slice(j * per, (j + 1) * per)
        e = cfg.w_pc * np.asarray(tr.pc_error[rows], np.float64)
        e = e + (np.asarray(tr.theta_t[rows]) if sc.translate else 0.0)
        e = e + (np.asarray(tr.theta_k[rows]) if sc.rotate else 0.0)
        e = e @ w
        want_mean += e.mean()
        want_tail += _worst_mean(e, cfg.cvar)
    np.testing.assert_allclose(float(aux["tail"]), want_tail, rtol=_TAIL_RTOL)
    np.testing.assert_allclose(float(got), want_mean + 0.5 * want_tail, rtol=_TAIL_RTOL)
    off, aux_off = tuning.batch_loss(tr, ALL, dataclasses.replace(cfg, w_cvar=0.0), inf)
    assert "tail" not in aux_off  # off: the loss and its record as before the option
    np.testing.assert_allclose(float(off), want_mean, rtol=_TAIL_RTOL)


@pytest.mark.parametrize(
    "loss, match",
    [
        (dict(cvar=0.0), r"--cvar 0\.0: give the worst trials' share .* in \(0, 1\]"),
        (dict(cvar=1.5), r"--cvar 1\.5"),
        (dict(w_cvar=-1.0), r"--w-cvar -1\.0: give a weight >= 0"),
        (dict(w_cvar=float("nan")), r"--w-cvar nan"),
    ],
)
def test_bad_tail_settings_name_the_fix(loss, match):
    with pytest.raises(ValueError, match=match):
        _cfg(loss=tuning.LossConfig(**loss)).check()


def test_tail_options_reach_the_loss_and_an_old_run_had_none():
    from jaxident import cli

    args = cli.build_parser().parse_args(["tune", "--w-cvar", "2", "--cvar", "0.02"])
    cfg = cli_tune.config_from_args(args)
    assert (cfg.loss.w_cvar, cfg.loss.cvar) == (2.0, 0.02)
    saved = cfg.to_json()
    saved["loss"] = {k: v for k, v in saved["loss"].items() if k not in ("w_cvar", "cvar")}
    with pytest.raises(ValueError, match=r"loss\.w_cvar: saved 0\.0, now 2\.0"):
        tuning.check_resume_config(saved, cfg)  # a run saved before the option had none
    tuning.check_resume_config(saved, dataclasses.replace(cfg, loss=tuning.LossConfig()))


# --objective tail-ratio (docs/TUNING.md): a NumPy reference of the loss, its
# holds' references, unequal blocks, the settings' errors, its gradient.
TAIL_LOSS = tuning.LossConfig(
    objective="tail-ratio", blocks=(1, 4, 1), cvar=0.1, rms_window=0.25, w_rms=0.5,
    w_hold=3.0, hold_slack=0.05, w_force=2.0,
)  # fmt: skip


def _numpy_tail_parts(tr, counts, cfg):
    """Per block: {column: (mean, log CVaR − log mean)} of the final values, and of
    the target's window RMS under column 3 (float64, sorted CVaR)."""
    t = np.asarray(tr.time[0], np.float64)
    window = t > t[-1] - cfg.rms_window
    ratio = lambda x: np.log(_worst_mean(x, cfg.cvar)) - np.log(x.mean())  # noqa: E731
    starts = np.cumsum((0,) + counts)
    parts = []
    for sc, a, b in zip(ALL, starts[:-1], starts[1:], strict=True):
        row = {}
        est = dict(theta_t=sc.translate, theta_k=sc.rotate, pc_error=True)
        for i, q in enumerate(("theta_t", "theta_k", "pc_error")):
            if est[q]:
                x = np.asarray(getattr(tr, q), np.float64)[a:b, -1]
                row[i] = (x.mean(), ratio(x))
        if sc.name == "rotational":
            x = np.asarray(tr.theta_k, np.float64)[a:b][:, window]
            rms = np.sqrt((x**2).mean(-1))
            row[3] = (rms.mean(), ratio(rms))
        parts.append(row)
    return parts


def test_tail_ratio_loss_matches_a_numpy_reference():
    """The target's two ratios, plus the squared hinges of every mean and every
    other tail term over their references (some active, some not, one off), plus
    the per-block force penalty, in blocks of 1:4:1."""
    rng = np.random.default_rng(5)
    counts = (10, 40, 10)
    tr = _synthetic_trace(rng, sum(counts), 6)
    cfg = TAIL_LOSS
    parts = _numpy_tail_parts(tr, counts, cfg)
    ref_m = np.full((3, 4), np.inf)
    ref_t = np.full((3, 4), np.inf)
    for b, row in enumerate(parts):
        for c, (m, r) in row.items():
            ref_m[b, c] = m * (0.8 if (b + c) % 2 else 1.3)  # every other mean above its hold
            ref_t[b, c] = r - (0.2 if (b + c) % 2 else -0.2)
    ref_m[0, 2] = np.inf  # a hold that is off
    f_pk = np.asarray(tr.force_peak, np.float64).max(-1)
    f_mean = np.array([f_pk[:10].mean(), f_pk[10:50].mean(), f_pk[50:].mean()])
    f_lim = f_mean * np.array([0.9, 1.1, 0.95])
    limits = tuning.Limits(
        jnp.asarray(f_lim, jnp.float32), jnp.asarray(np.inf), jnp.asarray(ref_m, jnp.float32),
        jnp.asarray(ref_t, jnp.float32),
    )  # fmt: skip
    got, aux = tuning.batch_loss(tr, ALL, cfg, limits)
    target = parts[1][1][1] + cfg.w_rms * parts[1][3][1]
    hold = 0.0
    for b, row in enumerate(parts):
        for c, (m, r) in row.items():
            hold += max(m / ref_m[b, c] - 1.0, 0.0) ** 2
            if not (b == 1 and c in (1, 3)):  # the target's own ratios are lowered, not held
                hold += max(r - ref_t[b, c] - cfg.hold_slack, 0.0) ** 2
    force = np.sum(np.maximum(f_mean / f_lim - 1.0, 0.0) ** 2)
    assert hold > 0.0 and force > 0.0
    np.testing.assert_allclose(float(aux["error"]), target, rtol=_TAIL_RTOL)
    np.testing.assert_allclose(float(aux["tail"]), parts[1][1][1], rtol=_TAIL_RTOL)
    np.testing.assert_allclose(
        float(aux["penalty"]), cfg.w_hold * hold + cfg.w_force * force, rtol=1e-5
    )
    np.testing.assert_allclose(
        float(got), target + cfg.w_hold * hold + cfg.w_force * force, rtol=1e-5
    )


def test_tail_ratio_references_are_the_start_gains_and_hold_nothing_there():
    """`initial_limits`: the references are the start's means and tail terms on the
    validation trials (inf where a block has none, or for the target's own), so
    that at the start gains the loss is the target's ratios alone."""
    rng = np.random.default_rng(6)
    tr = _synthetic_trace(rng, 60, 6)
    cfg = _cfg(scenario="all", batch=6, val_trials=60, loss=TAIL_LOSS, horizon=0.6)
    ev = lambda u, fixed, val, lim: tuning.batch_loss(tr, ALL, cfg.loss, lim)  # noqa: E731
    lim = tuning.initial_limits(cfg, ev, {}, paper_gains(), None, ALL)
    _, aux0 = ev(None, None, None, tuning.Limits(jnp.inf, jnp.inf))
    has, held = tuning.tail_mask(ALL, cfg.loss)
    np.testing.assert_array_equal(np.isfinite(np.asarray(lim.mean)), has)
    np.testing.assert_array_equal(np.isfinite(np.asarray(lim.tail)), held)
    np.testing.assert_allclose(np.asarray(lim.mean)[has], np.asarray(aux0["means"])[has])
    assert not held[1, 1] and not held[1, 3] and has[1, 1] and has[1, 3]
    np.testing.assert_allclose(np.asarray(lim.force), 1.2 * np.asarray(aux0["force_peak"]))
    loss, aux = ev(None, None, None, lim)
    assert float(aux["penalty"]) == 0.0
    np.testing.assert_allclose(float(loss), float(aux0["error"]), rtol=1e-6)


def test_unequal_blocks_are_each_scenarios_own_draws_and_losses():
    """--block-weights 1,2,1: the blocks are each scenario's first draws of the
    seed, and the ``error`` loss is the sum of the blocks' own losses."""
    _, ranges = analytic()
    w = (1, 2, 1)
    cfg = _cfg(scenario="all", batch=8, val_trials=8, loss=tuning.LossConfig(blocks=w))
    cfg.check()
    trials = tuning.trials_for(cfg, ranges, cfg.seed, 8)
    starts = (0, 2, 6, 8)
    flat = jax.tree_util.tree_leaves
    for j, sc in enumerate(ALL):
        alone = tuning.trials_for(_cfg(scenario=sc.name), ranges, cfg.seed, 2 * w[j])
        block = jax.tree_util.tree_map(lambda x, j=j: x[starts[j] : starts[j + 1]], trials)
        for a, b in zip(flat(block), flat(alone), strict=True):
            np.testing.assert_array_equal(a, b)
    tr = _synthetic_trace(np.random.default_rng(7), 8, 5)
    inf = tuning.Limits(jnp.asarray(np.inf), jnp.asarray(np.inf))
    got, _ = tuning.batch_loss(tr, ALL, cfg.loss, inf)
    want = 0.0
    for j, sc in enumerate(ALL):
        part = jax.tree_util.tree_map(
            lambda x, j=j: None if x is None else x[starts[j] : starts[j + 1]], tr
        )
        want += float(tuning.batch_loss(part, sc, tuning.LossConfig(), inf)[0])
    np.testing.assert_allclose(float(got), want, rtol=_TAIL_RTOL)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(loss=tuning.LossConfig(objective="ratio")), r"unknown --objective 'ratio'"),
        (
            dict(loss=dataclasses.replace(TAIL_LOSS, blocks=(), tail_target="rotational")),
            r"tail target 'rotational': give SCENARIO:QUANTITY",
        ),
        (
            dict(loss=dataclasses.replace(TAIL_LOSS, blocks=())),
            r"--tail-target rotational:theta_k: the run tunes on simultaneous; name one",
        ),
        (
            dict(
                scenario="all",
                batch=3,
                val_trials=3,
                loss=dataclasses.replace(TAIL_LOSS, blocks=(), tail_target="translational:theta_k"),
            ),
            r"the translational experiment does not estimate theta_k",
        ),  # fmt: skip
        (
            dict(scenario="all", batch=6, val_trials=6, loss=TAIL_LOSS),
            r"--rms-window 0\.25: give seconds in \(0, --horizon 0\.2\]",
        ),
        (
            dict(
                scenario="all",
                batch=6,
                val_trials=6,
                loss=dataclasses.replace(TAIL_LOSS, rms_window=0.1, w_hold=-1.0),
            ),
            r"--w-hold -1\.0: give a value >= 0",
        ),  # fmt: skip
        (
            dict(scenario="all", batch=6, val_trials=6, loss=tuning.LossConfig(blocks=(1, 4))),
            r"--block-weights 1,4: give 3 positive integers, one per scenario",
        ),
        (
            dict(scenario="all", batch=6, val_trials=6, loss=tuning.LossConfig(blocks=(1, 0, 1))),
            r"--block-weights 1,0,1: give 3 positive integers",
        ),
        (
            dict(scenario="all", batch=8, val_trials=6, loss=tuning.LossConfig(blocks=(1, 4, 1))),
            r"--batch 8 with --scenario all: use a multiple of 6 \(the 3 scenarios' blocks "
            r"in the ratio 1:4:1\)",
        ),
        (dict(loss=tuning.LossConfig(blocks=(1, 1, 1))), r"--block-weights needs --scenario all"),
        (dict(average_from=5), r"--average-from 5: give a step in 1\.\.--steps \(4\)"),
    ],
)
def test_bad_tail_ratio_settings_name_the_fix(kw, match):
    with pytest.raises(ValueError, match=match):
        _cfg(**kw).check()


def test_tail_ratio_options_reach_the_config_and_an_old_run_had_none(capsys):
    from jaxident import cli

    argv = ["tune", "--scenario", "all", "--batch", "6", "--val-trials", "6"]
    argv += ["--objective", "tail-ratio", "--block-weights", "1,4,1", "--average-from", "3"]
    argv += ["--w-hold", "4", "--hold-slack", "0.1", "--w-rms", "0", "--rms-window", "5"]
    cfg = cli_tune.config_from_args(cli.build_parser().parse_args(argv))
    L = cfg.loss
    assert (L.objective, L.blocks, L.w_hold, L.hold_slack, L.w_rms, L.rms_window) == (
        "tail-ratio", (1, 4, 1), 4.0, 0.1, 0.0, 5.0
    )  # fmt: skip
    assert cfg.average_from == 3
    assert tuning.TuneConfig.from_json(json.loads(json.dumps(cfg.to_json()))) == cfg
    saved = _cfg().to_json()  # a run saved before the options: none of them
    saved.pop("average_from")
    for k in ("objective", "blocks", "tail_target", "w_rms", "rms_window", "w_hold"):
        saved["loss"].pop(k)
    tuning.check_resume_config(saved, _cfg())
    with pytest.raises(ValueError, match=r"loss\.objective: saved 'error', now 'tail-ratio'"):
        tuning.check_resume_config(saved, _cfg(loss=dataclasses.replace(TAIL_LOSS, blocks=())))
    assert cli.main(["tune", "--block-weights", "1,x"]) == 2
    err = capsys.readouterr().err
    assert "--block-weights '1,x': give comma-separated positive integers" in err


@pytest.mark.slow  # a grad compile of the mixed batch (~1 min on 2 cores)
def test_tail_ratio_gradient_matches_finite_differences():
    """--objective tail-ratio: the gradient of the target's ratios, the active holds
    and the force penalty (references below the start's) against central differences."""
    plant, ranges = analytic()
    loss = dataclasses.replace(TAIL_LOSS, blocks=(), cvar=0.5, rms_window=0.1)
    free = ("gamma_k", "alpha_tau", "Q")
    problem = tuning.Problem(plant, ALL, HORIZON, free, loss)
    with jax.enable_x64(True):
        trials = _trials64(ranges, ALL)
        fixed = paper_gains(jnp.float64)._replace(alpha=jnp.asarray(0.4))
        u0 = tuning.to_unconstrained(fixed, free, ALL)
        ev = jax.jit(tuning.make_eval(problem))
        inf = jnp.asarray(np.inf)
        _, aux = ev(u0, fixed, trials, tuning.Limits(inf, inf))
        has, held = tuning.tail_mask(ALL, loss)
        limits = tuning.Limits(
            0.9 * aux["force_peak"], inf,
            jnp.where(has, 0.9 * aux["means"], jnp.inf),
            jnp.where(held, aux["tails"] - 0.1, jnp.inf),
        )  # fmt: skip
        (_, aux), g = jax.jit(tuning.value_and_grad(problem))(u0, fixed, trials, limits)
        assert float(aux["penalty"]) > 0.0 and float(aux["error"]) != 0.0
        flat, unravel = ravel_pytree(u0)
        fd = central_differences(
            lambda x: ev(unravel(jnp.asarray(x)), fixed, trials, limits)[0], flat, FD_STEP
        )
        gflat = np.asarray(ravel_pytree(g)[0])
        floor = FD_FLOOR * np.max(np.abs(fd))
        err = np.abs(gflat - fd) / np.maximum(np.abs(fd), floor)
        assert np.all(err <= FD_RTOL), f"grad {gflat}, fd {fd}, rel {err}"


@pytest.mark.slow  # a tune run's cold compile
def test_average_from_reports_the_mean_of_the_iterates_and_resumes(tmp_path):
    """--average-from 2 of 4 steps: the tuned parameters are the mean of those after
    steps 2, 3 and 4 (each read from an interrupted run), and a run interrupted
    in the averaging ends at the same mean."""
    plant, ranges = analytic()
    cfg = _cfg(average_from=2)
    iterates = []
    for k in range(1, 5):
        r = tuning.tune(
            cfg, plant, ranges, out=tmp_path / "a", resume=k > 1, log=None, stop_after=k
        )
        iterates.append(r.u)
    assert iterates[2]["gamma_t"] != iterates[3]["gamma_t"]  # it moves
    full = tuning.tune(cfg, plant, ranges, out=tmp_path / "b", log=None)
    for name in cfg.free:
        want = np.mean([np.asarray(u[name], np.float64) for u in iterates[1:]], 0)
        np.testing.assert_allclose(r.avg_u[name], want, rtol=1e-6, err_msg=name)
        np.testing.assert_array_equal(full.avg_u[name], r.avg_u[name], err_msg=name)
    assert tuning.tune(_cfg(), plant, ranges, out=tmp_path / "c", log=None).avg_u is None


@pytest.mark.slow  # also checked by default in test_gradients.py
def test_vmap_grad_equals_grad_vmap():
    plant, ranges = analytic()
    free = tuning.DEFAULT_FREE
    problem = tuning.Problem(plant, SCENARIO, HORIZON, free)
    with jax.enable_x64(True):
        fixed = paper_gains(jnp.float64)
        trials = _trials64(ranges)
        u0 = tuning.to_unconstrained(fixed, free)
        per_trial = jax.grad(lambda u, tr: tuning.trial_loss(u, fixed, tr, problem))
        a = jax.jit(jax.vmap(per_trial, in_axes=(None, 0)))(u0, trials)
        batched = lambda u: jax.vmap(lambda tr: tuning.trial_loss(u, fixed, tr, problem))(trials)
        b = jax.jit(jax.jacrev(batched))(u0)
        for name in free:
            np.testing.assert_allclose(a[name], b[name], rtol=1e-9, atol=1e-12, err_msg=name)


@pytest.mark.slow  # a grad compile of its own (~1 min on 2 cores)
def test_truncation_at_horizon_is_full_gradient():
    plant, ranges = analytic()
    free = tuning.TUNABLE  # the FD test's problem, so the full gradient is compiled once
    loss = tuning.LossConfig(w_qdot=1.0)
    with jax.enable_x64(True):
        fixed = paper_gains(jnp.float64)
        trials = _trials64(ranges)
        u0 = tuning.to_unconstrained(fixed, free, SCENARIO)
        lim = tuning.Limits(jnp.asarray(np.inf), jnp.asarray(np.inf))
        out = {}
        for k in (None, N_REC, 1):
            p = tuning.Problem(plant, SCENARIO, HORIZON, free, loss, truncate_every=k)
            out[k] = jax.jit(tuning.value_and_grad(p))(u0, fixed, trials, lim)
        (l_full, _), g_full = out[None]
        (l_h, _), g_h = out[N_REC]
        (l_1, _), g_1 = out[1]
        assert float(l_full) == float(l_h) == float(l_1)  # forward unchanged
        for name in free:
            np.testing.assert_allclose(g_h[name], g_full[name], rtol=1e-12, err_msg=name)
        # Truncating every period does cut the gradient.
        assert not np.allclose(g_1["Q"], g_full["Q"], rtol=1e-6)


def test_parameterisation_round_trip_and_validity():
    rng = np.random.default_rng(0)
    g = paper_gains(jnp.float32)
    for _ in range(5):
        A = rng.normal(size=(3, 3))
        Q = A @ A.T + 0.1 * np.eye(3)
        B = rng.normal(size=(3, 3))
        R = 1e-2 * (B @ B.T + 0.1 * np.eye(3))
        vals = dict(
            gamma_t=rng.uniform(1, 1e4),
            gamma_k=rng.uniform(1, 1e3),
            alpha_f=rng.uniform(1e-3, 1),
            beta_f=rng.uniform(1e-3, 1),
            alpha_tau=rng.uniform(1e-3, 1),
            beta_tau=rng.uniform(1e-3, 1),
            Q=Q,
            R=R,
            alpha=rng.uniform(0.01, 0.99),
        )
        gi = g._replace(**{k: jnp.asarray(v, jnp.float32) for k, v in vals.items()})
        back = tuning.from_unconstrained(tuning.to_unconstrained(gi, tuning.GAINS), g)
        for k, v in vals.items():
            np.testing.assert_allclose(getattr(back, k), v, rtol=2e-4, atol=1e-6, err_msg=k)
    # Any unconstrained values give valid gains.
    for scale in (0.1, 1.0):
        u = {
            k: jnp.asarray(rng.normal(size=np.shape(v)) * scale, jnp.float32)
            for k, v in tuning.to_unconstrained(g, tuning.GAINS).items()
        }
        v = tuning.from_unconstrained(u, g)
        for k in tuning.POSITIVE:
            assert float(getattr(v, k)) > 0, k
        assert 0.0 <= float(v.alpha) <= 1.0
        for k in ("Q", "R"):
            M = np.asarray(getattr(v, k), np.float64)
            np.testing.assert_allclose(M, M.T, rtol=1e-6, atol=1e-30)
            assert np.all(np.isfinite(M))
            assert np.all(np.linalg.eigvalsh(M) > 0), k
    # The paper's gains are the origin of α's logit.
    assert float(tuning.to_unconstrained(g, ("alpha",))["alpha"]) == 0.0


def test_unknown_free_name_lists_valid_names():
    with pytest.raises(ValueError, match="unknown free parameter.*valid names: gamma_t"):
        tuning.parse_free("gamma_t,stiffness")
    assert tuning.parse_free("Q, gamma_t") == ("gamma_t", "Q")
    assert tuning.parse_free(None) == tuning.DEFAULT_FREE


def test_reference_motion_is_a_free_parameter_of_one_scenario():
    """v_amp, w_amp, freq_hz, w_freq_ratio: log coordinates from the scenario, back
    into a scenario (not into the gains), refused for --scenario all."""
    assert tuning.parse_free("freq_hz,gamma_t,v_amp") == ("gamma_t", "v_amp", "freq_hz")
    g = paper_gains()
    sc = SCENARIO
    u = tuning.to_unconstrained(g, ("gamma_t",) + tuning.REFERENCE, sc)
    for name in tuning.REFERENCE:
        np.testing.assert_allclose(np.exp(u[name]), getattr(sc, name), rtol=1e-6, err_msg=name)
    assert tuning.from_unconstrained(u, g) == g._replace(gamma_t=jnp.exp(u["gamma_t"]))
    u2 = dict(u, v_amp=jnp.log(jnp.float32(0.03)), freq_hz=jnp.log(jnp.float32(0.25)))
    moved = tuning.reference_values(u2, sc)
    assert moved["v_amp"] == pytest.approx(0.03) and moved["freq_hz"] == pytest.approx(0.25)
    assert moved["w_amp"] == pytest.approx(sc.w_amp)
    assert tuning.reference_from_unconstrained({"gamma_t": u["gamma_t"]}, sc) is sc
    with pytest.raises(ValueError, match="needs one scenario"):
        tuning.to_unconstrained(g, ("v_amp",), None)
    with pytest.raises(ValueError, match="--free v_amp: reference-motion parameters need one"):
        _cfg(scenario="all", batch=3, val_trials=3, free=("v_amp",)).check()


@pytest.mark.slow  # three loss compilations (~40 s)
def test_tuned_reference_motion_runs_as_the_static_one():
    """The loss with the motion as a traced free parameter equals the loss of the
    scenario with those values written in (forward only, 0.2 s)."""
    plant, ranges = analytic()
    g = paper_gains()
    trials = tuning.trials_for(_cfg(), ranges, 3, BATCH)
    lim = tuning.Limits(jnp.asarray(np.inf), jnp.asarray(np.inf))
    moved = dataclasses.replace(SCENARIO, v_amp=0.02, w_amp=0.08, freq_hz=0.3, w_freq_ratio=1.5)
    free = tuning.REFERENCE
    ev = tuning.make_eval(tuning.Problem(plant, SCENARIO, HORIZON, free))
    traced = ev(tuning.to_unconstrained(g, free, moved), g, trials, lim)
    base = ev(tuning.to_unconstrained(g, free, SCENARIO), g, trials, lim)
    static = tuning.make_eval(tuning.Problem(plant, moved, HORIZON, ()))({}, g, trials, lim)
    np.testing.assert_allclose(float(traced[0]), float(static[0]), rtol=REFERENCE_RTOL)
    # Not void: the moved motion changes this loss by ~3e-4 relative in 0.2 s.
    assert abs(float(base[0]) - float(static[0])) > 10 * REFERENCE_RTOL * float(static[0])


# float32: exp(log(x)) and sin(ω·r·t) with r traced against the same as Python
# floats (measured: equal).
REFERENCE_RTOL = 1e-6


def _cfg(**kw):
    base = dict(
        scenario="simultaneous",
        steps=4,
        batch=BATCH,
        horizon=HORIZON.seconds,
        record_hz=HORIZON.record_hz,
        val_every=2,
        val_trials=BATCH,
        lr=0.1,
    )
    return tuning.TuneConfig(**{**base, **kw})


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
def test_resume_gives_the_same_parameters(tmp_path):
    plant, ranges = analytic()
    cfg = _cfg()
    full = tuning.tune(cfg, plant, ranges, out=tmp_path / "a", log=None)
    tuning.tune(cfg, plant, ranges, out=tmp_path / "b", log=None, stop_after=2)
    ck = tuning.CHECKPOINT_FILE
    assert json.loads((tmp_path / "b" / tuning.CONFIG_FILE).read_text())["batch"] == BATCH
    assert (tmp_path / "b" / ck).exists()
    resumed = tuning.tune(cfg, plant, ranges, out=tmp_path / "b", resume=True, log=None)
    for name in cfg.free:
        np.testing.assert_array_equal(resumed.u[name], full.u[name], err_msg=name)
        np.testing.assert_array_equal(resumed.best_u[name], full.best_u[name], err_msg=name)
    assert [h.get("val") for h in resumed.history] == [h.get("val") for h in full.history]
    assert not np.allclose(full.u["gamma_t"], np.log(1000.0))  # it did move
    # A second fresh run into the same directory is refused.
    with pytest.raises(ValueError, match="--resume"):
        tuning.tune(cfg, plant, ranges, out=tmp_path / "a", log=None)


def test_resume_with_other_settings_is_refused(tmp_path):
    plant, ranges = analytic()
    (tmp_path / tuning.CONFIG_FILE).write_text(json.dumps(_cfg().to_json()))
    (tmp_path / tuning.CHECKPOINT_FILE).write_bytes(b"")
    with pytest.raises(ValueError, match=r"batch: saved 2, now 3"):
        tuning.tune(_cfg(batch=3), plant, ranges, out=tmp_path, resume=True, log=None)
    lw = tuning.LossConfig(w_pc=5.0)
    with pytest.raises(ValueError, match=r"loss\.w_pc: saved 2\.0, now 5\.0"):
        tuning.tune(_cfg(loss=lw), plant, ranges, out=tmp_path, resume=True, log=None)
    with pytest.raises(ValueError, match=r"free: saved"):
        tuning.tune(_cfg(free=("Q",)), plant, ranges, out=tmp_path, resume=True, log=None)
    other_start = _cfg(start_gains={"gamma_t": 2000.0})
    with pytest.raises(ValueError, match=r"start_gains: saved None, now \{'gamma_t': 2000\.0\}"):
        tuning.tune(other_start, plant, ranges, out=tmp_path, resume=True, log=None)


def _start_gains_file(tmp_path) -> str:
    """``--start-gains`` of a tuned.json with γ_t and Q, as the command parses it."""
    from jaxident import cli

    path = tmp_path / "tuned.json"
    path.write_text(json.dumps({"tuned": {"gamma_t": 2500.0, "Q": (5.0 * np.eye(3)).tolist()}}))
    args = cli.build_parser().parse_args(["tune", "--start-gains", str(path), "--steps", "1"])
    return cli_tune.config_from_args(args).start_gains


def test_start_gains_file_gives_its_gains_and_the_papers_elsewhere(tmp_path):
    g = tuning.gains_from_json(_start_gains_file(tmp_path))
    assert float(g.gamma_t) == 2500.0 and float(g.Q[1, 1]) == 5.0
    assert float(g.gamma_k) == float(paper_gains().gamma_k)  # not in the file: the paper's
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps({"tuned": {"gamma_z": 1.0}}))
    with pytest.raises(ValueError, match=r"unknown gains \['gamma_z'\]; valid: .*gamma_t"):
        gains_io.load_gains(path)


@pytest.mark.slow  # a tuning step (the compile test_resume_gives_the_same_parameters shares)
def test_start_gains_file_is_where_the_run_starts(tmp_path):
    """--start-gains reads a tuned.json; the run starts there (not at the paper's gains)."""
    plant, ranges = analytic()
    cfg = _cfg(start_gains=_start_gains_file(tmp_path))
    res = tuning.tune(cfg, plant, ranges, log=None, stop_after=0)
    assert float(res.fixed.gamma_t) == 2500.0 and float(res.fixed.Q[0, 0]) == 5.0
    assert abs(float(res.u["gamma_t"]) - np.log(2500.0)) < 2 * _cfg().lr  # one Adam step away


def test_checkpoint_mode_is_a_tune_option_that_resume_allows_changing():
    from jaxident import cli

    args = cli.build_parser().parse_args(["tune", "--checkpoint", "step"])
    cfg = cli_tune.config_from_args(args)
    assert cfg.checkpoint == "step"
    assert tuning.TuneConfig.from_json(json.loads(json.dumps(cfg.to_json()))) == cfg
    saved = cfg.to_json()
    tuning.check_resume_config(saved, dataclasses.replace(cfg, checkpoint="period"))
    with pytest.raises(ValueError, match="batch"):
        tuning.check_resume_config(saved, dataclasses.replace(cfg, batch=cfg.batch + 1))
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["tune", "--checkpoint", "always"])


def test_tune_runs_the_plants_joint_limit_slow_down_and_an_old_run_had_none():
    from jaxident import cli

    parse = lambda *a: cli_tune.config_from_args(cli.build_parser().parse_args(["tune", *a]))
    assert parse("--plant", "mjx").limit_stop == 0.05  # the MJX plant's default
    assert parse("--plant", "mjx", "--loop", "paper").limit_stop is None
    assert parse("--plant", "mjx", "--limit-stop", "off").limit_stop is None
    cfg = parse("--limit-stop", "0.1")
    assert cfg.limit_stop == 0.1 and all(sc.limit_stop == 0.1 for sc in cfg.scenarios())
    old = {k: v for k, v in cfg.to_json().items() if k != "limit_stop"}
    assert tuning.TuneConfig.from_json(old).limit_stop is None  # saved before it existed


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
def test_nonfinite_step_is_skipped_and_counted():
    plant, ranges = analytic()
    cfg = _cfg()
    problem = tuning.Problem(plant, SCENARIO, HORIZON, cfg.free, cfg.loss)
    opt = tuning.optimizer(cfg)
    step = tuning.make_train_step(problem, opt)
    fixed = paper_gains()
    u = tuning.to_unconstrained(fixed, cfg.free)
    state = opt.init(u)
    lim = tuning.Limits(jnp.asarray(100.0), jnp.asarray(100.0))
    good = sample_trials(0, BATCH, ranges)
    bad = good._replace(p_e2=good.p_e2.at[0, 0].set(jnp.nan))
    u1, state, loss, _ = step(u, state, fixed, bad, lim)
    assert not np.isfinite(float(loss))
    assert tuning.nonfinite_count(state) == 1
    for name in cfg.free:
        np.testing.assert_array_equal(u1[name], u[name], err_msg=name)
        assert np.all(np.isfinite(u1[name]))
    u2, state, loss, _ = step(u1, state, fixed, good, lim)
    assert np.isfinite(float(loss)) and tuning.nonfinite_count(state) == 1
    assert not np.array_equal(u2["gamma_t"], u1["gamma_t"])


# ----------------------------------------------------------------------------
# Checkpoint formats. tests/data/tune_v0 is a run directory written by the
# pickle-based checkpoint of an earlier version after 2 of 4 steps of `_cfg()`,
# with the parameters of the uninterrupted 4-step run (expected.json, same
# version). Resuming it, or a new-format checkpoint that lacks a `Gains` field
# (as one written before that field was added would), must end where the
# uninterrupted run did. (Here rather than in a file of their own: they share
# this module's compiled training step.)
# ----------------------------------------------------------------------------

FIXTURE = Path(__file__).resolve().parent / "data" / "tune_v0"


def _resume(out: Path) -> tuning.TuneResult:
    cfg = tuning.TuneConfig.from_json(json.loads((out / tuning.CONFIG_FILE).read_text()))
    return tuning.tune(cfg, AnalyticPlant(), TrialRanges(), out=out, resume=True, log=None)


def _expected():
    return json.loads((FIXTURE / "expected.json").read_text())


# expected.json was computed on the machine that wrote the fixture. Another
# CPU's XLA vectorises the float32 rollouts differently (FMA, vector width),
# which moves the two resumed steps by ~5e-6 relative (measured on an AMD
# EPYC); a checkpoint read wrongly (a field lost, a parameter swapped, the
# optimiser state reset) moves them by 1e-2 or more.
_CROSS_MACHINE_RTOL = 1e-4


def _check_same_end(res: tuning.TuneResult, want: dict) -> None:
    close = dict(rtol=_CROSS_MACHINE_RTOL, atol=0.0)
    for name, v in want["u"].items():
        np.testing.assert_allclose(np.asarray(res.u[name]), np.float32(v), err_msg=name, **close)
        np.testing.assert_allclose(
            np.asarray(res.best_u[name]), np.float32(want["best_u"][name]), err_msg=name, **close
        )
    got = [h.get("val") for h in res.history]
    assert [v is None for v in got] == [v is None for v in want["val"]]
    np.testing.assert_allclose(
        [v for v in got if v is not None], [v for v in want["val"] if v is not None], **close
    )


@pytest.fixture
def legacy_run(tmp_path):
    out = tmp_path / "run"
    shutil.copytree(FIXTURE, out)
    (out / "expected.json").unlink()
    return out


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
def test_legacy_pickle_checkpoint_resumes_to_the_same_end(legacy_run):
    assert (legacy_run / checkpoint.LEGACY_CHECKPOINT_FILE).exists()
    res = _resume(legacy_run)
    _check_same_end(res, _expected())
    # The run is now in the new format only.
    assert (legacy_run / checkpoint.CHECKPOINT_FILE).exists()
    assert not (legacy_run / checkpoint.LEGACY_CHECKPOINT_FILE).exists()


def _rewrite_npz(path: Path, edit) -> None:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    edit(arrays)
    np.savez(path, **arrays)


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
def test_new_checkpoint_without_a_gains_field_resumes(legacy_run):
    """A checkpoint that predates a `Gains` field takes it from the run's start gains."""
    cfg = tuning.TuneConfig.from_json(json.loads((legacy_run / tuning.CONFIG_FILE).read_text()))
    plant, ranges = AnalyticPlant(), TrialRanges()
    tuning.tune(cfg, plant, ranges, out=legacy_run, resume=True, log=None, stop_after=3)
    path = legacy_run / checkpoint.CHECKPOINT_FILE
    assert not (legacy_run / checkpoint.LEGACY_CHECKPOINT_FILE).exists()
    with np.load(path, allow_pickle=False) as z:  # no object arrays anywhere
        assert "fixed/null_gain" in z.files and json.loads(str(z["state.json"]))["step"] == 3
    _rewrite_npz(path, lambda a: a.pop("fixed/null_gain"))
    _check_same_end(_resume(legacy_run), _expected())


def _convert(out: Path) -> None:
    """Rewrite the legacy checkpoint in ``out`` in the new format, as a resume
    does before its first step (without compiling that step)."""
    cfg = tuning.TuneConfig.from_json(json.loads((out / tuning.CONFIG_FILE).read_text()))
    u0 = tuning.to_unconstrained(paper_gains(), cfg.free, cfg.scenario_object())
    state = checkpoint.load_state(out, tuning.optimizer(cfg).init(u0), paper_gains())
    checkpoint.save_state(out, state)
    assert not (out / checkpoint.LEGACY_CHECKPOINT_FILE).exists()


def test_checkpoint_with_an_unknown_gains_field_is_refused(legacy_run):
    _convert(legacy_run)
    path = legacy_run / checkpoint.CHECKPOINT_FILE
    _rewrite_npz(path, lambda a: a.update({"fixed/gamma_z": np.float32(1.0)}))
    with pytest.raises(ValueError, match=r"Gains fields this version does not know: \['gamma_z'\]"):
        _resume(legacy_run)


def test_unreadable_checkpoint_names_the_file(legacy_run):
    _convert(legacy_run)
    (legacy_run / checkpoint.CHECKPOINT_FILE).write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match=r"checkpoint\.npz is not a readable tuning checkpoint"):
        _resume(legacy_run)
