"""Is the joint-location filter's covariance an uncertainty? (docs/STUDIES.md §4; issue 16.3)

    python -m jaxident.studies.coverage --trials 200 --out results/coverage

Runs the three experiments (``--plant analytic|mjx``; paper gains, default loop)
and checks, across the Monte-Carlo trials, how often the truth lies inside
the 95 % ellipsoid {p : (p − p̂_c)ᵀ M⁻¹ (p − p̂_c) ≤ χ²₃(0.95)} at 5, 10 and
25 s for three candidate matrices M:

- ``raw``: the filter's own P of (13);
- ``nis``: P scaled by the innovations' statistics, mean NIS / m over the run
  so far (what one does when only the noise level is mis-specified);
- ``sigma``: the covariance Σ the controller reports with p̂_c
  (`jaxident.uncertainty`, docs/ALGORITHM.md §2.9: the filter's own gain,
  the sensor's datasheet noise, a prior ``--sigma0`` per axis on the
  initial guess p̂_c = p_e2); nothing in it is ground truth.

It also counts the trials whose θ_t and θ_k lie below the controller's
95 % bounds on them (§2.9).

Writes ``coverage.json`` (per scenario, time and matrix: the coverage, the
median NEES — 2.37 for a calibrated matrix — and the mean error and
√tr M), from which the table of the doc is made. The target is a coverage
in 90–99 %. ``sigma_off_axis`` is Σ's 95 % ellipse in the plane normal to
k̂ (χ²₂, median NEES 1.39 when calibrated) for the error off the estimated
axis, the part of p̂_c the motion depends on. ``--observation robust`` runs
the filter on the torque about k̂ only (docs/ALGORITHM.md §2.8), with Σ's
noise term on the same rows.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxident import controller, kalman, stats, uncertainty
from jaxident.geometry import plane_basis, unit
from jaxident.jsonfile import write_final
from jaxident.plants.factory import default_limit_stop, default_observation, make_plant
from jaxident.rollout import errors_now, initial_carry, joint_location_error
from jaxident.scenarios import DEFAULT_LOOP, OBSERVATIONS, get_scenario
from jaxident.trials import checked_trials
from jaxident.types import paper_gains

SCENARIOS = ("translational", "rotational", "simultaneous")
TIMES_S = (5.0, 10.0, 25.0)
CHI2_3_95, CHI2_2_95 = stats.CHI2_3_95, stats.CHI2_2_95
MATRICES = ("raw", "nis", "sigma", "sigma_off_axis")
CHI2_95 = {"sigma_off_axis": CHI2_2_95}
ANGLES = ("theta_t", "theta_k")
SIGMA0_M = uncertainty.PC_STD0_M
RECORD_EVERY = 100  # control periods between records (0.1 s at 1 kHz)


def trial_nees(plant, gains, scenario, horizon_s: float):
    """A function of one trial: per record, the time, the NEES of each matrix, √tr M,
    |e|, and each angle error with the controller's bound on it."""
    dt = plant.dt
    n_rec = int(round(horizon_s / dt)) // RECORD_EVERY

    def one(trial):
        ps, cs = initial_carry(plant, trial)
        z = jnp.zeros((), cs.p_hat.dtype)
        carry = (ps, cs, z, z)

        def control(c, _):
            ps, cs, nis, n = c
            m = plant.measure(ps)
            # The innovation of this period (kalman.filter_step's terms).
            p_s = controller.sensor_positions(m)
            k_hat = unit(m.R2 @ cs.k_hat_e2)
            axis = k_hat if scenario.observation == "robust" else None
            _, p_pred, P_pred, y, C, Q_blk = kalman.filter_terms(
                cs.p_hat, cs.P, m.p1, m.v1, m.f, m.tau, p_s, gains.Q, gains.R, dt, axis
            )
            nu = y - C @ p_pred
            nis = nis + nu @ jnp.linalg.solve(C @ P_pred @ C.T + Q_blk / dt, nu)
            cs, qdot = controller.step(gains, cs, m, scenario, dt)
            rows = m.f.shape[0] * (1 if axis is not None else 3)
            return (plant.step(ps, qdot), cs, nis, n + rows), None

        def record(c, _):
            c, _ = jax.lax.scan(control, c, None, length=RECORD_EVERY)
            ps, cs, nis, n = c
            meas = plant.measure(ps)
            err = errors_now(plant, ps, cs)
            e = joint_location_error(plant, ps, cs.p_hat)
            raw = e @ jnp.linalg.solve(cs.P, e)
            scale = nis / jnp.maximum(n, 1.0)
            Sigma = cs.unc.Sigma  # what the controller reports (docs/ALGORITHM.md §2.9)
            B = plane_basis(unit(meas.R2 @ cs.k_hat_e2))
            nees = {
                "raw": raw,
                "nis": raw / scale,
                "sigma": err["pc_nees"],
                "sigma_off_axis": err["pc_nees_perp"],
            }
            size = {
                "raw": jnp.trace(cs.P),
                "nis": jnp.trace(cs.P) * scale,
                "sigma": jnp.trace(Sigma),
                "sigma_off_axis": jnp.trace(B.T @ Sigma @ B),
            }
            bounds = controller.angle_bounds(cs, scenario)
            angles = {q: (err[q], bounds[i]) for i, q in enumerate(ANGLES)}
            size = {k: jnp.sqrt(v) for k, v in size.items()}
            return c, (cs.time, nees, size, jnp.linalg.norm(e), angles)

        return jax.lax.scan(record, carry, None, length=n_rec)[1]

    return one


