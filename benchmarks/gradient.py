"""Cost of the tuning gradient: forward versus forward+backward, with and without checkpointing.

python -m benchmarks.gradient --plant analytic --batch 8 --horizon 2
python -m benchmarks.gradient --plant analytic --batch 4096 --one-step

``--one-step`` times a single control step and its parts (vmapped, no scan,
no checkpointing) and their gradients: the cost of the transposed step by
itself, without the rollout's loop and residual stacking.
"""

from __future__ import annotations

import argparse
import gzip
import itertools
from pathlib import Path

import jax
import jax.numpy as jnp

import jaxident as ji
from benchmarks import common, step_profile
from jaxident import controller, ects, jaxconfig, kalman
from jaxident.plants.factory import make_plant
from jaxident.rollout import CHECKPOINTS


def make_loss(plant, sc, h, checkpoint: str):
    def loss(gains, trials):
        tr = jax.vmap(lambda t: ji.rollout(plant, gains, t, sc, h, checkpoint=checkpoint))(trials)
        return jnp.mean(tr.theta_t + tr.theta_k + tr.pc_error)

    return loss


def bench(
    plant_name: str,
    batches: list[int],
    horizon_s: float,
    scenario: str,
    repeats: int,
    checkpoints=CHECKPOINTS,
    hlo_dir: Path | None = None,
    save=None,
):
    """One row per (batch, checkpoint mode); ``save(rows)`` after each."""
    plant, ranges = make_plant(plant_name, None, 1)
    sc, h = ji.get_scenario(scenario), ji.Horizon(horizon_s)
    gains = ji.paper_gains()
    rows = []
    if hlo_dir is not None:
        hlo_dir.mkdir(parents=True, exist_ok=True)
    for batch, checkpoint in itertools.product(batches, checkpoints):
        trials = ji.sample_trials(0, batch, ranges)
        loss = make_loss(plant, sc, h, checkpoint)
        n_steps = round(horizon_s / plant.dt)
        row, (fwd, bwd) = _fwd_vs_grad(
            loss, jax.value_and_grad(loss), (gains, trials), repeats, n_steps
        )
        if hlo_dir is not None:
            for part, c in (("fwd", fwd), ("fwd_bwd", bwd)):
                path = hlo_dir / f"{plant_name}_{batch}_{checkpoint}_{part}.hlo.gz"
                path.write_bytes(gzip.compress(c.as_text().encode()))
        meta = {"plant": plant_name, "batch": batch, "horizon_s": horizon_s}
        rows.append({**meta, "checkpoint": checkpoint, **row})
        top = ", ".join(f"{k} {v:g}" for k, v in list(row["kernels_by_kind_fwd_bwd"].items())[:6])
        print(
            f"batch {batch}, checkpoint {checkpoint}: fwd {row['fwd_s']:.3g} s, "
            f"fwd+bwd {row['fwd_bwd_s']:.3g} s (x{row['ratio']:.1f}); "
            f"kernels/step {row['kernels_per_step_fwd']:g} / {row['kernels_per_step_fwd_bwd']:g} "
            f"({top})"
        )
        if save:
            save(rows)
    return rows


def one_step(plant_name: str, batches: list[int], scenario: str, repeats: int, save=None):
    """Forward and gradient of one vmapped control step and of its parts, per batch size.

    Parts: the whole step; the plant's measurement; the controller; the
    plant's integration; and, inside the controller, the Kalman filter step
    (12)-(13) and the ECTS step (10)-(11). Each gradient is taken with
    respect to the gains and every floating input.
    """
    plant, ranges = make_plant(plant_name, None, 1)
    sc, gains = ji.get_scenario(scenario), ji.paper_gains()
    dt = plant.dt

    def start(trial):
        ps = plant.reset(trial)
        return ps, controller.init(plant.measure(ps), trial.init)

    def whole(g, ps, cs):
        cs, qdot = controller.step(g, cs, plant.measure(ps), sc, dt)
        return plant.step(ps, qdot), cs

    def ctrl(g, ps, cs):
        return controller.step(g, cs, plant.measure(jax.lax.stop_gradient(ps)), sc, dt)

    def kalman_step(g, ps, cs):
        m = plant.measure(jax.lax.stop_gradient(ps))
        pos = controller.sensor_positions(m)
        return kalman.filter_step(cs.p_hat, cs.P, m.p1, m.v1, m.f, m.tau, pos, g.Q, g.R, dt)

    def ects_step(g, ps, cs):
        m = plant.measure(jax.lax.stop_gradient(ps))
        v_E = jnp.ones(12, m.q.dtype)
        r1, r2 = cs.p_hat - m.p1, cs.p_hat - m.p2
        return ects.ects_step(
            g.alpha, g.damping, g.null_gain, r1, r2, m.J, v_E, m.q, m.q_lo, m.q_hi
        )

    parts = {
        "step": whole,
        "measure": lambda g, ps, cs: plant.measure(ps),
        "controller": ctrl,
        "plant": lambda g, ps, cs: plant.step(ps, jnp.zeros_like(plant.measure(ps).q)),
        "kalman": kalman_step,
        "ects": ects_step,
    }
    rows = []
    for batch, (part, f) in itertools.product(batches, parts.items()):
        ps, cs = jax.jit(jax.vmap(start))(ji.sample_trials(0, batch, ranges))

        def total(g, ps, cs, f=f):
            out = jax.vmap(f, in_axes=(None, 0, 0))(g, ps, cs)
            leaves = jax.tree_util.tree_leaves(out)
            return sum(jnp.sum(x) for x in leaves if jnp.issubdtype(x.dtype, jnp.floating))

        grad = jax.grad(total, argnums=(0, 1, 2), allow_int=True)
        row, _ = _fwd_vs_grad(total, grad, (gains, ps, cs), repeats, 1)
        rows.append({"plant": plant_name, "batch": batch, "part": part, **row})
        t_f, t_b = row["fwd_s"], row["fwd_bwd_s"]
        print(f"batch {batch}, {part}: {t_f * 1e3:.3g} ms, its gradient {t_b * 1e3:.3g} ms")
        if save:
            save(rows)
    return rows


