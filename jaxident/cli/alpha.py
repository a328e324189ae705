"""``jaxident alpha``: sweep the ECTS linking number α (eq. (10)) and plot against it."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from jaxident.cli import options
from jaxident.cli.options import positive_int


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``alpha`` to the ``jaxident`` subcommands."""
    from jaxident import alpha_study

    p = subparsers.add_parser(
        "alpha",
        help="sweep the ECTS linking number α and plot error and joint speed against it",
        description=alpha_study.__doc__.splitlines()[0],
    )
    options.add_plant(p, "mjx")
    options.add_robot(p)
    options.add_loop(p)
    options.add_observation(p)
    options.add_limit_stop(p)
    options.add_physics(p)
    p.add_argument("--scenario", default="simultaneous")
    p.add_argument("--points", type=positive_int, default=11, help="α grid size on [0, 1]")
    p.add_argument("--trials", type=positive_int, default=64, help="trials per α")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=float, default=30.0)
    p.add_argument("--gains", default=None, help=options.GAINS_HELP)
    p.add_argument("--tuned", default=None, help="gains (a tuned.json or a preset) whose α to add")
    p.add_argument("--out", type=Path, default=Path("results"))
    p.set_defaults(run=run)
    return p


def run(args) -> int:
    """Run ``jaxident alpha`` with parsed arguments."""
    import numpy as np

    from jaxident import validation
    from jaxident.alpha_study import alpha_sweep, plot
    from jaxident.jaxconfig import enable_compilation_cache
    from jaxident.plants.factory import make_plant
    from jaxident.rollout import Horizon
    from jaxident.scenarios import get_scenario
    from jaxident.trials import checked_trials

    gains = options.gains_file(args.gains, "--gains")
    tuned_gains = options.gains_file(args.tuned, "--tuned") if args.tuned is not None else None
    out = options.output_dir(args.out, "--out")
    enable_compilation_cache()
    loop = options.resolve_loop(args.loop, args.gains)
    args.observation = options.resolve_observation(args.observation, args.plant, loop)
    args.limit_stop = options.resolve_limit_stop(args.limit_stop, args.plant, loop)
    sc = get_scenario(args.scenario).with_loop(loop, args.max_force)
    sc = sc.with_observation(args.observation).with_limit_stop(args.limit_stop)
    robot = options.robot_file(args.robot)
    plant, ranges = make_plant(
        args.plant, None, 1, robot, args.rod_site, args.surface_site, physics=args.physics
    )
    validation.check_gains(gains)
    trials, rejected = checked_trials(plant, ranges, sc, args.seed, args.trials)
    options.report_rejected(sc.name, rejected)
    grid_alphas = np.linspace(0.0, 1.0, args.points).tolist()
    tuned_alpha = float(tuned_gains.alpha) if tuned_gains is not None else None
    alphas = grid_alphas + ([tuned_alpha] if tuned_alpha is not None else [])
    horizon = Horizon(seconds=args.horizon, record_hz=10.0)
    t0 = time.perf_counter()
    res = alpha_sweep(plant, sc, trials, alphas, gains, horizon)
    wall = time.perf_counter() - t0
    grid = {a: res[a] for a in grid_alphas}
    tuned = {tuned_alpha: res[tuned_alpha]} if tuned_alpha is not None else None
    payload = dict(
        plant=args.plant,
        scenario=sc.name,
        physics=args.physics,
        observation=args.observation,
        limit_stop=args.limit_stop,
        trials_per_alpha=args.trials,
        seed=args.seed,
        horizon_s=args.horizon,
        wall_s=wall,
        sweep={f"{a:.6g}": r for a, r in grid.items()},
        tuned={f"{a:.6g}": r for a, r in (tuned or {}).items()},
    )
    (out / "alpha_sweep.json").write_text(json.dumps(payload, indent=2))
    title = f"{sc.name}, {args.plant} plant, {args.trials} trials per α"
    plot(out / "alpha_sweep.png", sc, grid, tuned, title)
    for a, r in sorted(res.items()):
        vals = "  ".join(f"{k} {v:.4g}" for k, v in r.items() if v is not None)
        print(f"α {a:.3f}{' (tuned)' if a == tuned_alpha else ''}: {vals}")
    print(f"{wall:.1f} s; wrote {out}/alpha_sweep.json and {out}/alpha_sweep.png")
    return 0
