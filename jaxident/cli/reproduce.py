"""``jaxident reproduce``: the paper's experiments (Sec. V), figures and a summary."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from jaxident.cli import options
from jaxident.cli.options import positive_float, positive_int

DEFAULT_SCENARIOS = "translational,rotational,simultaneous"


def add_parser(sub) -> argparse.ArgumentParser:
    """Add ``reproduce`` to the ``jaxident`` subcommands."""
    r = sub.add_parser(
        "reproduce",
        help="run the paper's three experiments and write figures and a summary",
        description="Run the paper's experiments (Sec. V) on randomized trials and write "
        "summary.json, summary.md and one PNG per scenario into --out.",
    )
    options.add_plant(r)
    options.add_robot(r)
    options.add_loop(r)
    options.add_observation(r)
    options.add_limit_stop(r)
    options.add_physics(r)
    r.add_argument(
        "--trials",
        type=positive_int,
        default=40,
        help="randomized trials per scenario (default: 40, as in the paper)",
    )
    r.add_argument("--seed", type=int, default=0, help="seed of the randomized trials (default: 0)")
    r.add_argument(
        "--scenarios",
        default=DEFAULT_SCENARIOS,
        help="comma-separated scenarios (default: %(default)s); 'simultaneous' "
        "also runs the diagnostic 'simultaneous_true_pc'",
    )
    r.add_argument(
        "--horizon",
        type=positive_float,
        default=30.0,
        help="simulated seconds per trial (default: 30)",
    )
    r.add_argument(
        "--report-at",
        type=positive_float,
        default=None,
        metavar="SECONDS",
        help="time at which summary.json and summary.md also report the errors and the "
        "tails, at most --horizon (default: 25 s, the paper's, or the end of a shorter run)",
    )
    r.add_argument(
        "--initial-error",
        type=float,
        default=0.15,
        help="initial angle error of each estimated DOF, rad, < pi/2 (default: 0.15)",
    )
    r.add_argument(
        "--control-hz",
        type=positive_float,
        default=None,
        help="control rate (default: 1000 on the analytic plant, the plant's own default on mjx)",
    )
    r.add_argument(
        "--sensors",
        type=int,
        choices=[1, 2],
        default=1,
        help="force/torque sensors: 1 (surface arm, as in the paper) or 2",
    )
    r.add_argument(
        "--gains",
        default=None,
        help=options.GAINS_HELP,
    )
    r.add_argument(
        "--out", type=Path, default=Path("results"), help="output directory (default: results)"
    )
    r.set_defaults(run=run)
    return r


def scenario_list(text: str):
    """Scenarios from ``"a,b"``; 'simultaneous' brings the diagnostic 'simultaneous_true_pc'."""
    from jaxident.scenarios import get_scenario

    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise ValueError("--scenarios is empty")
    if "simultaneous" in names and "simultaneous_true_pc" not in names:
        names.append("simultaneous_true_pc")
    return [get_scenario(n) for n in names]


def run(args) -> int:
    """Run ``jaxident reproduce`` with parsed arguments; 0 if every trial stayed finite."""
    import numpy as np

    from jaxident import report, runner, validation
    from jaxident.cli import study as study_cli
    from jaxident.jaxconfig import enable_compilation_cache
    from jaxident.rollout import Horizon
    from jaxident.trials import checked_trials

    gains = options.gains_file(args.gains, "--gains")
    args.loop = options.resolve_loop(args.loop, args.gains)
    args.observation = options.resolve_observation(args.observation, args.plant, args.loop)
    args.limit_stop = options.resolve_limit_stop(args.limit_stop, args.plant, args.loop)
    out = options.output_dir(args.out, "--out")
    enable_compilation_cache()
    scenarios = [
        sc.with_loop(args.loop, args.max_force)
        .with_observation(args.observation)
        .with_limit_stop(args.limit_stop)
        for sc in scenario_list(args.scenarios)
    ]
    plant, ranges = options.plant_from_args(args)
    validation.check_gains(gains)
    horizon = Horizon(seconds=args.horizon)
    validation.check_rates(plant.dt, horizon.seconds, horizon.record_hz)
    if args.report_at is not None and args.report_at > args.horizon:
        raise ValueError(
            f"--report-at {args.report_at:g} is beyond the run's end (--horizon "
            f"{args.horizon:g}): raise --horizon or lower --report-at"
        )

    header = {
        "plant": args.plant,
        "trials": args.trials,
        "seed": args.seed,
        "horizon_s": float(args.horizon),
        "control_hz": float(round(1.0 / plant.dt, 6)),
        "loop": args.loop,
        "max_force": args.max_force,
        "observation": args.observation,
        "limit_stop": args.limit_stop,
        "report_at_s": float(args.report_at or report.REPORT_TIME_S),
        "physics": args.physics,
    }
    summaries, extra = {}, {}
    t_all = time.perf_counter()
    runs, rejected = [], {}
    for sc in scenarios:
        trials, rejected[sc.name] = checked_trials(
            plant, ranges, sc, args.seed, args.trials, args.initial_error
        )
        options.report_rejected(sc.name, rejected[sc.name])
        runs.append((sc, trials))
    names = ", ".join(sc.name for sc in scenarios)
    print(
        f"{len(scenarios)} scenarios ({names}) × {args.trials} trials × {args.horizon:g} s "
        f"on the {args.plant} plant, in one batch ...",
        flush=True,
    )
    progress = study_cli.reproduce_progress(len(runs) * args.trials, horizon, args.plant, plant.dt)
    results, wall = runner.run_scenarios(plant, gains, runs, horizon, **progress.runner_kwargs)
    progress.close()
    header["wall_s"] = float(wall)  # the scenarios ran in one batch: one wall time
    print(f"  {wall:.1f} s (compilation included)")
    for sc, (trace, finite) in zip(scenarios, results, strict=True):
        s = report.scenario_summary(sc, trace, finite, wall, header["report_at_s"])
        s["unreachable_replaced"] = rejected[sc.name]
        summaries[sc.name] = s
        at = report.report_index(trace)
        bad = validation.nonfinite_trials(finite)
        extra[sc.name] = {
            "pc_error_perp": float(np.mean(trace.pc_error_perp[finite, at]))
            if finite.any()
            else None,
            "nonfinite_trials": bad,
        }
        report.plot_scenario(out / f"{sc.name}.png", sc, trace, finite)
        parts = [f"  {sc.name}:"]
        for key in ("theta_t", "theta_k", "pc_error"):
            if s[key] is not None:
                at25 = min(report.REPORT_TIME_S, header["horizon_s"])  # a shorter run: its end
                parts.append(f"{key}@{at25:g}s={s[key]['at_25s']['mean']:.4f}")
                if "at_report" in s[key]:
                    at = header["report_at_s"]
                    parts.append(f"@{at:g}s={s[key]['at_report']['mean']:.4f}")
        hits = s["joint_limits"]["hit_trials"]
        if hits:
            parts.append(f"joint limit reached in trials {hits}")
        print("  ".join(parts))
        if bad:
            print(f"    WARNING: {len(bad)} trial(s) went non-finite: {bad}", file=sys.stderr)
    report.write_summary_json(out / "summary.json", header, summaries)
    (out / "summary.md").write_text(report.summary_markdown(header, summaries, extra))
    print(
        f"done in {time.perf_counter() - t_all:.1f} s; wrote {out}/summary.json, "
        f"{out}/summary.md and {len(scenarios)} figures"
    )
    return 0 if all(s["all_finite"] for s in summaries.values()) else 1
