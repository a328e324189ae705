"""Timing of the MuJoCo-C baselines against the JAX MJX rollout.

    python -m benchmarks.mujoco_c --batch 1,8,40 --horizon 1 [--threads N]

The baselines themselves (`jaxident.testing.mujoco_c`: the MJX plant written
out for MuJoCo C, driven by the NumPy controller of
`jaxident.testing.numpy_ref`) are what the tests compare the JAX rollout
with; this module only times them:

- ``batch``: all trials in one `mujoco.batch.Batch` (`BatchPlant`).
- ``loop``: the trials one after another, each with its own ``MjModel`` /
  ``MjData`` (`LoopPlant`).

Both count one "controlled step" as one control period of one trial (2 physics
steps), as `benchmarks.closed_loop` does, and the table also gives the JAX MJX
rollout (`benchmarks.closed_loop.bench`) on the same trials and machine. The
JAX rollout's wall time includes its reset (IK and settle steps); the
``*_incl_reset`` columns of the baselines add their settle time (the IK stays
outside) so that the ratio compares like with like.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from jaxident import jaxconfig
from jaxident.testing.mujoco_c import (
    BatchPlant,
    LoopPlant,
    gains_dict,
    run_batch,
    run_loop,
    scenario_dict,
    solve_ik,
)


def bench(batches, horizon_s, scenario_name, threads, baselines, jax_repeats, loop_max):
    import jaxident as ji
    from jaxident.plants.factory import make_plant

    plant, ranges = make_plant("mjx", None, 1)
    sc = ji.get_scenario(scenario_name)
    scd = scenario_dict(sc)
    gains = gains_dict(ji.paper_gains())  # the JAX benchmark's gains, cast to float64
    n_steps = round(horizon_s / plant.dt)
    rows = []
    for b in batches:
        trials = ji.sample_trials(0, b, ranges)  # as benchmarks.closed_loop.bench
        q_ik, _ = solve_ik(plant, trials)  # setup, not timed
        for name in baselines:
            t0 = time.perf_counter()
            if name == "batch":
                p = BatchPlant(plant, trials, noise_seed=0, nthread=threads, q_ik=q_ik)
                setup = time.perf_counter() - t0
                _, t_settle, t_loop = run_batch(p, gains, scd, horizon_s)
                nthread, ran = p.b.nthread, b
            else:
                p = LoopPlant(plant, trials, noise_seed=0, q_ik=q_ik)
                setup = time.perf_counter() - t0
                ran = b if loop_max is None else min(b, loop_max)
                _, t_settle, t_loop = run_loop(p, gains, scd, horizon_s, trials=range(ran))
                nthread = 1
            rows.append(
                {
                    "baseline": name,
                    "batch": b,
                    "trials_timed": ran,
                    "threads": nthread,
                    "horizon_s": horizon_s,
                    "control_hz": 1.0 / plant.dt,
                    "setup_s": setup,
                    "settle_s": t_settle * b / ran,
                    "run_s": t_loop * b / ran,
                    "steps_per_s": ran * n_steps / t_loop,
                    "physics_steps_per_s": ran * n_steps * plant.substeps / t_loop,
                    "us_per_step": 1e6 * t_loop * b / ran / n_steps,
                    "trial_sim_s_per_s": ran * horizon_s / t_loop,
                    "steps_per_s_incl_reset": ran * n_steps / (t_loop + t_settle),
                }
            )
            print(
                f"{name} batch {b}: {rows[-1]['steps_per_s']:.3g} steps/s "
                f"({rows[-1]['steps_per_s_incl_reset']:.3g} with the settle steps)"
            )
    if jax_repeats > 0:
        from benchmarks import closed_loop as jcl

        for r in jcl.bench("mjx", batches, horizon_s, scenario_name, jax_repeats):
            r = dict(r, baseline="jax_mjx", threads=None, trials_timed=r["batch"])
            r["steps_per_s_incl_reset"] = r["steps_per_s"]  # its run includes reset
            rows.append(r)
    for r in rows:
        if r["baseline"] == "jax_mjx":
            continue
        jr = [x for x in rows if x["baseline"] == "jax_mjx" and x["batch"] == r["batch"]]
        if jr:
            r["jax_over_c"] = jr[0]["steps_per_s_incl_reset"] / r["steps_per_s_incl_reset"]
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--batch", default="1,8,40")
    p.add_argument("--horizon", type=float, default=1.0)
    p.add_argument("--scenario", default="simultaneous")
    p.add_argument("--threads", type=int, default=0, help="mujoco.batch threads (0: all CPUs)")
    p.add_argument("--baselines", default="batch,loop")
    p.add_argument(
        "--jax-repeats", type=int, default=3, help="timed JAX MJX calls per batch (0: skip JAX)"
    )
    p.add_argument(
        "--loop-max",
        type=int,
        default=None,
        help="time the per-trial loop on at most this many trials and scale",
    )
    p.add_argument("--out", type=Path, default=Path("results/bench"))
    a = p.parse_args(argv)
    from benchmarks import common

    baselines = [x for x in a.baselines.split(",") if x]
    bad = set(baselines) - {"batch", "loop"}
    if bad:
        p.error(f"unknown baselines {sorted(bad)}; choose from batch, loop")
    rows = bench(
        [int(x) for x in a.batch.split(",")],
        a.horizon,
        a.scenario,
        a.threads,
        baselines,
        a.jax_repeats,
        a.loop_max,
    )
    common.print_table(
        rows,
        [
            "baseline",
            "batch",
            "threads",
            "run_s",
            "steps_per_s",
            "trial_sim_s_per_s",
            "steps_per_s_incl_reset",
            "jax_over_c",
        ],
    )
    env = common.environment()
    env["jax_device"] = env["device"]  # where the JAX MJX rows ran
    env["device"] = "cpu"  # the baselines run on the host CPU
    env["numpy"] = np.__version__
    common.write_json(
        a.out / "mujoco_c.json",
        {"env": env, "scenario": a.scenario, "rows": rows},
    )
    series = {}
    for name in dict.fromkeys(r["baseline"] for r in rows):
        rs = [r for r in rows if r["baseline"] == name]
        series[name] = ([r["batch"] for r in rs], [r["steps_per_s"] for r in rs])
    if rows:
        common.plot_throughput(a.out / "mujoco_c.png", series, "controlled steps / s")
    return rows


if __name__ == "__main__":
    jaxconfig.enable_compilation_cache(str(Path(".jax_cache").absolute()), None)
    main()
