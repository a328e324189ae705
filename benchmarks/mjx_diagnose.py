"""Replay chosen MJX trials alone with per-period diagnostics of the closed loop.

For each trial (drawn one by one with ``sample_trials(seed, 1, start=i)``, so
it is the same trial as in any larger draw of that seed) the closed loop runs
with the chosen gains and records, every recording period: θ_t, θ_k,
‖p_c − p̂_c‖, the largest commanded and measured joint speed, the wrist force
and torque, the weld violation, the joint-limit margin, the largest servo
torque, σ_min of J_E, J₁ and J₂, the torque-loop error ‖τ̃‖ and the speed of
k̂. Writes ``mjx_diagnose.json`` (a row per trial: the first time each
quantity leaves its normal range) and ``mjx_diagnose.npz`` (the series).

    python -m benchmarks.mjx_diagnose --seed 424242 --trials 0,460,797,3789 \
        --scenario rotational --horizon 30
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import environment, write_json
from jaxident import controller, ects, metrics
from jaxident.jaxconfig import enable_compilation_cache
from jaxident.plants.mjx import MJXPlant
from jaxident.scenarios import get_scenario
from jaxident.trials import sample_trials
from jaxident.types import paper_gains

FIELDS = (
    "theta_t",
    "theta_k",
    "pc_error",
    "qdot_cmd",
    "qvel",
    "force",
    "torque",
    "weld",
    "margin",
    "servo_torque",
    "smin_JE",
    "smin_J1",
    "smin_J2",
    "tau_err",
    "k_hat_rate",
)


def diagnose(plant: MJXPlant, gains, trials, scenario, seconds: float, record_hz: float = 100.0):
    """Series of `FIELDS` (trials × periods); maxima over each period where it matters."""
    per = round(1.0 / (plant.dt * record_hz))
    n_rec = round(seconds * record_hz)

    def one(trial):
        ps = plant.reset(trial)
        cs = controller.init(plant.measure(ps), trial.init)

        def step(carry, _):
            ps, cs = carry
            meas = plant.measure(ps)
            new_cs, qdot = controller.step(gains, cs, meas, scenario, plant.dt)
            ps = plant.step(ps, qdot)
            d = ps.data
            tau_e2 = meas.R2.T @ meas.tau[0]
            r2 = meas.R2.T @ (new_cs.p_hat - meas.p2)
            tau_err = tau_e2 - jnp.cross(r2, meas.R2.T @ meas.f[0])
            rec = dict(
                qdot_cmd=jnp.max(jnp.abs(qdot)),
                qvel=jnp.max(jnp.abs(d.qvel[plant._ids.dof_arm])),
                force=jnp.linalg.norm(ps.wrench[0, :3]),
                torque=jnp.linalg.norm(ps.wrench[0, 3:]),
                weld=plant.weld_error(ps),
                servo_torque=jnp.max(jnp.abs(d.actuator_force)),
                tau_err=jnp.linalg.norm(tau_err - jnp.dot(tau_err, cs.k_hat_e2) * cs.k_hat_e2),
                k_hat_rate=jnp.linalg.norm(new_cs.k_hat_e2 - cs.k_hat_e2) / plant.dt,
            )
            return (ps, new_cs), rec

        def period(carry, _):
            ps, cs = carry
            meas = plant.measure(ps)
            err = metrics.errors(plant.truth(ps), cs, meas)
            J_E = ects.ects_jacobian(gains.alpha, cs.p_hat - meas.p1, cs.p_hat - meas.p2, meas.J)
            n = meas.J.shape[1] // 2
            smin = lambda A: jnp.linalg.svd(A, compute_uv=False)[-1]
            carry, rec = jax.lax.scan(step, carry, None, length=per)
            out = {k: jnp.max(v) for k, v in rec.items()}
            out.update(
                theta_t=err["theta_t"],
                theta_k=err["theta_k"],
                pc_error=err["pc_error"],
                margin=metrics.limit_margin(meas.q, meas.q_lo, meas.q_hi),
                smin_JE=smin(J_E),
                smin_J1=smin(meas.J[:6, :n]),
                smin_J2=smin(meas.J[6:, n:]),
            )
            return carry, out

        _, rec = jax.lax.scan(period, (ps, cs), None, length=n_rec)
        return rec

    with jax.default_matmul_precision("highest"):
        out = jax.jit(jax.vmap(one))(trials)
    return {k: np.asarray(out[k]) for k in FIELDS}


def _first(t, mask):
    i = np.nonzero(mask)[0]
    return float(t[i[0]]) if i.size else None


def summarise(t, idx, series) -> list[dict]:
    """Per trial: extremes, and when the loop first left its normal range."""
    rows = []
    for j, i in enumerate(idx):
        s = {k: v[j] for k, v in series.items()}
        finite = np.isfinite(s["theta_k"]) & np.isfinite(s["qvel"])
        fin = lambda x, ok=finite: x[ok] if ok.any() else np.asarray([np.nan])
        rows.append(
            dict(
                trial=int(i),
                finite=bool(finite.all()),
                final=dict(
                    theta_t=float(s["theta_t"][-1]),
                    theta_k=float(s["theta_k"][-1]),
                    pc_error=float(s["pc_error"][-1]),
                ),
                max={
                    k: float(np.max(fin(s[k])))
                    for k in (
                        "qdot_cmd",
                        "qvel",
                        "force",
                        "torque",
                        "weld",
                        "servo_torque",
                        "tau_err",
                        "k_hat_rate",
                    )
                },
                min={
                    k: float(np.min(fin(s[k]))) for k in ("margin", "smin_JE", "smin_J1", "smin_J2")
                },
                first_qvel_above_1=_first(t, ~(s["qvel"] < 1.0)),
                first_force_above_50=_first(t, ~(s["force"] < 50.0)),
                first_margin_below_1pct=_first(t, ~(s["margin"] > 0.01)),
                first_smin_JE_below_0p05=_first(t, ~(s["smin_JE"] > 0.05)),
                first_theta_k_above_0p3=_first(t, ~(s["theta_k"] < 0.3)),
                at_first_qvel_above_1={
                    k: float(s[k][np.argmax(~(s["qvel"] < 1.0))])
                    for k in (
                        "margin",
                        "smin_JE",
                        "smin_J1",
                        "smin_J2",
                        "theta_k",
                        "pc_error",
                        "force",
                    )
                }
                if (~(s["qvel"] < 1.0)).any()
                else None,
            )
        )
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=424242)
    p.add_argument("--trials", default="0,460,797,3789,6676,7852")
    p.add_argument("--scenario", default="rotational")
    p.add_argument("--horizon", type=float, default=30.0)
    p.add_argument("--initial-error", type=float, default=0.15)
    p.add_argument("--loop", default="paper", help="loop variant: paper or robust")
    p.add_argument("--max-force", type=float, default=None)
    p.add_argument("--out", default="results/bench")
    args = p.parse_args(argv)
    enable_compilation_cache()
    idx = [int(i) for i in args.trials.split(",")]
    sc = get_scenario(args.scenario).with_loop(args.loop, args.max_force)
    plant = MJXPlant.create()
    est_t, est_k = sc.translate, sc.rotate
    draws = [
        sample_trials(args.seed, 1, plant.trial_ranges(), args.initial_error, est_t, est_k, start=i)
        for i in idx
    ]
    trials = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *draws)
    series = diagnose(plant, paper_gains(), trials, sc, args.horizon)
    t = np.arange(series["theta_k"].shape[1]) / 100.0
    rows = summarise(t, idx, series)
    hdr = f"{'trial':>6} {'fin':>5} {'θk end':>8} {'max|qv|':>9} {'max f':>9} {'min marg':>9} "
    hdr += f"{'σminJE':>8} {'σminJ1':>8} {'σminJ2':>8} {'t(qv>1)':>8}"
    print(hdr)
    for r in rows:
        tq = r["first_qvel_above_1"]
        print(
            f"{r['trial']:>6} {str(r['finite']):>5} {r['final']['theta_k']:>8.3g} "
            f"{r['max']['qvel']:>9.3g} {r['max']['force']:>9.3g} {r['min']['margin']:>9.3g} "
            f"{r['min']['smin_JE']:>8.3g} {r['min']['smin_J1']:>8.3g} "
            f"{r['min']['smin_J2']:>8.3g} {'—' if tq is None else f'{tq:.2f}':>8}"
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(
        out / "mjx_diagnose.json",
        dict(environment=environment(), seed=args.seed, scenario=args.scenario, rows=rows),
    )
    np.savez(out / "mjx_diagnose.npz", time=t, trials=np.asarray(idx), **series)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
