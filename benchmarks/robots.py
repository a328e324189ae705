"""Two robots through the scene builder: assembly time and closed-loop speed.

    python -m benchmarks.robots --batch 8 --horizon 1 --out results/robots.json

For the packaged PR2-like robot (7 + 7 joints, its nominal grasp given) and
the test robot ``tests/robots/six_dof_pair.xml`` (6 + 6 joints on separate
pedestals, its nominal grasp searched): the wall time of scene assembly
(+ nominal-grasp search) and plant creation, and the controlled steps/s
(trials × control steps per wall-second) of the MJX closed loop at the same
batch, compile time apart. The issue's targets: assembly + search < 30 s on
2 CPU cores; the second robot within 1.5× of the PR2-like one's steps/s.
"""

from __future__ import annotations

import argparse
import pathlib
import time

import jaxident as ji
from benchmarks import common
from jaxident import runner
from jaxident.plants import scene
from jaxident.plants.mjx import MJXPlant

TEST_ROBOT = pathlib.Path(__file__).resolve().parents[1] / "tests" / "robots" / "six_dof_pair.xml"
ROBOTS = {
    "pr2_like": dict(robot=None, rod_site=None, surface_site=None, scene_options={}),
    "six_dof_pair": dict(
        robot=TEST_ROBOT,
        rod_site="a_tcp",
        surface_site="b_tcp",
        scene_options=dict(rod_ft_site="a_flange", surface_ft_site="b_flange"),
    ),
}


def bench(name: str, batch: int, horizon_s: float, scenario: str, repeats: int) -> dict:
    cfg = ROBOTS[name]
    t0 = time.perf_counter()
    sc = scene.build(cfg["robot"], cfg["rod_site"], cfg["surface_site"], **cfg["scene_options"])
    t_scene = time.perf_counter() - t0
    plant = MJXPlant.create(sc.model)
    t_plant = time.perf_counter() - t0
    h = ji.Horizon(horizon_s)
    fn = runner.batched_rollout(plant, ji.get_scenario(scenario), h)
    trials = ji.sample_trials(0, batch, plant.trial_ranges())
    compiled, t_compile = common.compile_fn(fn, ji.paper_gains(), trials)
    timing = common.time_call(compiled, ji.paper_gains(), trials, repeats=repeats)
    n_steps = round(horizon_s / plant.dt)
    row = {
        "robot": name,
        "arm_joints": list(sc.ids.n_arm),
        "scene_s": t_scene,
        "scene_and_plant_s": t_plant,
        "batch": batch,
        "horizon_s": horizon_s,
        "compile_s": t_compile,
        "run_s": timing["median_s"],
        "steps_per_s": batch * n_steps / timing["median_s"],
    }
    print(
        f"{name}: scene {t_scene:.1f} s (+plant {t_plant - t_scene:.1f} s), "
        f"compile {t_compile:.1f} s, {row['steps_per_s']:.3g} steps/s at batch {batch}"
    )
    return row


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--horizon", type=float, default=1.0)
    p.add_argument("--scenario", default="simultaneous")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--robots", default=",".join(ROBOTS))
    p.add_argument("--out", type=pathlib.Path, default=None)
    args = p.parse_args(argv)
    rows = [
        bench(n, args.batch, args.horizon, args.scenario, args.repeats)
        for n in args.robots.split(",")
    ]
    if len(rows) == 2:
        ratio = rows[0]["steps_per_s"] / rows[1]["steps_per_s"]
        print(f"{rows[0]['robot']} / {rows[1]['robot']} steps/s: {ratio:.2f}")
    common.print_table(rows, ["robot", "arm_joints", "scene_s", "compile_s", "steps_per_s"])
    if args.out:
        common.write_json(args.out, {"env": common.environment(), "rows": rows})


if __name__ == "__main__":
    main()