def summarise(t, nees, size, err, angles, scenario, times_s=TIMES_S) -> dict:
    """Coverage, median NEES, mean error and median √tr M at each time; for each
    estimated angle, the coverage of the controller's bound and its median."""
    out = {}
    est = [q for q, on in zip(ANGLES, (scenario.translate, scenario.rotate), strict=True) if on]
    for at in times_s:
        i = int(np.argmin(np.abs(t - at)))
        bounds = {
            q: {
                "error_mean": float(np.mean(angles[q][0][:, i])),
                "coverage": float(np.mean(angles[q][0][:, i] <= angles[q][1][:, i])),
                "median_bound": float(np.median(angles[q][1][:, i])),
            }
            for q in est
        }
        out[f"at_{at:g}s"] = {
            "angles": bounds,
            "error_mean_m": float(np.mean(err[:, i])),
            **{
                name: {
                    "coverage": float(np.mean(nees[name][:, i] <= CHI2_95.get(name, CHI2_3_95))),
                    "median_nees": float(np.median(nees[name][:, i])),
                    "median_sqrt_trace_m": float(np.median(size[name][:, i])),
                }
                for name in MATRICES
            },
        }
    return out


def run(
    trials: int,
    seed: int,
    horizon_s: float,
    sigma0: float,
    observation: str = "paper",
    scenarios=SCENARIOS,
    plant_name: str = "analytic",
) -> dict:
    plant, ranges = make_plant(plant_name, None, 1)
    gains = paper_gains()
    out = {"plant": plant_name, "trials": trials, "seed": seed, "sigma0_m": sigma0}
    limit_stop = default_limit_stop(plant_name, DEFAULT_LOOP)  # the scenarios' loop
    out.update(observation=observation, limit_stop=limit_stop, scenarios={})
    for name in scenarios:
        sc = get_scenario(name).with_observation(observation).with_limit_stop(limit_stop)
        batch, _ = checked_trials(plant, ranges, sc, seed, trials)
        batch = batch._replace(init=batch.init._replace(pc_std0=jnp.full(trials, sigma0)))
        res = jax.jit(jax.vmap(trial_nees(plant, gains, sc, horizon_s)))(batch)
        t, nees, size, err, angles = jax.tree_util.tree_map(np.asarray, res)
        out["scenarios"][name] = summarise(t[0], nees, size, err, angles, sc)
        print(name, json.dumps(out["scenarios"][name]), flush=True)
    return out


def markdown(result: dict) -> str:
    """The coverage table of docs/STUDIES.md §4."""
    lines = [
        "| scenario | time | mean ‖p_c − p̂_c‖ | raw P | P × mean NIS/m | Σ (filter as run) "
        "| Σ off the axis k̂ |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, per in result["scenarios"].items():
        for at, r in per.items():
            cells = [
                f"{r[m]['coverage']:.3f} (NEES {r[m]['median_nees']:.3g}, "
                f"√tr {r[m]['median_sqrt_trace_m']:.3g} m)"
                for m in MATRICES
            ]
            lines.append(
                f"| {name} | {at[3:]} | {r['error_mean_m']:.4f} m | " + " | ".join(cells) + " |"
            )
    lines += ["", "| scenario | time | angle | mean error | coverage of the bound | median bound |"]
    lines += ["|---|---|---|---|---|---|"]
    for name, per in result["scenarios"].items():
        for at, r in per.items():
            for q, a in r["angles"].items():
                lines.append(
                    f"| {name} | {at[3:]} | {q} | {a['error_mean']:.4f} | {a['coverage']:.3f} "
                    f"| {a['median_bound']:.4f} |"
                )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=float, default=25.0)
    p.add_argument("--sigma0", type=float, default=SIGMA0_M, help="prior std per axis [m]")
    p.add_argument(
        "--observation",
        default=None,
        choices=list(OBSERVATIONS),
        help="filter observation (default: the plant's joint, `default_observation`)",
    )
    p.add_argument("--scenarios", default=",".join(SCENARIOS))
    p.add_argument("--plant", default="analytic", choices=("analytic", "mjx"))
    p.add_argument("--out", type=Path, default=Path("results/coverage"))
    args = p.parse_args(argv)
    if not args.sigma0 > 0:
        p.error("--sigma0 must be a positive length in m")
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    names = tuple(s for s in args.scenarios.split(",") if s)
    observation = args.observation or default_observation(args.plant)
    result = run(args.trials, args.seed, args.horizon, args.sigma0, observation, names, args.plant)
    print(markdown(result))
    write_final(args.out / "coverage.json", result, t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
