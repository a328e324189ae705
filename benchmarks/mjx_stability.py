"""Why the MJX plant's servos damp the measured joint velocity only.

Runs the rotational scenario on the MJX plant for a few trials twice: with
the commanded joint velocity fed forward through the servos' velocity
actuators (``velocity_feedforward=1``) and without (``0``, the default), and
records every control step: the largest joint speed, the wrist force, the
weld's constraint violation and θ_k. Writes a figure and JSON under
``results/bench/``.

With feedforward, a commanded joint velocity is an instantaneous wrench
D q̇ against the rigid object (D: the servos' damping seen at the wrist);
the torque PI of eq. (17) (α_τ = 0.5) feeds that wrench straight back into
the command, a sampled loop of gain ≈ α_τ·D that exceeds 1 in some grasps.

    python -m benchmarks.mjx_stability --trials 1,15,22,35 --horizon 30
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import environment, write_json
from jaxident import controller, metrics
from jaxident.jaxconfig import enable_compilation_cache
from jaxident.plants.mjx import MJXPlant
from jaxident.scenarios import get_scenario
from jaxident.trials import sample_trials
from jaxident.types import paper_gains


def traces(plant: MJXPlant, trials, scenario, seconds: float):
    """Per control step: max |q̇|, ‖f‖ (surface sensor), weld error, θ_k (trials × steps)."""
    gains = paper_gains()
    n = round(seconds / plant.dt)

    def one(trial):
        ps = plant.reset(trial)
        cs = controller.init(plant.measure(ps), trial.init)

        def body(carry, _):
            ps, cs = carry
            meas = plant.measure(ps)
            err = metrics.errors(plant.truth(ps), cs, meas)
            cs, qdot = controller.step(gains, cs, meas, scenario, plant.dt)
            ps = plant.step(ps, qdot)
            rec = (
                jnp.max(jnp.abs(qdot)),
                jnp.linalg.norm(meas.f[0]),
                plant.weld_error(ps),
                err["theta_k"],
            )
            return (ps, cs), rec

        _, rec = jax.lax.scan(body, (ps, cs), None, length=n)
        return rec

    with jax.default_matmul_precision("highest"):
        out = jax.jit(jax.vmap(one))(trials)
    return [np.asarray(x) for x in out]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", default="1,15,22,35", help="indices among the 40 of --seed")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=float, default=30.0)
    p.add_argument("--out", default="results/bench")
    args = p.parse_args(argv)
    enable_compilation_cache()
    idx = np.asarray([int(i) for i in args.trials.split(",")])
    sc = get_scenario("rotational")
    base = MJXPlant.create()
    all_trials = sample_trials(args.seed, 40, base.trial_ranges(), 0.15, estimate_k=True)
    trials = jax.tree_util.tree_map(lambda x: x[idx], all_trials)
    t = np.arange(round(args.horizon / base.dt)) * base.dt
    runs = {}
    for ff in (1.0, 0.0):
        plant = MJXPlant.create(velocity_feedforward=ff)
        qd, f, weld, th = traces(plant, trials, sc, args.horizon)
        runs[ff] = dict(qdot=qd, force=f, weld=weld, theta_k=th)
    rows = []
    for ff, r in runs.items():
        for j, i in enumerate(idx):
            fin = np.isfinite(r["qdot"][j]) & (r["qdot"][j] < 1e3)
            onset = np.nonzero(r["qdot"][j] > 1.0)[0]
            rows.append(
                dict(
                    velocity_feedforward=ff,
                    trial=int(i),
                    finite=bool(np.isfinite(r["theta_k"][j]).all()),
                    qdot_max=float(np.nanmax(np.where(fin, r["qdot"][j], np.nan))),
                    first_qdot_above_1_s=float(t[onset[0]]) if onset.size else None,
                    weld_error_max_m=float(np.nanmax(r["weld"][j])),
                    theta_k_25s=float(r["theta_k"][j, round(25.0 / base.dt)])
                    if args.horizon > 25
                    else None,
                )
            )
    print(f"{'ff':>4} {'trial':>5} {'finite':>6} {'max|q̇|':>10} {'onset[s]':>9} {'weld[m]':>9}")
    for r in rows:
        onset = r["first_qdot_above_1_s"]
        print(
            f"{r['velocity_feedforward']:>4g} {r['trial']:>5} {str(r['finite']):>6} "
            f"{r['qdot_max']:>10.3g} {'—' if onset is None else f'{onset:.2f}':>9} "
            f"{r['weld_error_max_m']:>9.2g}"
        )
    out = Path(args.out)
    write_json(
        out / "mjx_stability.json", dict(environment=environment(), seed=args.seed, rows=rows)
    )
    _plot(out / "mjx_stability.png", t, idx, runs)
    print(f"wrote {out / 'mjx_stability.png'}")
    return 0


def _plot(path, t, idx, runs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fields = [
        ("qdot", r"max $|\dot q|$ [rad/s]", "log"),
        ("force", r"$\|f\|$ surface sensor [N]", "log"),
        ("weld", "weld violation [m]", "log"),
        ("theta_k", r"$\theta_k$ [rad]", "linear"),
    ]
    fig, axes = plt.subplots(len(fields), 2, figsize=(10, 8), sharex=True)
    for col, ff in enumerate((1.0, 0.0)):
        for row, (key, label, scale) in enumerate(fields):
            ax = axes[row, col]
            for j, i in enumerate(idx):
                y = np.clip(runs[ff][key][j], 1e-9, 1e6)
                ax.plot(t, y, lw=0.7, label=f"trial {i}")
            ax.set_yscale(scale)
            if col == 0:
                ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0, col].set_title(f"velocity feedforward = {ff:g}")
    axes[0, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