def _fwd_vs_grad(fwd_fn, grad_fn, args, repeats: int, n_steps: int):
    """Compile, time and count kernels (per control step) of a function and of its gradient."""
    (fwd, c_f), (bwd, c_b) = (common.compile_fn(fn, *args) for fn in (fwd_fn, grad_fn))
    k_f, k_b = (_kernels_per_step(c, n_steps) for c in (fwd, bwd))
    t_f = common.time_call(fwd, *args, repeats=repeats)["median_s"]
    t_b = common.time_call(bwd, *args, repeats=repeats)["median_s"]
    row = {
        "compile_fwd_s": c_f,
        "compile_fwd_bwd_s": c_b,
        "fwd_s": t_f,
        "fwd_bwd_s": t_b,
        "ratio": t_b / t_f,
        "kernels_per_step_fwd": sum(k_f.values()),
        "kernels_per_step_fwd_bwd": sum(k_b.values()),
        "kernels_by_kind_fwd": k_f,
        "kernels_by_kind_fwd_bwd": k_b,
        "fwd_bytes": common.compiled_memory_bytes(fwd),
        "fwd_bwd_bytes": common.compiled_memory_bytes(bwd),
    }
    return row, (fwd, bwd)


def _kernels_per_step(compiled, n_steps: int) -> dict:
    """Kernel launches of a whole call by kind (optimized HLO), per control step."""
    comps, entry, roots = step_profile.parse_hlo(compiled.as_text())
    kinds = step_profile.kernel_kinds(comps, entry, roots)
    return {k: round(v / n_steps, 2) for k, v in kinds.most_common()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--plant", default="analytic", choices=["analytic", "mjx"])
    p.add_argument("--batch", default="8", help="comma-separated batch sizes")
    p.add_argument("--horizon", type=float, default=2.0)
    p.add_argument("--scenario", default="simultaneous")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument(
        "--checkpoint",
        default=",".join(CHECKPOINTS),
        help="comma-separated rematerialisation modes of the rollout (default: all)",
    )
    p.add_argument("--out", type=Path, default=Path("results/bench"))
    p.add_argument("--hlo", type=Path, help="also write each optimized HLO module here (gzip)")
    p.add_argument("--one-step", action="store_true", help="one control step and its gradient")
    a = p.parse_args(argv)
    modes = a.checkpoint.split(",")
    if not set(modes) <= set(CHECKPOINTS):
        p.error(f"--checkpoint: each of {modes} must be one of {', '.join(CHECKPOINTS)}")
    batches = [int(b) for b in a.batch.split(",")]
    name = f"gradient_{'one_step_' if a.one_step else ''}{a.plant}.json"
    env, path = common.environment(), a.out / name

    def save(rows):
        common.write_json(path, {"env": env, "rows": rows}, quiet=True)

    if a.one_step:
        rows = one_step(a.plant, batches, a.scenario, a.repeats, save)
        cols = ["batch", "part", "fwd_s", "fwd_bwd_s", "ratio"]
        cols += ["kernels_per_step_fwd", "kernels_per_step_fwd_bwd"]
        common.print_table(rows, cols)
        print(f"wrote {path}")
        return rows

    rows = bench(a.plant, batches, a.horizon, a.scenario, a.repeats, modes, a.hlo, save)
    cols = ["batch", "checkpoint", "fwd_s", "fwd_bwd_s", "ratio", "fwd_bwd_bytes"]
    common.print_table(rows, cols + ["kernels_per_step_fwd", "kernels_per_step_fwd_bwd"])
    print(f"wrote {path}")
    return rows


if __name__ == "__main__":
    jaxconfig.enable_compilation_cache(str(Path(".jax_cache").absolute()), None)
    main()
