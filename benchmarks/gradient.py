"""Cost of the tuning gradient: forward versus forward+backward, with and without checkpointing.

python -m benchmarks.gradient --plant analytic --batch 8 --horizon 2
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp

import jaxident as ji
from benchmarks import common, step_profile
from jaxident.cli import make_plant


def make_loss(plant, sc, h, checkpoint: bool):
    def loss(gains, trials):
        tr = jax.vmap(lambda t: ji.rollout(plant, gains, t, sc, h, checkpoint=checkpoint))(trials)
        return jnp.mean(tr.theta_t + tr.theta_k + tr.pc_error)

    return loss


def bench(plant_name: str, batch: int, horizon_s: float, scenario: str, repeats: int):
    plant, ranges = make_plant(plant_name, None, 1)
    sc, h = ji.get_scenario(scenario), ji.Horizon(horizon_s)
    gains = ji.paper_gains()
    trials = ji.sample_trials(0, batch, ranges)
    rows = []
    for checkpoint in (True, False):
        loss = make_loss(plant, sc, h, checkpoint)
        fwd, c_fwd = common.compile_fn(loss, gains, trials)
        bwd, c_bwd = common.compile_fn(jax.value_and_grad(loss), gains, trials)
        n_steps = round(horizon_s / plant.dt)
        k_f, k_b = (_kernels_per_step(c, n_steps) for c in (fwd, bwd))
        t_f = common.time_call(fwd, gains, trials, repeats=repeats)["median_s"]
        t_b = common.time_call(bwd, gains, trials, repeats=repeats)["median_s"]
        rows.append(
            {
                "plant": plant_name,
                "batch": batch,
                "horizon_s": horizon_s,
                "checkpoint": checkpoint,
                "compile_fwd_s": c_fwd,
                "compile_fwd_bwd_s": c_bwd,
                "fwd_s": t_f,
                "fwd_bwd_s": t_b,
                "ratio": t_b / t_f,
                "kernels_per_step_fwd": sum(k_f.values()),
                "kernels_per_step_fwd_bwd": sum(k_b.values()),
                "kernels_by_kind_fwd_bwd": k_b,
                "fwd_bytes": common.compiled_memory_bytes(fwd),
                "fwd_bwd_bytes": common.compiled_memory_bytes(bwd),
            }
        )
        print(rows[-1])
    return rows


def _kernels_per_step(compiled, n_steps: int) -> dict:
    """Kernel launches of a whole call by kind (optimized HLO), per control step."""
    comps, entry = step_profile.parse_hlo(compiled.as_text())
    kinds = step_profile.kernel_kinds(comps, entry)
    return {k: round(v / n_steps, 2) for k, v in kinds.most_common()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--plant", default="analytic", choices=["analytic", "mjx"])
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--horizon", type=float, default=2.0)
    p.add_argument("--scenario", default="simultaneous")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", type=Path, default=Path("results/bench"))
    a = p.parse_args(argv)
    rows = bench(a.plant, a.batch, a.horizon, a.scenario, a.repeats)
    cols = ["checkpoint", "fwd_s", "fwd_bwd_s", "ratio", "fwd_bwd_bytes"]
    common.print_table(rows, cols + ["kernels_per_step_fwd", "kernels_per_step_fwd_bwd"])
    common.write_json(
        a.out / f"gradient_{a.plant}.json", {"env": common.environment(), "rows": rows}
    )
    return rows


if __name__ == "__main__":
    jax.config.update("jax_compilation_cache_dir", str(Path(".jax_cache").absolute()))
    main()
