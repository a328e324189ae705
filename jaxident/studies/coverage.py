"""Is the joint-location filter's covariance an uncertainty? (docs/STUDIES.md §4; issue 16.3)

    python -m jaxident.studies.coverage --trials 200 --out results/coverage

Runs the three experiments on the analytic plant (paper gains, default loop)
and checks, across the Monte-Carlo trials, how often the truth lies inside
the 95 % ellipsoid {p : (p − p̂_c)ᵀ M⁻¹ (p − p̂_c) ≤ χ²₃(0.95)} at 5, 10 and
25 s for three candidate matrices M:

- ``raw``: the filter's own P of (13);
- ``nis``: P scaled by the innovations' statistics, mean NIS / m over the run
  so far (what one does when only the noise level is mis-specified);
- ``sigma``: the covariance of the error of the filter *as run*
  (`jaxident.kalman.error_covariance_step`: the filter's own gain, the
  sensor's true noise, a prior ``--sigma0`` per axis on the initial guess
  p̂_c = p_e2), which the robot can compute: nothing in it is ground truth
  except the sensor noise levels, a datasheet value.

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

from jaxident import controller, kalman
from jaxident.geometry import skew, unit
from jaxident.plants.factory import make_plant
from jaxident.rollout import initial_carry, joint_location_error
from jaxident.scenarios import OBSERVATIONS, get_scenario
from jaxident.trials import checked_trials
from jaxident.types import paper_gains

SCENARIOS = ("translational", "rotational", "simultaneous")
TIMES_S = (5.0, 10.0, 25.0)
CHI2_3_95 = 7.814727903251178  # 95 % quantile of χ² with 3 degrees of freedom
CHI2_2_95 = 5.991464547107979  # and with 2
MATRICES = ("raw", "nis", "sigma", "sigma_off_axis")
CHI2_95 = {"sigma_off_axis": CHI2_2_95}
# Prior std per axis of the initial guess p̂_c = p_e2: the nominal surface
# grasp offset |r2| = 0.15 m spread over three axes, 0.15 / √3.
SIGMA0_M = 0.0866
RECORD_EVERY = 100  # control periods between records (0.1 s at 1 kHz)


def observation_noise(r: jax.Array, sigma_f, sigma_tau) -> jax.Array:
    """Covariance of one sensor's residual y − C p_c of (12), per sample.

    With f̃ = f + n_f and τ̃ = τ + n_τ, y − C p_c = n_τ + S(r) n_f for the
    lever r = p_c − p_s, so its covariance is σ_τ² I + σ_f² S(r) S(r)ᵀ;
    evaluated at the estimate r̂ = p̂_c − p_s.
    """
    Sr = skew(r)
    return sigma_tau**2 * jnp.eye(3, dtype=r.dtype) + sigma_f**2 * Sr @ Sr.T


def plane_basis(k: jax.Array) -> jax.Array:
    """Two orthonormal columns spanning the plane normal to the unit vector k (3, 2)."""
    a = jnp.where(jnp.abs(k[0]) < 0.9, jnp.eye(3, dtype=k.dtype)[0], jnp.eye(3, dtype=k.dtype)[1])
    u = unit(jnp.cross(k, a))
    return jnp.stack([u, jnp.cross(k, u)], axis=1)


def trial_nees(plant, gains, scenario, horizon_s: float, sigma0: float):
    """A function of one trial: per record, the time and the NEES of each matrix, |e|, √tr M."""
    dt = plant.dt
    n_rec = int(round(horizon_s / dt)) // RECORD_EVERY

    def one(trial):
        ps, cs = initial_carry(plant, trial)
        sig_f, sig_tau = trial.physics.sigma_f, trial.physics.sigma_tau
        z = jnp.zeros((), ps.p1.dtype)
        carry = (ps, cs, sigma0**2 * jnp.eye(3, dtype=z.dtype), z, z)

        def control(c, _):
            ps, cs, Sigma, nis, n = c
            m = plant.measure(ps)
            # The gain the filter applies this period (kalman.filter_step's terms).
            p_s = controller.sensor_positions(m)
            k_hat = unit(m.R2 @ cs.k_hat_e2)
            axis = k_hat if scenario.observation == "robust" else None
            A, p_pred, P_pred, y, C, Q_blk = kalman.filter_terms(
                cs.p_hat, cs.P, m.p1, m.v1, m.f, m.tau, p_s, gains.Q, gains.R, dt, axis
            )
            Qd = Q_blk / dt
            K = kalman.gain(P_pred, C, Qd)
            nu = y - C @ p_pred
            nis = nis + nu @ jnp.linalg.solve(C @ P_pred @ C.T + Qd, nu)
            n_s = m.f.shape[0]
            q_true = jax.scipy.linalg.block_diag(
                *[observation_noise(cs.p_hat - p_s[i], sig_f, sig_tau) for i in range(n_s)]
            )
            if axis is not None:  # the rows kept: one per sensor, the noise projected alike
                Pi = kalman.axis_projector(axis, n_s)
                q_true = Pi @ q_true @ Pi
            Sigma = kalman.error_covariance_step(
                Sigma, A, K, C, q_true * dt, jnp.zeros((3, 3), z.dtype), dt
            )
            cs, qdot = controller.step(gains, cs, m, scenario, dt)
            rows = n_s * (1 if axis is not None else 3)
            return (plant.step(ps, qdot), cs, Sigma, nis, n + rows), None

        def record(c, _):
            c, _ = jax.lax.scan(control, c, None, length=RECORD_EVERY)
            ps, cs, Sigma, nis, n = c
            e = joint_location_error(plant, ps, cs.p_hat)
            raw = e @ jnp.linalg.solve(cs.P, e)
            scale = nis / jnp.maximum(n, 1.0)
            B = plane_basis(unit(plant.measure(ps).R2 @ cs.k_hat_e2))  # (3, 2), normal to k̂
            e2, S2 = B.T @ e, B.T @ Sigma @ B
            nees = {
                "raw": raw,
                "nis": raw / scale,
                "sigma": e @ jnp.linalg.solve(Sigma, e),
                "sigma_off_axis": e2 @ jnp.linalg.solve(S2, e2),
            }
            size = {
                "raw": jnp.trace(cs.P),
                "nis": jnp.trace(cs.P) * scale,
                "sigma": jnp.trace(Sigma),
                "sigma_off_axis": jnp.trace(S2),
            }
            return c, (cs.time, nees, {k: jnp.sqrt(v) for k, v in size.items()}, jnp.linalg.norm(e))

        return jax.lax.scan(record, carry, None, length=n_rec)[1]

    return one


def summarise(t, nees, size, err, times_s=TIMES_S) -> dict:
    """Coverage, median NEES, mean error and median √tr M at each time."""
    out = {}
    for at in times_s:
        i = int(np.argmin(np.abs(t - at)))
        out[f"at_{at:g}s"] = {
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
) -> dict:
    plant, ranges = make_plant("analytic", None, 1)
    gains = paper_gains()
    out = {"plant": "analytic", "trials": trials, "seed": seed, "sigma0_m": sigma0}
    out.update(observation=observation, scenarios={})
    for name in scenarios:
        sc = get_scenario(name).with_observation(observation)
        batch, _ = checked_trials(plant, ranges, sc, seed, trials)
        t, nees, size, err = jax.jit(jax.vmap(trial_nees(plant, gains, sc, horizon_s, sigma0)))(
            batch
        )
        host = lambda tree: jax.tree_util.tree_map(np.asarray, tree)
        t, nees, size, err = host(t)[0], host(nees), host(size), host(err)
        out["scenarios"][name] = summarise(t, nees, size, err)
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
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=float, default=25.0)
    p.add_argument("--sigma0", type=float, default=SIGMA0_M, help="prior std per axis [m]")
    p.add_argument("--observation", default="paper", choices=list(OBSERVATIONS))
    p.add_argument("--scenarios", default=",".join(SCENARIOS))
    p.add_argument("--out", type=Path, default=Path("results/coverage"))
    args = p.parse_args(argv)
    if not args.sigma0 > 0:
        p.error("--sigma0 must be a positive length in m")
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    names = tuple(s for s in args.scenarios.split(",") if s)
    result = run(args.trials, args.seed, args.horizon, args.sigma0, args.observation, names)
    result["wall_s"] = time.perf_counter() - t0
    (args.out / "coverage.json").write_text(json.dumps(result, indent=2, allow_nan=False))
    print(markdown(result))
    print(f"wrote {args.out / 'coverage.json'} ({result['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
