"""Excitation design: a reference motion tuned by gradient against the paper's (STUDIES.md §5).

    jaxident tune --scenario simultaneous --free v_amp,w_amp,freq_hz,w_freq_ratio \\
        --time-power 0 --horizon 25 --w-qdot 10 --batch 16 --steps 80 --out results/excite
    python -m jaxident.studies.excitation --run results/excite --trials 200 --out results/excitation

The tuning run (`jaxident tune` with the reference-motion parameters free,
the gains fixed at the paper's) minimises the time-integral of the errors
(``--time-power 0``: every second counts alike, so reaching an accuracy
sooner lowers the loss) under the force and joint-speed allowances of any
tuning run (1.2× and 1.5× the paper's mean peaks). This module then runs the
scenario's own motion and the tuned one on the same held-out trials (seeds
no tuning step or validation drew), with the run's gains, physics and loop,
and writes ``excitation.json``: per motion the mean errors at 5, 10, 25 s;
when the mean θ_t (θ_k, ‖p_c − p̂_c‖) first reaches the paper motion's 25 s
value, and from when on it stays there; the per-trial times to θ_t ≤ 0.05
and ≤ 0.025 rad (first time after which it stays below: the fraction that
get there, and the median; `studies.sensors.convergence_summary`); the
peak force and joint-speed distributions. ``excitation.png`` shows θ_t, θ_k
and ‖p_c − p̂_c‖ against time as 5–95 % bands.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from jaxident import runner
from jaxident.gains_io import gains_from_json
from jaxident.jsonfile import write_json
from jaxident.plants.factory import make_plant
from jaxident.report import report_index
from jaxident.rollout import Horizon
from jaxident.stats import distribution
from jaxident.studies.sensors import convergence_summary, convergence_time
from jaxident.trials import checked_trials
from jaxident.tuning.checkpoint import read_config
from jaxident.tuning.optimise import TEST_SEED_OFFSET, TuneConfig
from jaxident.tuning.params import REFERENCE

TIMES_S = (5.0, 10.0, 25.0)
THRESHOLDS = {"theta_t": (0.05, 0.025), "theta_k": (0.05, 0.025), "pc_error": (0.02,)}
REPORT_S = 25.0  # the paper's accuracy is its 25 s value (Sec. V)


def reached(t: np.ndarray, curve: np.ndarray, level: float) -> float | None:
    """First time ``curve`` is ≤ ``level`` (None if never)."""
    hit = curve <= level
    return float(t[np.argmax(hit)]) if hit.any() else None


def stays_below(t: np.ndarray, curve: np.ndarray, level: float) -> float | None:
    """First time after which ``curve`` stays ≤ ``level`` to the end (None if never)."""
    tc = convergence_time(t, curve[None], level)[0]
    return float(tc) if np.isfinite(tc) else None


def summarise(trace, finite: np.ndarray, fields, paper_at_25: dict | None) -> dict:
    """One motion's row of ``excitation.json`` (finite trials only)."""
    t = np.asarray(trace.time)[0]
    i25 = report_index(trace, REPORT_S)
    row = {"trials": int(finite.size), "finite": int(finite.sum())}
    for q in fields:
        x = np.asarray(getattr(trace, q))[finite]
        mean = x.mean(0)
        at = {f"at_{s:g}s": float(mean[report_index(trace, s)]) for s in TIMES_S}
        level = at[f"at_{REPORT_S:g}s"] if paper_at_25 is None else paper_at_25[q]
        conv = {f"below_{thr:g}": convergence_summary(t, x, thr) for thr in THRESHOLDS[q]}
        row[q] = {
            **at,
            "p95_at_25s": float(np.percentile(x[:, i25], 95)),
            "mean_reaches_paper_25s_at_s": reached(t, mean, level),
            "mean_stays_below_paper_25s_from_s": stays_below(t, mean, level),
            "time_to": conv,
        }
    fpk = np.max(np.asarray(trace.force_peak)[finite], -1)
    qpk = np.max(np.asarray(trace.qdot_peak)[finite], -1)
    row["peak_force_N"] = distribution(fpk)
    row["peak_joint_speed"] = distribution(qpk)
    return row


