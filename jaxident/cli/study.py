"""``jaxident study`` and ``jaxident replay``: Monte-Carlo studies on disk, one trial again.

``add_parser(subparsers)`` adds both subcommands (each with its ``run``). The
library side is `jaxident.study` and `jaxident.replay`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from jaxident.cli import options
from jaxident.cli.options import positive_float, positive_int

DEFAULT_SCENARIOS = "translational,rotational,simultaneous"


def chunk_arg(s: str) -> int | None:
    """``auto`` (None) or a positive number of trials."""
    if s == "auto":
        return None
    try:
        return positive_int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be 'auto' or a positive integer, got {s}") from None


def add_parser(sub) -> None:
    """Add ``study`` and ``replay`` to the ``jaxident`` subparsers."""
    s = sub.add_parser(
        "study",
        help="a Monte-Carlo study streamed to disk, with progress, resume and distributions",
        description="Run N randomized trials per scenario in chunks streamed to --out, "
        "resumable after a kill (rerun the same command), and write summary.json, "
        "summary.md, cdf.png and one band figure per scenario.",
    )
    options.add_plant(s)
    options.add_loop(s)
    options.add_observation(s)
    options.add_limit_stop(s)
    options.add_physics(s)
    options.add_robot(s)
    s.add_argument(
        "--scenarios", default=DEFAULT_SCENARIOS, help="comma-separated (default: %(default)s)"
    )
    s.add_argument(
        "--trials", type=positive_int, default=1000, help="trials per scenario (default: 1000)"
    )
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--horizon", type=positive_float, default=30.0, help="simulated seconds (default: 30)"
    )
    s.add_argument("--initial-error", type=float, default=0.15, help="rad (default: 0.15)")
    s.add_argument("--control-hz", type=positive_float, default=None)
    s.add_argument("--sensors", type=int, choices=[1, 2], default=1)
    s.add_argument("--gains", default=None, help=options.GAINS_HELP)
    s.add_argument("--out", type=Path, required=True, help="the study's directory")
    s.add_argument(
        "--chunk",
        type=chunk_arg,
        default=None,
        help="trials per device call: 'auto' (default; from XLA's memory analysis, capped per "
        "plant and backend) or N; recorded, and a resumed run reuses it",
    )
    s.add_argument(
        "--segment-s",
        type=positive_float,
        default=1.0,
        help="simulated seconds per device call within a chunk (progress granularity; default: 1)",
    )
    s.add_argument("--report-time", type=positive_float, default=25.0, help="seconds (default: 25)")
    s.add_argument(
        "--progress",
        choices=["auto", "bar", "lines", "none"],
        default="auto",
        help="a redrawn bar on a terminal, one line per chunk otherwise (default: auto)",
    )
    s.set_defaults(run=run_study)

    r = sub.add_parser(
        "replay",
        help="rerun one trial of a study alone at the full control rate",
        description="Rerun one trial of a study (as a batch of one, every control step "
        "recorded) and write DIR/replay/NAME.npz and NAME.png.",
    )
    r.add_argument("dir", type=Path, help="the study's directory")
    r.add_argument("--scenario", default=None, help="needed if the study ran several")
    r.add_argument("--trial", "--index", dest="index", type=int, required=True)
    r.add_argument("--seed", type=int, default=None, help="default: the study's seed")
    r.add_argument("--record-hz", type=positive_float, default=None)
    r.set_defaults(run=run_replay)


def progress_factory(mode: str):
    """A `Progress` factory for ``study.run`` (None for ``none``)."""
    if mode == "none":
        return None
    from jaxident.progress import Progress

    tty = {"auto": None, "bar": True, "lines": False}[mode]
    return lambda total, n_rec, per, done: Progress(
        total, n_rec, per, desc="study", tty=tty, done_trials=done
    )


def reproduce_progress(total_trials: int, horizon, plant: str, dt: float):
    """The progress display of ``reproduce``: ``.runner_kwargs`` go to `runner.run_scenarios`.

    The horizon runs in segments (`runner.Segmented`, `study.default_segment_s`),
    so the display moves during the one long call.
    """
    from jaxident.progress import Progress
    from jaxident.study import default_segment_s

    n_rec, per = horizon.layout(dt)
    p = Progress(total_trials, n_rec, per, desc="reproduce")
    segment = max(1, round(horizon.record_hz * default_segment_s(plant)))
    p.runner_kwargs = {"segment": segment, "progress": p}
    return p


def run_study(args) -> int:
    from jaxident import study
    from jaxident.jaxconfig import enable_compilation_cache

    gains = options.gains_file(args.gains, "--gains")  # before anything is written
    out = options.output_dir(args.out, "--out")
    enable_compilation_cache()
    robot = options.robot_file(args.robot)
    plant, ranges = options.plant_from_args(args)
    names = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    if not names:
        raise ValueError("--scenarios is empty")
    loop = options.resolve_loop(args.loop, args.gains)
    settings = study.settings_for(
        plant=args.plant,
        scenarios=names,
        trials=args.trials,
        seed=args.seed,
        horizon_s=args.horizon,
        initial_error=args.initial_error,
        gains=gains,
        dt=plant.dt,
        sensors=args.sensors,
        chunk=args.chunk,
        segment_s=args.segment_s,
        report_s=min(args.report_time, args.horizon),
        robot=None if robot is None else [str(robot), args.rod_site, args.surface_site],
        loop=loop,
        max_force=args.max_force,
        physics=args.physics,
        observation=options.resolve_observation(args.observation, args.plant, loop),
        limit_stop=options.resolve_limit_stop(args.limit_stop, args.plant, loop),
    )
    t0 = time.perf_counter()
    phases = {}
    summary = study.run(out, settings, plant, ranges, progress_factory(args.progress), phases)
    wall = time.perf_counter() - t0
    study.record_timing(out, wall, phases)
    print(f"done in {wall:.1f} s ({study.format_phases(phases)})")
    print(f"wrote {out}/summary.json, summary.md, cdf.png")
    bad = {
        n: s["nonfinite_trials"] for n, s in summary["scenarios"].items() if s["nonfinite_trials"]
    }
    for n, idx in bad.items():
        print(f"  WARNING: {n}: {len(idx)} non-finite trial(s): {idx[:20]}", file=sys.stderr)
    return 0 if not bad else 1


def run_replay(args) -> int:
    from jaxident import replay, study
    from jaxident.jaxconfig import enable_compilation_cache
    from jaxident.plants.factory import make_plant

    options.existing_dir(args.dir, "DIR", "a study directory")
    enable_compilation_cache()
    st = study.load_settings(args.dir)
    plant, ranges = make_plant(
        st["plant"],
        st["control_hz"],
        st["sensors"],
        *(st.get("robot") or (None, None, None)),
        physics=st.get("physics", "default"),
    )
    got = replay.replay(
        args.dir, plant, ranges, args.scenario, args.index, args.seed, args.record_hz
    )
    tr = got["trace"]
    print(f"wrote {got['npz']} and {got['png']} ({tr['time'].shape[0]} samples)")
    print(
        f"  final θ_t {tr['theta_t'][-1]:.4g}  θ_k {tr['theta_k'][-1]:.4g}  "
        f"‖p_c − p̂_c‖ {tr['pc_error'][-1]:.4g}  peak force {tr['force_peak'].max():.4g} N  "
        f"peak |q̇| {tr['qdot_peak'].max():.4g} rad/s  min margin {tr['limit_margin'].min():.3g}"
    )
    row, stride = got["study"], got["stride"]
    if row is not None and stride is not None:
        j = (st["samples"] - 1) * stride  # the study's last sample
        print(f"  at t = {tr['time'][j]:.3f} s, replay vs study:")
        for q in ("theta_t", "theta_k", "pc_error"):
            print(f"    {q:9s} {tr[q][j]:.6g}  {row[q + '_final']:.6g}")
        print(f"    peak force {tr['force_peak'].max():.6g}  {row['peak_force']:.6g} N")
    return 0 if got["finite"] else 1
