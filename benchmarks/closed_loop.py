"""Throughput of the batched closed loop against batch size.

    python -m benchmarks.closed_loop --plant analytic --batch 1,64,1024 --horizon 1

Reports compile time apart from run time, controlled steps/s (trials × control
steps per wall-second) and trial·simulated-seconds per wall-second.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jaxident as ji
from benchmarks import common
from jaxident import jaxconfig, runner
from jaxident.plants.factory import make_plant


def bench(
    plant_name: str,
    batches: list[int],
    horizon_s: float,
    scenario: str,
    repeats: int,
    compile_only: bool = False,
    save=None,
):
    """One row per batch size; ``save(rows)`` is called after each (a killed
    sweep keeps the rows it finished)."""
    plant, ranges = make_plant(plant_name, None, 1)
    sc = ji.get_scenario(scenario)
    h = ji.Horizon(horizon_s)
    gains = ji.paper_gains()
    fn = runner.batched_rollout(plant, sc, h)
    n_steps = round(horizon_s / plant.dt)
    rows = []
    for b in batches:
        trials = ji.sample_trials(0, b, ranges)
        try:
            compiled, t_compile = common.compile_fn(fn, gains, trials)
            if compile_only:
                rows.append({"plant": plant_name, "batch": b, "compile_s": t_compile})
                print(f"batch {b}: compiled in {t_compile:.1f} s")
                if save:
                    save(rows)
                continue
            timing = common.time_call(compiled, gains, trials, repeats=repeats)
        except Exception as e:  # out of memory at large batches
            print(f"batch {b}: failed ({type(e).__name__}: {str(e)[:120]})")
            break
        t = timing["median_s"]
        rows.append(
            {
                "plant": plant_name,
                "batch": b,
                "horizon_s": horizon_s,
                "control_hz": 1.0 / plant.dt,
                "compile_s": t_compile,
                "run_s": t,
                "steps_per_s": b * n_steps / t,
                "us_per_step": 1e6 * t / n_steps,
                "trial_sim_s_per_s": b * horizon_s / t,
                "planned_bytes": common.compiled_memory_bytes(compiled),
                "peak_bytes": common.peak_memory_bytes(),
            }
        )
        print(f"batch {b}: {rows[-1]['steps_per_s']:.3g} steps/s (compile {t_compile:.1f} s)")
        if save:
            save(rows)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--plant", default="analytic", choices=["analytic", "mjx"])
    p.add_argument("--batch", default="1,8,64,512,4096")
    p.add_argument("--horizon", type=float, default=1.0)
    p.add_argument("--scenario", default="simultaneous")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", type=Path, default=Path("results/bench"))
    p.add_argument(
        "--compile-only",
        action="store_true",
        help="compile into the persistent cache and stop (run one process per batch "
        "size in parallel, then time them all with the cache warm)",
    )
    a = p.parse_args(argv)
    batches = [int(x) for x in a.batch.split(",")]
    env = common.environment()
    if a.compile_only:
        path = a.out / f"compile_{a.plant}_{'_'.join(map(str, batches))}.json"
    else:
        path = a.out / f"closed_loop_{a.plant}.json"

    def save(rows):
        common.write_json(path, {"env": env, "rows": rows}, quiet=True)

    rows = bench(a.plant, batches, a.horizon, a.scenario, a.repeats, a.compile_only, save)
    print(f"wrote {path}")
    if a.compile_only:
        return rows
    common.print_table(rows, ["batch", "compile_s", "run_s", "steps_per_s", "trial_sim_s_per_s"])
    if rows:
        series = common.throughput_series([{"env": env, "rows": rows}])
        common.plot_throughput(path.with_suffix(".png"), series, "controlled steps / s")
    return rows


if __name__ == "__main__":
    jaxconfig.enable_compilation_cache(str(Path(".jax_cache").absolute()), None)
    main()
