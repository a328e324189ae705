"""``jaxident tune``: tune the gains by Adam through the closed loop (docs/TUNING.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from jaxident.cli import options
from jaxident.cli.options import positive_float, positive_int
from jaxident.rollout import CHECKPOINTS, Horizon
from jaxident.tuning import checkpoint
from jaxident.tuning.loss import OBJECTIVES, LossConfig
from jaxident.tuning.optimise import TuneConfig, tune
from jaxident.tuning.params import DEFAULT_FREE, REFERENCE, TUNABLE, parse_free
from jaxident.tuning.report import gains_json, write_report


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
    options.add_plant(p, d.plant)
    options.add_robot(p)
    options.add_loop(p)
    options.add_observation(p)
    options.add_limit_stop(p)
    options.add_physics(p)
    p.add_argument(
        "--scenario",
        default=d.scenario,
        help="scenario to tune on, or 'all': one gain set on the sum of the three experiments' "
        "losses, run as one mixed batch (--batch and --val-trials multiples of 3; default: "
        "%(default)s)",
    )
    p.add_argument("--steps", type=positive_int, default=d.steps, help="default: %(default)s")
    p.add_argument(
        "--batch", type=positive_int, default=d.batch, help="trials per step (default: %(default)s)"
    )
    p.add_argument(
        "--free",
        default=",".join(DEFAULT_FREE),
        help=f"comma-separated free parameters out of {','.join(TUNABLE)}: gains, and the "
        f"reference motion {','.join(REFERENCE)} (one --scenario; docs/STUDIES.md §5) "
        "(default: %(default)s)",
    )
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", type=Path, default=Path("tuned"))
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument(
        "--start-gains",
        default=None,
        help="start from these gains (a JSON file such as another run's tuned.json, or a "
        "preset: 'tuned') instead of the paper's",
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
    p.add_argument(
        "--w-cvar",
        type=float,
        default=L.w_cvar,
        help="weight of a tail term: each scenario's CVaR, the mean error of its worst "
        "--cvar share of the trials, added to its mean error (default: %(default)s, off)",
    )
    p.add_argument(
        "--cvar",
        type=float,
        default=L.cvar,
        help="the worst trials' share for --w-cvar, in (0, 1] (default: %(default)s)",
    )
    p.add_argument(
        "--penalties",
        choices=["batch", "scenario"],
        default=L.penalties,
        help="with --scenario all: one force/joint-speed penalty per scenario against "
        "that scenario's own paper-gains peak (default), or one on the whole batch",
    )
    p.add_argument(
        "--objective",
        choices=OBJECTIVES,
        default=L.objective,
        help="'error': the time-weighted errors (default); 'tail-ratio': lower the tail of "
        "--tail-target's final value over its mean (log CVaR of the worst --cvar share less "
        "log mean), holding every mean and every other tail term at the start gains' "
        "(docs/TUNING.md)",
    )
    p.add_argument(
        "--tail-target",
        default=L.tail_target,
        help="with --objective tail-ratio, SCENARIO:QUANTITY (theta_t, theta_k or pc_error) "
        "whose tail to lower (default: %(default)s)",
    )
    p.add_argument(
        "--w-rms",
        type=float,
        default=L.w_rms,
        help="weight of the same ratio on each trial's RMS of the target over the last "
        "--rms-window seconds (default: %(default)s)",
    )
    p.add_argument("--rms-window", type=positive_float, default=L.rms_window)
    p.add_argument(
        "--w-hold",
        type=float,
        default=L.w_hold,
        help="weight of the penalties that hold the means and other tails (default: %(default)s)",
    )
    p.add_argument(
        "--hold-slack",
        type=float,
        default=L.hold_slack,
        help="how far a held tail term may rise before its penalty acts (default: %(default)s)",
    )
    p.add_argument(
        "--block-weights",
        default="",
        help="with --scenario all, the ratio of the scenario blocks' sizes in the order "
        "translational,rotational,simultaneous, e.g. 1,4,1 (default: equal)",
    )
    p.add_argument(
        "--average-from",
        type=positive_int,
        default=None,
        help="report the mean of the parameters after steps N … --steps (in the tuning's "
        "coordinates) as the tuned gains, instead of the best validation's",
    )
    p.set_defaults(run=run)
    return p


def parse_blocks(text: str) -> tuple[int, ...]:
    """``--block-weights`` as a tuple of ints (empty: equal blocks).

    Raises:
      UsageError: naming the form to use.
    """
    if not text.strip():
        return ()
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise options.UsageError(
            f"--block-weights {text!r}: give comma-separated positive integers, e.g. 1,4,1"
        ) from None


def config_from_args(args) -> TuneConfig:
    """The run configuration from parsed arguments (validates ``--free`` and the scenario)."""
    loss = LossConfig(
        w_theta=args.w_theta,
        w_pc=args.w_pc,
        time_power=args.time_power,
        w_force=args.w_force,
        force_ratio=args.force_ratio,
        w_qdot=args.w_qdot,
        qdot_ratio=args.qdot_ratio,
        penalties=args.penalties,
        w_cvar=args.w_cvar,
        cvar=args.cvar,
        objective=args.objective,
        blocks=parse_blocks(args.block_weights),
        tail_target=args.tail_target,
        w_rms=args.w_rms,
        rms_window=args.rms_window,
        w_hold=args.w_hold,
        hold_slack=args.hold_slack,
    )
    start = None
    if args.start_gains is not None:  # read first: its errors name the fix
        start = gains_json(options.gains_file(args.start_gains, "--start-gains"))
    loop = options.resolve_loop(args.loop, args.start_gains, "--start-gains")
    cfg = TuneConfig(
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
        loop=loop,
        max_force=args.max_force,
        physics=args.physics,
        observation=options.resolve_observation(args.observation, args.plant, loop),
        limit_stop=options.resolve_limit_stop(args.limit_stop, args.plant, loop),
        robot=None if args.robot is None else str(options.robot_file(args.robot)),
        rod_site=args.rod_site,
        surface_site=args.surface_site,
        average_from=args.average_from,
    )
    cfg.check()
    return cfg


def run_directory(args) -> Path:
    """``--out`` checked: with ``--resume`` it must hold a run, else it is created.

    Raises:
      UsageError: naming the directory and the fix.
    """
    if args.resume:
        out = options.existing_dir(args.out, "--out", "the directory of the run to resume")
        if not checkpoint.exists(out):
            raise options.UsageError(
                f"--out {out}: holds no tuning checkpoint to resume; run without --resume "
                "to start a new run there"
            )
        options.read_json_file(
            out / checkpoint.CONFIG_FILE, "--out", "a run directory written by 'jaxident tune'"
        )
        return out
    return options.output_dir(args.out, "--out")


def run(args) -> int:
    """``jaxident tune``: run (or resume) the optimiser loop and write the report."""
    from jaxident.jaxconfig import enable_compilation_cache
    from jaxident.plants.factory import make_plant

    cfg = config_from_args(args)
    out = run_directory(args)
    enable_compilation_cache()
    plant, ranges = make_plant(
        cfg.plant, cfg.control_hz, cfg.sensors, *cfg.robot_args(), physics=cfg.physics
    )
    Horizon(cfg.horizon, cfg.record_hz).layout(plant.dt)  # fail early on bad rates
    print(
        f"tuning {', '.join(cfg.free)} on {cfg.scenario} ({cfg.plant} plant): {cfg.steps} steps "
        f"× {cfg.batch} trials × {cfg.horizon:g} s; validation {cfg.val_trials} trials every "
        f"{cfg.val_every} steps; checkpoints in {out}",
        flush=True,
    )
    log = lambda s: print(s, flush=True)
    res = tune(cfg, plant, ranges, out=out, resume=args.resume, log=log)
    write_report(out, cfg, plant, ranges, res, log=log)
    figs = ", ".join(f"{out}/{sc.name}_before_after.png" for sc in cfg.scenarios())
    print(f"wrote {out}/tuned.json, {out}/loss_curve.png, {figs}")
    if res.nonfinite_skipped:
        print(f"WARNING: {res.nonfinite_skipped} non-finite step(s) were skipped", file=sys.stderr)
    return 0
