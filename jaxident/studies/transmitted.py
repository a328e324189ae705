"""Transmitted torque: the joint-location estimate under a line contact (STUDIES.md §3).

    python -m jaxident.studies.transmitted --trials 40 --out results/transmitted

Runs the rotational and simultaneous experiments on the analytic plant for
90 s with the line contact's offset ℓ (``line_offset``) at 0, 0.5, 1 and 2 cm,
with the paper's observation (12) and with ``--observation robust`` (only the
torque about k̂, docs/ALGORITHM.md §2.8), all on the same trials (one seed:
the same grasps, axes and initial errors for every offset and model), as one
batch. It writes ``transmitted.json``: per scenario, model and offset, the
mean final ‖p_c − p̂_c‖, its part off the axis k and along k, θ_t, θ_k, and
the *shift* of the converged estimate caused by the offset, the mean over
trials of ‖e(ℓ) − e(0)‖ with e = p_c − p̂_c along the joint's axes (t, k × t,
k) at the end (all of it, off the axis and along k); ``transmitted.png``
plots the shifts against ℓ.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from jaxident import runner
from jaxident.gains_io import load_preset, loop_for
from jaxident.jsonfile import write_json
from jaxident.plants.factory import make_plant
from jaxident.presets import NAMES as PRESETS
from jaxident.rollout import Horizon
from jaxident.scenarios import DEFAULT_LOOP, OBSERVATIONS, get_scenario
from jaxident.trials import checked_trials

SCENARIOS = ("rotational", "simultaneous")
OFFSETS_M = (0.0, 0.005, 0.01, 0.02)
HORIZON_S = 90.0  # the shift is judged at convergence, not at the paper's 25 s


def final_errors(trace, finite: np.ndarray) -> dict:
    """Means over the finite trials of the last sample's errors."""
    e = np.asarray(trace.pc_error_c)[finite, -1]
    return {
        "pc_error": float(np.linalg.norm(e, axis=-1).mean()),
        "pc_error_off_axis": float(np.linalg.norm(e[:, :2], axis=-1).mean()),
        "pc_error_along_k": float(np.abs(e[:, 2]).mean()),
        "theta_t": float(np.asarray(trace.theta_t)[finite, -1].mean()),
        "theta_k": float(np.asarray(trace.theta_k)[finite, -1].mean()),
    }


def shift(trace, trace0, finite: np.ndarray) -> dict:
    """Mean shift of the final estimate between two runs of the same trials [m].

    ``shift``: ‖e(ℓ) − e(0)‖ with e = p_c − p̂_c in the rod frame, where only
    the filter's updates move p̂_c relative to p_c (the estimator's own shift);
    ``shift_off_axis`` and ``shift_along_k``: the same difference along the
    joint's axes, which also sees the hinge's compliant tilt under the
    contact's couple (|e| × the tilt).
    """
    final = lambda tr, f: np.asarray(getattr(tr, f))[finite, -1]
    d = final(trace, "pc_error_e1") - final(trace0, "pc_error_e1")
    dc = final(trace, "pc_error_c") - final(trace0, "pc_error_c")
    return {
        "shift": float(np.linalg.norm(d, axis=-1).mean()),
        "shift_off_axis": float(np.linalg.norm(dc[:, :2], axis=-1).mean()),
        "shift_along_k": float(np.abs(dc[:, 2]).mean()),
        "shift_joint_axes": float(np.linalg.norm(dc, axis=-1).mean()),
    }


def study(
    plant_name,
    gains,
    n_trials,
    seed,
    horizon_s,
    offsets,
    sensors=1,
    scenarios=SCENARIOS,
    loop=DEFAULT_LOOP,
):
    """All runs of the study in one batch; returns the JSON's ``"scenarios"`` dict."""
    plant, ranges = make_plant(plant_name, None, sensors)
    runs, keys = [], []
    for name in scenarios:
        for obs in OBSERVATIONS:
            sc = get_scenario(name).with_loop(loop).with_observation(obs)
            for ell in offsets:
                r = ranges.with_physics(line_offset=(ell, ell))
                runs.append((sc, checked_trials(plant, r, sc, seed, n_trials)[0]))
                keys.append((name, obs, ell))
    results, wall = runner.run_scenarios(plant, gains, runs, Horizon(horizon_s, 1.0))
    by = dict(zip(keys, results, strict=True))
    out = {}
    for name in scenarios:
        for obs in OBSERVATIONS:
            trace0, finite0 = by[(name, obs, offsets[0])]
            rows = {}
            for ell in offsets:
                trace, finite = by[(name, obs, ell)]
                both = finite & finite0
                rows[f"{ell:g}"] = {
                    "finite": int(finite.sum()),
                    **final_errors(trace, finite),
                    **shift(trace, trace0, both),
                }
            out.setdefault(name, {})[obs] = rows
    return out, wall


def plot(path: Path, scenarios: dict, offsets) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(scenarios), figsize=(5 * len(scenarios), 3.6), squeeze=False)
    cm = np.asarray(offsets) * 100
    for ax, (name, models) in zip(axes[0], scenarios.items(), strict=True):
        for (obs, rows), color in zip(models.items(), ("C0", "C3"), strict=False):
            for key, style in (("shift", "-"), ("shift_off_axis", "--")):
                y = [rows[f"{ell:g}"][key] * 1000 for ell in offsets]
                label = f"{obs}: {key.replace('_', ' ')}"
                ax.plot(cm, y, style, color=color, marker="o", label=label)
        ax.set(title=name, xlabel="line-contact offset ℓ [cm]", ylabel="shift of p̂_c [mm]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plant", default="analytic", choices=["analytic"])
    p.add_argument("--trials", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=float, default=HORIZON_S)
    p.add_argument("--sensors", type=int, choices=[1, 2], default=1)
    p.add_argument("--gains", default="paper", choices=PRESETS, help="a shipped gain preset")
    p.add_argument("--out", type=Path, default=Path("results/transmitted"))
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    gains, _ = load_preset(args.gains)
    loop = loop_for(args.gains)  # the preset's own loop ('tracking' for tuned)
    t0 = time.perf_counter()
    scenarios, wall = study(
        args.plant, gains, args.trials, args.seed, args.horizon, OFFSETS_M, args.sensors, loop=loop
    )
    result = {
        "plant": args.plant,
        "trials": args.trials,
        "seed": args.seed,
        "horizon_s": args.horizon,
        "sensors": args.sensors,
        "gains": args.gains,
        "loop": loop,
        "offsets_m": list(OFFSETS_M),
        "batch_wall_s": wall,
        "scenarios": scenarios,
    }
    for name, models in scenarios.items():
        for obs, rows in models.items():
            for ell, r in rows.items():
                vals = " ".join(f"{k} {v:.4g}" for k, v in r.items())
                print(f"{name:13s} {obs:6s} ℓ={ell:6s} {vals}")
    result["wall_s"] = time.perf_counter() - t0
    write_json(args.out / "transmitted.json", result)
    plot(args.out / "transmitted.png", scenarios, OFFSETS_M)
    print(f"wrote {args.out}/transmitted.json and transmitted.png ({result['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
