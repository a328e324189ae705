"""Soak test: the tails of N trials per scenario, with the trials that misbehave by index.

Draws ``N`` trials per scenario from ``--seed`` (MJX: trials the reset IK
cannot reach are left out and listed), runs each scenario in calls of
``--chunk`` trials, and prints per scenario the tail table of the final
errors (mean, p95, p99, max, p99/mean), the fraction of trials that end
worse than they started, the non-finite and joint-limit trials, and the
peak force and joint speed quantiles. Writes ``soak.json``, which also lists
per error the `WORST` trials behind its tail (index in the draw, final value).
A later run into the same ``--out`` with the same settings adds its scenarios
to that file (one scenario per call keeps the others); a run with other
settings is refused rather than overwrite it.

    python -m benchmarks.soak --plant mjx --trials 8192 --chunk 8192 --seed 424242
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

from benchmarks.common import environment, write_json
from jaxident import runner, stats
from jaxident.cli import options
from jaxident.gains_io import load_gains, loop_for
from jaxident.jaxconfig import enable_compilation_cache
from jaxident.physics import PHYSICS
from jaxident.plants.factory import make_plant
from jaxident.rollout import Horizon
from jaxident.scenarios import DEFAULT_LOOP, LOOPS, get_scenario
from jaxident.trials import sample_trials

WORST = 20  # trials listed per quantity in soak.json, largest final error first


def reachable(plant, trials, chunk: int = 4096) -> np.ndarray:
    """Mask of the trials the plant can run (`Plant.reachable`), in chunks."""
    n = jax.tree_util.tree_leaves(trials)[0].shape[0]
    parts = [
        plant.reachable(jax.tree_util.tree_map(lambda x, s=s: x[s : s + chunk], trials))
        for s in range(0, n, chunk)
    ]
    return np.concatenate(parts).astype(bool)


def tail_table(trace, finite, quantities) -> dict:
    """Final-error distributions, worse-than-start, non-finite and limit trials, peaks."""
    out = {}
    worse_any = np.zeros(finite.shape, bool)
    for name in quantities:
        x = np.asarray(getattr(trace, name))
        worse = ~(x[:, -1] <= x[:, 0])
        worse_any |= worse
        d = stats.distribution(x[:, -1]) or {k: float("nan") for k in ("mean", "p95", "p99", "max")}
        d["p99_over_mean"] = d["p99"] / d["mean"] if d["mean"] > 0 else None
        out[name] = {**d, "worse_than_start": float(np.mean(worse))}
        # The trials behind the tail, largest final value first (non-finite ones are listed apart).
        order = [i for i in np.argsort(-x[:, -1], kind="stable") if np.isfinite(x[i, -1])]
        out[name]["worst"] = [[int(i), float(x[i, -1])] for i in order[:WORST]]
    margin = np.asarray(trace.limit_margin).min(axis=1)
    out["worse_than_start_any"] = float(np.mean(worse_any))
    out["worse_than_start_trials"] = np.nonzero(worse_any)[0].tolist()[:50]
    out["non_finite_trials"] = np.nonzero(~finite)[0].tolist()
    out["limit_hit_trials"] = np.nonzero(~(margin >= stats.LIMIT_HIT_MARGIN))[0].tolist()
    out["min_limit_margin"] = float(np.nanmin(margin))
    out["peak_force"] = stats.distribution(np.asarray(trace.force_peak).max(axis=1))
    out["peak_qdot"] = stats.distribution(np.asarray(trace.qdot_peak).max(axis=1))
    return out


def earlier_rows(path: Path, settings: dict, names: list[str]) -> dict:
    """The scenarios an earlier run with the same settings wrote to ``path``, less
    those about to be rerun: a run that adds a scenario keeps the others.

    Raises:
      SystemExit: if ``path`` holds a run with other settings (it would be lost).
    """
    if not path.exists():
        return {}
    earlier = json.loads(path.read_text())
    differ = sorted(k for k, v in settings.items() if earlier.get(k) != v)
    if differ:
        raise SystemExit(
            f"{path} holds a soak with other settings ({', '.join(differ)}): "
            "pass another --out, or remove the file to replace it"
        )
    return {k: v for k, v in earlier.get("scenarios", {}).items() if k not in names}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plant", choices=["analytic", "mjx"], default="mjx")
    p.add_argument("--trials", type=int, default=1024)
    p.add_argument("--chunk", type=int, default=1024)
    p.add_argument("--seed", type=int, default=424242)
    p.add_argument("--scenarios", default="translational,rotational,simultaneous")
    p.add_argument("--horizon", type=float, default=30.0)
    p.add_argument("--initial-error", type=float, default=0.15)
    p.add_argument(
        "--physics", default="default", choices=list(PHYSICS), help="trial physics preset"
    )
    p.add_argument("--gains", default=None, help="a preset (paper, tuned) or a gains JSON file")
    p.add_argument(
        "--loop",
        default=None,
        choices=sorted(LOOPS),
        help=f"loop variant (default: the gains' preset's, else {DEFAULT_LOOP})",
    )
    p.add_argument("--max-force", type=float, default=None)
    options.add_limit_stop(p)
    options.add_observation(p)
    p.add_argument("--mixed", action="store_true", help="all scenarios in one batch")
    p.add_argument("--out", type=Path, default=Path("results/soak"))
    args = p.parse_args(argv)
    enable_compilation_cache()
    plant, ranges = make_plant(args.plant, None, 1, physics=args.physics)
    gains = load_gains(args.gains)
    args.loop = args.loop or loop_for(args.gains)
    args.observation = options.resolve_observation(args.observation, args.plant, args.loop)
    args.limit_stop = options.resolve_limit_stop(args.limit_stop, args.plant, args.loop)
    horizon = Horizon(args.horizon)
    names = args.scenarios.split(",")
    settings = dict(
        plant=args.plant,
        seed=args.seed,
        trials=args.trials,
        horizon_s=args.horizon,
        initial_error=args.initial_error,
        loop=args.loop,
        mixed=args.mixed,
        max_force=args.max_force,
        limit_stop=args.limit_stop,
        observation=args.observation,
        physics=args.physics,
        gains=str(args.gains) if args.gains else "paper",
    )
    rows = earlier_rows(args.out / "soak.json", settings, names)
    env = environment()  # also per scenario: a file that gathers calls says where each ran
    t_all = time.perf_counter()
    batch = {}
    for name in names:
        sc = get_scenario(name).with_loop(args.loop, args.max_force)
        sc = sc.with_limit_stop(args.limit_stop)
        sc = sc.with_observation(args.observation)
        trials = sample_trials(
            args.seed,
            args.trials,
            ranges,
            args.initial_error,
            estimate_t=sc.translate,
            estimate_k=sc.rotate,
        )
        ok = reachable(plant, trials)
        keep = np.nonzero(ok)[0]
        batch[name] = (sc, jax.tree_util.tree_map(lambda x, k=keep: x[k], trials), ok, keep)
    if args.mixed:  # every scenario in one batch: one compilation, one pass over time
        t0 = time.perf_counter()
        runs = [(sc, tr) for sc, tr, _, _ in batch.values()]
        out, _ = runner.run_scenarios(plant, gains, runs, horizon, chunk=args.chunk)
        mixed_wall = time.perf_counter() - t0
    for j, name in enumerate(names):
        sc, trials, ok, keep = batch[name]
        if args.mixed:
            (trace, finite), wall = out[j], mixed_wall
        else:
            t0 = time.perf_counter()
            trace, finite, _ = runner.run(plant, gains, trials, sc, horizon, chunk=args.chunk)
            wall = time.perf_counter() - t0
        quantities = stats.estimated(sc)  # any scenario: θ_t if it translates, θ_k if it rotates
        table = tail_table(trace, finite, quantities)
        # Indices are positions in the full draw of the seed.
        for k in ("non_finite_trials", "limit_hit_trials", "worse_than_start_trials"):
            table[k] = [int(keep[i]) for i in table[k]]
        for qn in quantities:
            table[qn]["worst"] = [[int(keep[i]), v] for i, v in table[qn]["worst"]]
        table.update(
            unreachable=np.nonzero(~ok)[0].tolist(), n=int(keep.size), wall_s=wall, environment=env
        )
        rows[name] = table
        print(f"\n{name}: {keep.size} trials ({(~ok).sum()} unreachable), {wall:.1f} s")
        print(
            f"  {'quantity':<10} {'mean':>8} {'p95':>8} {'p99':>8} {'max':>8} {'p99/mean':>8} "
            f"{'worse':>7}"
        )
        for qn in quantities:
            r = table[qn]
            print(
                f"  {qn:<10} {r['mean']:>8.4f} {r['p95']:>8.4f} {r['p99']:>8.4f} "
                f"{r['max']:>8.3g} {r['p99_over_mean'] or 0:>8.2f} {r['worse_than_start']:>7.4f}"
            )
        print(
            f"  non-finite {table['non_finite_trials'][:30]}  limit hits "
            f"{len(table['limit_hit_trials'])} {table['limit_hit_trials'][:20]}  min margin "
            f"{table['min_limit_margin']:.4f}"
        )
        print(f"  peak force {table['peak_force']}  peak |q̇| {table['peak_qdot']}")
        write_json(args.out / "soak.json", dict(environment=env, **settings, scenarios=rows))
    print(f"\ntotal {time.perf_counter() - t_all:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
