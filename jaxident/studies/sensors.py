"""One wrist force/torque sensor against two (docs/STUDIES.md §2; the paper's future work).

    python -m jaxident.studies.sensors --plant analytic --trials 200 --out results/sensors
    python -m jaxident.studies.sensors --gains tuned --out results/sensors_tuned
    python -m jaxident.studies.sensors --plant mjx --sensors 2 --out results/sensors_mjx2

Runs the three experiments with ``--sensors 1`` (the surface wrist, as in the
paper) and ``2`` (both wrists) on the same trials, with the paper's gains or
a shipped preset (``--gains``; the same gains for both sensor counts), and writes
``sensors.json``: per scenario and sensor count the mean θ_t, θ_k and
‖p_c − p̂_c‖ at 5, 10 and 25 s, the median convergence time of each error
(the first time after which it stays below `CONVERGED`), and the smallest
eigenvalue of the observability Gramian of eq. (12)'s stacked C along the
run (`gramian_lambda_min`), which says when the second sensor adds a
direction the first cannot see. ``--sensors 2`` runs only the two-sensor rows
(the Gramians need only those), e.g. to add them to a one-sensor run made
elsewhere on the same trials.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from jaxident import runner
from jaxident.gains_io import load_preset, loop_for
from jaxident.jsonfile import write_final, write_json
from jaxident.plants.factory import make_plant, plant_scenario
from jaxident.presets import NAMES as PRESETS
from jaxident.report import report_index
from jaxident.rollout import Horizon
from jaxident.trials import checked_trials

SCENARIOS = ("translational", "rotational", "simultaneous")
TIMES_S = (5.0, 10.0, 25.0)
# An error has converged once it stays below this (rad for θ, m for p_c).
CONVERGED = {"theta_t": 0.05, "theta_k": 0.05, "pc_error": 0.05}


def convergence_time(t: np.ndarray, x: np.ndarray, below: float) -> np.ndarray:
    """Per trial: the first sample time after which ``x`` stays ≤ ``below`` (inf if never)."""
    ok = x <= below
    stays = np.flip(np.logical_and.accumulate(np.flip(ok, -1), -1), -1)
    first = np.argmax(stays, -1)
    return np.where(stays.any(-1), t[first], np.inf)


def convergence_summary(t: np.ndarray, x: np.ndarray, below: float) -> dict:
    """The fraction of trials whose ``x`` stays ≤ ``below`` from some time on, and the
    median of that time (None when the median trial never gets there)."""
    tc = convergence_time(t, x, below)
    median = np.median(tc)
    return {
        "converged": float(np.isfinite(tc).mean()),
        "median_convergence_s": float(median) if np.isfinite(median) else None,
    }


def gramian_lambda_min(t: np.ndarray, f: np.ndarray, times_s=TIMES_S) -> dict:
    """Observability of (12) from recorded wrist forces ``f`` (trials, samples, S, 3).

    The information p_c gets from the sensors up to time T is, over slow
    arm rotation (A = S(ω_e1) small), the Gramian G(T) = Σ_k C_kᵀ C_k Δt with
    C_k = [−S(f_1); …] (eq. (12)). Its smallest eigenvalue per unit time says
    how well the worst-seen direction of p_c is measured: 0 for any single
    force direction (−S(f) has f in its null space), positive once the force
    turns or two non-parallel forces are stacked.

    Returns per time: mean over trials of λ_min(G(T)) / T [N²].
    """
    dt = t[1] - t[0]
    CtC = np.einsum("nksi,nksj->nkij", f, f)
    ff = np.einsum("nksi,nksi->nk", f, f)
    CtC = ff[..., None, None] * np.eye(3) - CtC  # Σ_s S(f_s)ᵀ S(f_s) = Σ_s (|f_s|² I − f_s f_sᵀ)
    G = np.cumsum(CtC, axis=1) * dt
    out = {}
    for T in times_s:
        k = int(min(np.searchsorted(t, T - 1e-6), t.size - 1))
        lam = np.linalg.eigvalsh(G[:, k])[:, 0] / max(t[k], dt)
        out[f"at_{T:g}s"] = float(np.mean(lam))
    return out


def force_angle_sine(f: np.ndarray) -> float:
    """Mean over trials and time of |f_1 × f_2| / (|f_1| |f_2|): 0 for parallel forces."""
    c = np.linalg.norm(np.cross(f[:, :, 0], f[:, :, 1]), axis=-1)
    n = np.linalg.norm(f[:, :, 0], axis=-1) * np.linalg.norm(f[:, :, 1], axis=-1)
    return float(np.mean(c / np.maximum(n, 1e-12)))


def summarise(trace, finite, scenario) -> dict:
    t = np.asarray(trace.time)[0]
    out = {"finite": bool(np.all(finite))}
    fields = ["theta_t"] * scenario.translate + ["theta_k"] * scenario.rotate + ["pc_error"]
    for q in fields:
        x = np.asarray(getattr(trace, q))[finite]
        out[q] = {
            **{f"at_{s:g}s": float(x[:, report_index(trace, s)].mean()) for s in TIMES_S},
            **convergence_summary(t, x, CONVERGED[q]),
        }
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plant", default="analytic", choices=["analytic", "mjx"])
    p.add_argument("--trials", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=float, default=30.0)
    p.add_argument("--gains", default="paper", choices=PRESETS, help="a shipped gain preset")
    p.add_argument(
        "--sensors", default="1,2", choices=["1,2", "1", "2"], help="the sensor counts to run"
    )
    p.add_argument("--out", type=Path, default=Path("results/sensors"))
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    horizon = Horizon(args.horizon, 10.0)
    gains, _ = load_preset(args.gains)
    loop = loop_for(args.gains)  # the preset's own loop ('tracking' for tuned)
    # The plant's observation model and joint-limit slow-down, as the commands run them.
    scenarios = [plant_scenario(args.plant, name, loop) for name in SCENARIOS]
    result = {
        "plant": args.plant,
        "trials": args.trials,
        "seed": args.seed,
        "gains": args.gains,
        "loop": loop,
        "observation": {sc.name: sc.observation for sc in scenarios},
        "limit_stop": scenarios[0].limit_stop,
        "sensors": args.sensors,
        "scenarios": {},
    }
    t_all = time.perf_counter()
    for n_sensors in (int(n) for n in args.sensors.split(",")):
        plant, ranges = make_plant(args.plant, None, n_sensors)
        runs = []
        for sc in scenarios:
            runs.append((sc, checked_trials(plant, ranges, sc, args.seed, args.trials)[0]))
        results, wall = runner.run_scenarios(plant, gains, runs, horizon)
        for (sc, _), (trace, finite) in zip(runs, results, strict=True):
            row = summarise(trace, finite, sc)
            row["wall_s"] = wall
            if n_sensors == 2:  # both wrists' forces recorded: the Gramian of one and of two
                t, f = np.asarray(trace.time)[0], np.asarray(trace.f)[finite]
                row["observability"] = {
                    "gramian_lambda_min_1_sensor": gramian_lambda_min(t, f[:, :, :1]),
                    "gramian_lambda_min_2_sensors": gramian_lambda_min(t, f),
                    "force_angle_sine": force_angle_sine(f),
                }
            result["scenarios"].setdefault(sc.name, {})[f"{n_sensors}_sensors"] = row
            print(sc.name, n_sensors, json.dumps(row), flush=True)
        write_json(args.out / "sensors.json", result)  # each sensor count as it ends
    write_final(args.out / "sensors.json", result, t_all)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
