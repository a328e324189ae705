"""Command line: ``jaxident reproduce``, ``jaxident tune`` and ``jaxident alpha``.

Benchmarks run as ``python -m benchmarks.NAME`` from a checkout.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from jaxident.argtypes import positive_float, positive_int

DEFAULT_SCENARIOS = "translational,rotational,simultaneous"


def enable_compilation_cache(path: str | None = None) -> None:
    """Turn on JAX's persistent compilation cache so a second run does not recompile."""
    import jax

    path = (
        path
        or os.environ.get("JAXIDENT_CACHE_DIR")
        or str(Path.home() / ".cache" / "jaxident" / "jax")
    )
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error and exit code 2."""

    def error(self, message):
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="jaxident", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser(
        "reproduce",
        help="run the paper's three experiments and write figures and a summary",
        description="Run the paper's experiments (Sec. V) on randomized trials and write "
        "summary.json, summary.md and one PNG per scenario into --out.",
    )
    r.add_argument(
        "--plant",
        choices=["analytic", "mjx"],
        default="analytic",
        help="plant to run on (default: analytic, the paper's kinetostatic model)",
    )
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
        type=Path,
        default=None,
        help="JSON file of gains (e.g. DIR/tuned.json from 'jaxident tune')",
    )
    r.add_argument(
        "--out", type=Path, default=Path("results"), help="output directory (default: results)"
    )
    from jaxident import alpha_study, study_cli, tuning

    tuning.add_parser(sub)
    alpha_study.add_parser(sub)
    study_cli.add_parser(sub)
    return p


def _scenario_list(text: str):
    from jaxident.scenarios import get_scenario

    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise ValueError("--scenarios is empty")
    if "simultaneous" in names and "simultaneous_true_pc" not in names:
        names.append("simultaneous_true_pc")
    return [get_scenario(n) for n in names]


def make_plant(name: str, control_hz: float | None, sensors: int):
    """The plant and the trial ranges it is comfortable with."""
    from jaxident.trials import TrialRanges

    if name == "analytic":
        from jaxident.plants.analytic import AnalyticPlant

        dt = 1.0 / (control_hz or 1000.0)
        return AnalyticPlant(dt=dt, n_sensors=sensors), TrialRanges()
    from jaxident.plants.mjx import MJXPlant

    kw = {} if control_hz is None else {"dt": 1.0 / control_hz}
    plant = MJXPlant.create(n_sensors=sensors, **kw)
    ranges = plant.trial_ranges()
    return plant, ranges


def checked_trials(plant, ranges, scenario, seed: int, n: int, initial_error: float = 0.15):
    """A scenario's randomized trials, validated (and, on the MJX plant, reachable)."""
    from jaxident import validation
    from jaxident.trials import sample_trials

    trials = sample_trials(
        seed, n, ranges, initial_error, estimate_t=scenario.translate, estimate_k=scenario.rotate
    )
    validation.check_trials(trials)
    if hasattr(plant, "solve_ik"):
        from jaxident.plants.mjx import check_reachable

        check_reachable(plant, trials)
    return trials


def load_gains(path: Path | None):
    """Paper gains, overridden by the ``tuned``, ``gains`` (or top-level) entries of a JSON file."""
    from jaxident.tuning import gains_from_json
    from jaxident.types import paper_gains

    if path is None:
        return paper_gains()
    data = json.loads(Path(path).read_text())
    try:
        return gains_from_json(data.get("tuned", data.get("gains", data)))
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def reproduce(args) -> int:
    import numpy as np

    from jaxident import report, runner, study_cli, validation
    from jaxident.rollout import Horizon

    enable_compilation_cache()
    scenarios = _scenario_list(args.scenarios)
    plant, ranges = make_plant(args.plant, args.control_hz, args.sensors)
    gains = load_gains(args.gains)
    validation.check_gains(gains)
    horizon = Horizon(seconds=args.horizon)
    validation.check_rates(plant.dt, horizon.seconds, horizon.record_hz)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    header = {
        "plant": args.plant,
        "trials": args.trials,
        "seed": args.seed,
        "horizon_s": float(args.horizon),
        "control_hz": float(round(1.0 / plant.dt, 6)),
    }
    summaries, extra = {}, {}
    t_all = time.perf_counter()
    runs = [
        (sc, checked_trials(plant, ranges, sc, args.seed, args.trials, args.initial_error))
        for sc in scenarios
    ]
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
        s = report.scenario_summary(sc, trace, finite, wall)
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
                parts.append(f"{key}@25s={s[key]['at_25s']['mean']:.4f}")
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


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "reproduce":
            return reproduce(args)
        if args.command == "tune":
            from jaxident import tuning

            return tuning.main(args)
        if args.command in ("study", "replay"):
            from jaxident import study_cli

            return study_cli.main(args)
        if args.command == "alpha":
            from jaxident import alpha_study

            return alpha_study.main(args)
    except ValueError as e:
        sys.stderr.write(f"jaxident {args.command}: error: {e}\n")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
