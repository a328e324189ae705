"""How the Coulomb friction along t bounds t̂ (docs/TUNING.md, the MJX held-out table).

    python -m jaxident.studies.friction --plant mjx --trials 8 --out results/friction

The held-out trials of `jaxident.studies.preset.HELDOUT` (its seed,
``--physics wide``, its first initial error) of one scenario that moves along
t (``--scenario``, translational by default), run again with the Coulomb
friction along t fixed at each of ``--friction`` [N] — every other draw (grasp,
object, the other physics) the same — with the paper's gains (default loop)
and the shipped preset (its loop), each with the plant's observation model.
Writes ``friction.json``: per gain set and friction, the mean θ_t at
`TIMES_S` and the mean over trials of the peak ‖f‖, and whether every trial
stayed finite. A t̂ that friction biases shows as a θ_t that stops falling,
or rises, as the friction grows.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from jaxident import runner
from jaxident.gains_io import load_preset, loop_for
from jaxident.jsonfile import write_final, write_json
from jaxident.plants.factory import make_plant, plant_scenario
from jaxident.report import report_index
from jaxident.rollout import Horizon
from jaxident.studies.preset import HELDOUT, mean_peak_force
from jaxident.trials import checked_trials

TIMES_S = (5.0, 10.0, 15.0, 20.0, 22.5, 25.0, 27.5, 30.0)
GAINS = ("paper", "tuned")


def friction_trials(plant, ranges, scenario, frictions, n: int, settings: dict = HELDOUT):
    """The held-out draw of ``n`` trials once per friction along t, all else equal.

    Returns:
      [trials per friction], each a `TrialParams` batch whose
      ``physics.friction_t`` is that friction in every trial.
    """
    out = []
    for f in frictions:
        fixed = dataclasses.replace(ranges, physics=ranges.physics.replace(friction_t=float(f)))
        trials, _ = checked_trials(
            plant, fixed, scenario, settings["seed"], n, settings["initial_errors"][0]
        )
        out.append(trials)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plant", default="mjx", choices=["analytic", "mjx"])
    p.add_argument("--scenario", default="translational", choices=["translational", "simultaneous"])
    p.add_argument("--trials", type=int, default=8)
    p.add_argument("--friction", default="0,3,6", help="comma-separated frictions along t [N]")
    p.add_argument("--horizon", type=float, default=HELDOUT["horizon_s"])
    p.add_argument("--out", type=Path, default=Path("results/friction"))
    args = p.parse_args(argv)
    try:
        frictions = [float(f) for f in args.friction.split(",")]
    except ValueError:
        frictions = [np.nan]
    if any(not np.isfinite(f) or f < 0 for f in frictions):
        raise SystemExit(
            f"--friction: need comma-separated finite values >= 0 [N], got {args.friction!r}"
        )
    times = [s for s in TIMES_S if s <= args.horizon]
    args.out.mkdir(parents=True, exist_ok=True)
    plant, ranges = make_plant(args.plant, physics=HELDOUT["physics"])
    base = plant_scenario(args.plant, args.scenario)
    draws = friction_trials(plant, ranges, base, frictions, args.trials)
    result = {
        "plant": args.plant,
        "scenario": args.scenario,
        "trials": args.trials,
        "seed": HELDOUT["seed"],
        "physics": HELDOUT["physics"],
        "initial_error": HELDOUT["initial_errors"][0],
        "limit_stop": base.limit_stop,
        "frictions": frictions,
        "times_s": times,
        "gains": {},
    }
    t_all = time.perf_counter()
    for name in GAINS:
        gains, _ = load_preset(name)
        sc = plant_scenario(args.plant, args.scenario, loop_for(name))
        results, wall = runner.run_scenarios(
            plant, gains, [(sc, d) for d in draws], Horizon(args.horizon)
        )
        rows = {}
        for f, (trace, finite) in zip(frictions, results, strict=True):
            finite = np.asarray(finite)
            theta = np.asarray(trace.theta_t)[finite]
            rows[f"{f:g}"] = {
                "theta_t": [float(theta[:, report_index(trace, s)].mean()) for s in times],
                "force_peak": mean_peak_force(trace, finite),
                "finite": int(finite.sum()),
            }
        result["gains"][name] = {
            "loop": sc.loop,
            "observation": sc.observation,  # the plant's for that loop
            "wall_s": wall,
            "rows": rows,
        }
        print(name, json.dumps(rows), flush=True)
        write_json(args.out / "friction.json", result)  # each gain set as it ends
    write_final(args.out / "friction.json", result, t_all)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