def plot(path: Path, traces: dict, fields) -> None:
    """θ and ‖p_c − p̂_c‖ against time, 5–95 % bands, one column per motion."""
    import matplotlib.pyplot as plt

    from jaxident.report import plot_bands

    names = list(traces)
    fig, axes = plt.subplots(len(fields), len(names), figsize=(5 * len(names), 2.6 * len(fields)))
    axes = np.atleast_2d(axes).reshape(len(fields), len(names))
    for col, name in enumerate(names):
        trace, finite = traces[name]
        t = np.asarray(trace.time)[0]
        for row, q in enumerate(fields):
            ax = axes[row, col]
            plot_bands(ax, t, np.asarray(getattr(trace, q))[finite])
            ax.set_ylabel(q + (" [m]" if q == "pc_error" else " [rad]"))
            ax.grid(alpha=0.3)
        axes[0, col].set_title(f"{name} motion: {int(finite.sum())} held-out trials")
        axes[-1, col].set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, required=True, help="a 'jaxident tune' run directory")
    p.add_argument("--trials", type=int, default=200)
    p.add_argument("--horizon", type=float, default=30.0)
    p.add_argument(
        "--plant",
        choices=["analytic", "mjx"],
        default=None,
        help="run the comparison on this plant (default: the run's; a motion tuned on the "
        "analytic plant checked on the robot)",
    )
    p.add_argument("--out", type=Path, default=Path("results/excitation"))
    args = p.parse_args(argv)
    tuned_file = args.run / "tuned.json"
    if not tuned_file.exists():
        raise SystemExit(f"--run {args.run}: no tuned.json; let 'jaxident tune' finish first")
    tuned = json.loads(tuned_file.read_text())
    if "reference" not in tuned:
        raise SystemExit(
            f"--run {args.run}: tuned no reference motion; tune with --free " + ",".join(REFERENCE)
        )
    cfg = TuneConfig.from_json(read_config(args.run))
    gains = gains_from_json(tuned["tuned"])
    base = cfg.scenario_object()
    motions = {
        "paper": base,
        "tuned": dataclasses.replace(base, **tuned["reference"]["tuned"]),
    }
    plant_name = args.plant or cfg.plant
    control_hz = cfg.control_hz if plant_name == cfg.plant else None
    plant, ranges = make_plant(
        plant_name, control_hz, cfg.sensors, *cfg.robot_args(), physics=cfg.physics
    )
    seed = cfg.seed + TEST_SEED_OFFSET + 1  # beyond the run's own held-out report
    trials, rejected = checked_trials(plant, ranges, base, seed, args.trials, cfg.initial_error)
    horizon = Horizon(args.horizon, cfg.record_hz)
    t0 = time.perf_counter()
    runs = [(sc, trials) for sc in motions.values()]
    results, wall = runner.run_scenarios(plant, gains, runs, horizon)
    fields = ["theta_t"] * base.translate + ["theta_k"] * base.rotate + ["pc_error"]
    out = {
        "run": str(args.run),
        "plant": plant_name,
        "tuned_on": cfg.plant,
        "scenario": base.name,
        "physics": cfg.physics,
        "seed": seed,
        "trials": args.trials,
        "unreachable_replaced": len(rejected),
        "gains": "the run's (tuned.json 'tuned')",
        "motions": {n: {k: float(getattr(sc, k)) for k in REFERENCE} for n, sc in motions.items()},
        "results": {},
    }
    traces = dict(zip(motions, results, strict=True))
    paper = summarise(*traces["paper"], fields, None)
    paper_25 = {q: paper[q][f"at_{REPORT_S:g}s"] for q in fields}
    out["results"]["paper"] = paper
    out["results"]["tuned"] = summarise(*traces["tuned"], fields, paper_25)
    out["wall_s"] = time.perf_counter() - t0
    out["batch_wall_s"] = wall
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "excitation.json", out)
    plot(args.out / "excitation.png", traces, fields)
    for name, row in out["results"].items():
        print(name, json.dumps({q: row[q] for q in fields}), flush=True)
    print(f"wrote {args.out / 'excitation.json'}, excitation.png ({out['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
