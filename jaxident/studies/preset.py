"""The shipped gain preset (``--gains tuned``): its held-out table, and the recipe that made it.

    python -m jaxident.studies.preset heldout --plants analytic --out results/heldout
    python -m jaxident.studies.preset make --out results/preset   # tune, evaluate, write

``heldout`` runs the paper's gains and the preset on the same held-out trials
(`HELDOUT`: a seed no tuning run draws from, 200 trials per scenario,
``--physics wide``), at the initial errors of `HELDOUT` (0.15 rad first, the
bar's), and writes ``heldout.json``, ``heldout.md`` (the tables of
docs/TUNING.md) and ``heldout.png`` (θ against time, mean and 5–95 % band).
Each row has, per scenario, the mean at `HELDOUT` ``report_at_s`` of every
error the scenario estimates, the mean over trials of the peak ‖f‖, the
number of finite trials, and the same means in a low- and a high-friction bin
(`friction_bin`). `bars` checks the issue's bars (`BARS`). ``--gains`` compares
another preset or a tuned.json instead, run with ``--loop`` (default: the loop
its preset names; a tuned.json names none, so give the one it was tuned with).

``make`` is the recipe of a version of the preset (`VERSIONS`, default the
newest; ``--version NAME`` for another): it runs ``jaxident tune`` in that
version's stages into ``DIR/tune1``, ``DIR/tune2``, … (resumable: rerun the
same command), the first from the version's start preset, then ``heldout`` on
the analytic plant (add ``--plants analytic,mjx`` for the robot's rows), and
writes ``DIR/preset.json`` in the schema of `jaxident.gains_io.check_preset`;
copy it to ``jaxident/presets/tuned.json`` to ship it (the version it
replaces is kept under its own name, `jaxident.presets.FILES`).
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from jaxident import gains_io, presets, runner
from jaxident.gains_io import PRESET_LOOP_KEY, PRESET_SCHEMA, gains_json
from jaxident.jsonfile import write_json
from jaxident.plants.factory import (
    default_limit_stop,
    default_observation,
    make_plant,
    plant_scenario,
)
from jaxident.report import report_index
from jaxident.rollout import Horizon
from jaxident.scenarios import DEFAULT_LOOP, LOOPS
from jaxident.stats import estimated
from jaxident.trials import checked_trials
from jaxident.types import Gains, paper_gains

SCENARIOS = ("translational", "rotational", "simultaneous")


@dataclass(frozen=True)
class Version:
    """One version of the tuned preset and its recipe: ``jaxident tune`` in
    ``stages``, each later stage from the previous stage's tuned.json
    (``--start-gains``), the first from the preset ``start`` (None: the paper's
    gains), run on the code of ``commit``. A superseded version stays shipped as
    the preset ``name`` (`jaxident.presets.FILES`)."""

    name: str
    start: str | None
    stages: tuple[tuple[str, ...], ...]
    commit: str


# The versions of the preset, oldest first; ``--gains tuned`` is the last.
#
# tuned-2026-12-18, two stages on the analytic plant (docs/TUNING.md): stage 1
# tunes on a 20 s horizon with the linear time weight; stage 2 refines on the
# full 30 s with a quadratic weight (late accuracy, the 25 s figure, counts
# most), less weight on p̂_c, and a force allowance per scenario (with one on
# the whole batch, the simultaneous scenario's peak force grew to 5× the
# paper's under the rotational scenario's larger share, docs/TUNING.md).
# Seeds of stage s (training, validation, its own report): S, S + 1 000 003,
# S + 2 000 006 (`jaxident.tuning.optimise`) with S = 0, 1.
VERSIONS = (
    Version(
        name="tuned-2026-12-18",
        start=None,
        stages=(
            (
                "--plant analytic --scenario all --physics wide --steps 60 --batch 12 "
                "--horizon 20 --lr 0.1 --val-every 10 --val-trials 24 --seed 0 "
                "--force-ratio 1.15 --penalties batch"
            ).split(),
            (
                "--plant analytic --scenario all --physics wide --steps 30 --batch 12 "
                "--horizon 30 --lr 0.05 --val-every 10 --val-trials 24 --seed 1 "
                "--force-ratio 1.15 --time-power 2 --w-pc 1 --penalties scenario"
            ).split(),
        ),
        commit="7fa60bb",
    ),
    # tuned-2026-12-25, one stage from tuned-2026-12-18 that lowers the tail
    # of the rotational θ_k (docs/STUDIES.md §1.8, docs/TUNING.md): the log of
    # the mean of its worst 2 % over its mean, every other mean and tail held
    # at the start's; 1 536 fresh trials a step (256 translational, 1 024
    # rotational, 256 simultaneous), α_f and β_f fixed, the gains the mean of
    # the last 10 steps'. 45 s a step on one H200; far too slow for a CPU.
    Version(
        name="tuned-2026-12-25",
        start="tuned-2026-12-18",
        stages=(
            (
                "--plant analytic --scenario all --objective tail-ratio --block-weights 1,4,1 "
                "--batch 1536 --val-trials 6144 --val-every 30 --cvar 0.02 --force-ratio 1.1 "
                "--lr 0.1 --steps 30 --average-from 21 --seed 13 "
                "--free gamma_t,gamma_k,alpha_tau,beta_tau,Q,R"
            ).split(),
        ),
        commit="57a7624",
    ),
)
# The newest version's stages.
TUNE_STAGES = VERSIONS[-1].stages


def version(name: str | None = None) -> Version:
    """The version called ``name`` (default: the newest).

    Raises:
      ValueError: for an unknown name, listing the versions.
    """
    if name is None:
        return VERSIONS[-1]
    for v in VERSIONS:
        if v.name == name:
            return v
    raise ValueError(f"no preset version {name!r}; versions: {', '.join(v.name for v in VERSIONS)}")


def stage_seeds(versions=VERSIONS) -> set[int]:
    """Every seed the tuning stages of ``versions`` draw trials from."""
    from jaxident.tuning.optimise import TEST_SEED_OFFSET, VAL_SEED_OFFSET

    seeds = set()
    for args in (a for v in versions for a in v.stages):
        s = int(args[args.index("--seed") + 1])
        seeds |= {s, s + VAL_SEED_OFFSET, s + TEST_SEED_OFFSET}
    return seeds


# The loop the preset is shipped for (its file's ``loop``; `jaxident.gains_io.gains_loop`):
# "tracking", i.e. "robust" (the force loop (15) kept on in rotation-only
# runs) with adaptive laws that read only a motion the joint executes
# (docs/ALGORITHM.md §2.10). With the default loop the tuned gains let the
# force of a rotation-only run grow unchecked, and about one trial in 2 000
# then turns unstable (seeds 424242 and 7: θ_k or ‖p_c − p̂_c‖ ends above its
# start); with "robust" none does, θ_k is halved and ‖p_c − p̂_c‖ 5 % larger
# (docs/TUNING.md). On a robot whose joint sticks under Coulomb friction the
# tracking weights keep t̂ from being turned by what the stuck joint feeds
# back (θ_t on the MJX plant, docs/TUNING.md); on the analytic plant, whose
# arms execute the command, they change the held-out means by less than 1 %.
PRESET_LOOP = "tracking"

# The held-out evaluation: a seed that no tuning run with seed 0 draws from.
HELDOUT = {
    "seed": 5_000_011,
    "trials": 200,
    "physics": "wide",
    "initial_errors": (0.15, 0.05, 0.5),
    "report_at_s": 25.0,
    "horizon_s": 30.0,
    # Trials per device call: the three scenarios' 600 in one (the batch shape
    # is part of what a float32 result depends on, `jaxident.study`).
    "chunk": 600,
}
# The bars at initial error 0.15 rad (means at 25 s) [rad]; besides
# these, ‖p_c − p̂_c‖ below the paper gains' in every scenario, mean peak force
# at most FORCE_RATIO_BAR × the paper gains', and every trial finite.
BARS = {
    "translational": {"theta_t": 0.020},
    "rotational": {"theta_k": 0.015},
    "simultaneous": {"theta_t": 0.025, "theta_k": 0.025},
}
FORCE_RATIO_BAR = 1.2
# The physics field that a scenario's motion works against (its Coulomb friction).
FRICTION = {
    "translational": ("friction_t",),
    "rotational": ("friction_r",),
    "simultaneous": ("friction_t", "friction_r"),
}


def friction_bin(scenario: str, physics, ranges) -> np.ndarray | None:
    """Per trial, True in the high-friction half: the mean over `FRICTION` of each
    Coulomb friction's position in its range is above 0.5 (None if fixed)."""
    pos = []
    for f in FRICTION[scenario]:
        lo, hi = getattr(ranges.physics, f)
        if hi > lo:
            pos.append((np.asarray(getattr(physics, f), np.float64) - lo) / (hi - lo))
    return np.mean(pos, axis=0) > 0.5 if pos else None


def mean_peak_force(trace, keep) -> float:
    """The mean over the ``keep`` trials of each trial's peak contact force [N] (bar 4's)."""
    return float(np.asarray(trace.force_peak)[keep].max(axis=1).mean())


def _means(sc, trace, finite, idx, mask=None) -> dict:
    keep = finite if mask is None else finite & mask
    row = {q: float(np.asarray(getattr(trace, q))[keep, idx].mean()) for q in estimated(sc)}
    row["force_peak"] = mean_peak_force(trace, keep)
    row["n"] = int(keep.sum())
    return row


def heldout(
    plant_name: str,
    gains: dict[str, Gains],
    initial_error: float,
    settings: dict = HELDOUT,
    scenarios=SCENARIOS,
) -> tuple[dict, dict]:
    """Every gain set on the same held-out trials of each scenario, each with its
    loop (``settings["loops"][name]``, default `DEFAULT_LOOP`) and the plant's
    observation model and joint-limit slow-down for that loop (`plant_scenario`,
    as the CLI's defaults).

    Returns:
      ``(rows, series)``: rows[gains][scenario] = means at the report time (and
      per friction bin, ``low``/``high``) with ``finite`` and ``trials``;
      series[gains][scenario] = (time, {error: trials × samples}) for the figure.
    """
    plant, ranges = make_plant(plant_name, physics=settings["physics"])
    runs = []
    for name in scenarios:
        sc = plant_scenario(plant_name, name)
        trials, _ = checked_trials(
            plant, ranges, sc, settings["seed"], settings["trials"], initial_error
        )
        runs.append((sc, trials))
    rows, series = {}, {}
    loops = settings.get("loops", {})
    for gname, g in gains.items():
        loop = loops.get(gname, DEFAULT_LOOP)
        results, _ = runner.run_scenarios(
            plant,
            g,
            [(plant_scenario(plant_name, sc.name, loop), tr) for sc, tr in runs],
            Horizon(settings["horizon_s"]),
            chunk=settings["chunk"],
        )
        rows[gname], series[gname] = {}, {}
        for (sc, trials), (trace, finite) in zip(runs, results, strict=True):
            finite = np.asarray(finite)
            idx = report_index(trace, settings["report_at_s"])
            row = _means(sc, trace, finite, idx)
            row.update(finite=int(finite.sum()), trials=int(finite.size))
            high = friction_bin(sc.name, jax.device_get(trials.physics), ranges)
            if high is not None:
                row["low_friction"] = _means(sc, trace, finite, idx, ~high)
                row["high_friction"] = _means(sc, trace, finite, idx, high)
            rows[gname][sc.name] = row
            t = np.asarray(trace.time)[0]
            series[gname][sc.name] = (t, {q: np.asarray(getattr(trace, q)) for q in estimated(sc)})
    return rows, series


def bars(rows: dict, reference: str = "paper", preset: str = "tuned") -> list[str]:
    """The bars of `BARS` that ``rows[preset]`` misses, each with by how much ([] if none)."""
    misses = []
    for sc, want in BARS.items():
        got, ref = rows[preset][sc], rows[reference][sc]
        for q, bar in want.items():
            if not got[q] <= bar:
                misses.append(f"{sc} {q} {got[q]:.4f} > {bar} (×{got[q] / bar:.2f})")
        if not got["pc_error"] < ref["pc_error"]:
            misses.append(f"{sc} pc_error {got['pc_error']:.4f} ≥ paper {ref['pc_error']:.4f}")
        ratio = got["force_peak"] / ref["force_peak"]
        if not ratio <= FORCE_RATIO_BAR:
            misses.append(f"{sc} peak force ×{ratio:.3f} of the paper's > {FORCE_RATIO_BAR}")
        if got["finite"] != got["trials"]:
            misses.append(f"{sc} {got['trials'] - got['finite']} non-finite trial(s)")
    return misses


def print_bars(result: dict, initial_error: float) -> None:
    """Say per plant of an `evaluate` result whether the preset meets `BARS`."""
    for plant, by_err in result["table"].items():
        misses = bars(by_err[f"{initial_error:g}"])
        verdict = "every bar met" if not misses else "missed: " + "; ".join(misses)
        print(f"{plant} at initial error {initial_error:g} rad: {verdict}")


def _cell(row: dict, sc: str) -> str:
    return " · ".join(f"{q} {row[q]:.4f}" for q in ("theta_t", "theta_k") if q in row)


def markdown(table: dict, settings: dict = HELDOUT) -> str:
    """The held-out tables (per plant and initial error), as in docs/TUNING.md."""
    out = []
    at = f"{settings['report_at_s']:g} s"
    for plant, by_error in table.items():
        for err, rows in by_error.items():
            n = settings["trials"]
            out += [
                f"**{plant}, initial error {err} rad** ({n} trials per scenario, seed "
                f"{settings['seed']}, `--physics {settings['physics']}`; means at {at}):",
                "",
                "| scenario | gains | θ | ‖p_c − p̂_c‖ [m] | peak ‖f‖ [N] | finite | "
                "low friction: θ | high friction: θ |",
                "|---|---|---|---|---|---|---|---|",
            ]
            for sc in rows["paper"]:
                for g in rows:
                    r = rows[g][sc]
                    lo = _cell(r["low_friction"], sc) if "low_friction" in r else "—"
                    hi = _cell(r["high_friction"], sc) if "high_friction" in r else "—"
                    out.append(
                        f"| {sc} | {g} | {_cell(r, sc)} | {r['pc_error']:.4f} | "
                        f"{r['force_peak']:.2f} | {r['finite']}/{r['trials']} | {lo} | {hi} |"
                    )
            out.append("")
    return "\n".join(out)


def plot(path: Path, series: dict) -> None:
    """θ against time per scenario: mean and 5–95 % band, paper against preset gains."""
    import matplotlib.pyplot as plt

    scs = list(next(iter(series.values())))
    fig, axes = plt.subplots(1, len(scs), figsize=(4.2 * len(scs), 3.2), squeeze=False)
    for ax, sc in zip(axes[0], scs, strict=True):
        for color, (gname, by_sc) in zip(("C0", "C3"), series.items(), strict=False):
            t, errs = by_sc[sc]
            for q, y in errs.items():
                if q == "pc_error":
                    continue
                ls = "-" if q == "theta_t" else "--"
                lo, hi = np.nanpercentile(y, [5, 95], axis=0)
                ax.fill_between(t, lo, hi, color=color, alpha=0.18, lw=0)
                ax.plot(t, np.nanmean(y, 0), color=color, ls=ls, lw=1.3, label=f"{gname} {q}")
        ax.set(title=sc, xlabel="t [s]", ylabel="θ [rad]", yscale="log")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def evaluate(
    plants, gains: dict[str, Gains], out: Path, settings: dict = HELDOUT, loops=None
) -> dict:
    """`heldout` on each plant at each initial error, gain set ``g`` with loop
    ``loops[g]`` (default `DEFAULT_LOOP`), each plant with its observation model and
    joint-limit slow-down for that loop (`default_observation`, `default_limit_stop`);
    writes heldout.{json,md,png}."""
    out.mkdir(parents=True, exist_ok=True)
    settings = {
        **settings,
        "loops": {g: (loops or {}).get(g, DEFAULT_LOOP) for g in gains},
    }
    settings["observations"] = {
        p: {g: default_observation(p, loop) for g, loop in settings["loops"].items()}
        for p in plants
    }
    settings["limit_stops"] = {
        p: {g: default_limit_stop(p, loop) for g, loop in settings["loops"].items()} for p in plants
    }
    table, t0 = {}, time.perf_counter()
    result = {
        "settings": {**settings, "initial_errors": list(settings["initial_errors"])},
        "table": table,
    }
    for plant in plants:
        table[plant] = {}
        for k, err in enumerate(settings["initial_errors"]):
            rows, series = heldout(plant, gains, err, settings)
            table[plant][f"{err:g}"] = rows
            print(f"{plant} initial error {err:g}: {json.dumps(rows)}", flush=True)
            write_json(out / "heldout.json", result)  # each table as it ends
            if k == 0:
                plot(out / f"heldout_{plant}.png", series)
    result["wall_s"] = time.perf_counter() - t0
    write_json(out / "heldout.json", result)
    (out / "heldout.md").write_text(markdown(table, settings))
    return result


def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "optax"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out


def _git_commit() -> str | None:
    """The commit of the checkout this module runs from (``+dirty`` with uncommitted
    changes; None where it is not in a git checkout of its own, e.g. an installed wheel)."""
    here = Path(__file__).resolve()

    def git(*args):
        return subprocess.run(["git", *args], cwd=here.parent, capture_output=True, text=True)

    try:
        head = git("rev-parse", "--show-toplevel", "--short", "HEAD")
        lines = head.stdout.split()
        if head.returncode != 0 or len(lines) != 2:
            return None
        top, commit = lines
        if (Path(top) / "jaxident" / "studies" / here.name).resolve() != here:
            return None  # a checkout of something else that holds the installed package
        dirty = git("status", "--porcelain", "--untracked-files=no").stdout.strip()
    except OSError:
        return None
    return commit + ("+dirty" if dirty else "")


# What `make` records beside each stage it runs (its commit, device, versions, wall
# time); a stage run by hand (the same command) may carry one too.
STAGE_RECORD = "made.json"


def make(out: Path, plants, name: str | None = None) -> dict:
    """Make preset version ``name`` (default: the newest, `VERSIONS`): tune in its
    stages from its start, evaluate on `HELDOUT` and write ``out/preset.json``.

    Stage ``i`` runs in ``out/tune<i>`` and resumes there if it was killed
    (rerun the same command); a stage whose ``tuned.json`` exists is done, and
    its `STAGE_RECORD`, if any, says where it ran."""
    v = version(name)
    start, start_name = [], []
    if v.start is not None:
        start = ["--start-gains", str(presets.path(v.start))]
        start_name = ["--start-gains", v.start]
    commands, stages = [], []
    for i, args in enumerate(v.stages, 1):
        stage = out / f"tune{i}"
        resume = ["--resume"] if (stage / "checkpoint.npz").exists() else []
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", "jaxident.cli", "tune", *args, *start, "--out", str(stage)]
        if (stage / "tuned.json").exists():  # the stage finished (an earlier call timed it)
            print(f"stage {i}: done ({stage / 'tuned.json'})")
        elif subprocess.run([*cmd, *resume]).returncode != 0:
            raise SystemExit(f"tuning stage {i} failed: {shlex.join(cmd)}")
        else:
            record = {
                "commit": _git_commit(),
                "device": jax.devices()[0].device_kind,
                "versions": _versions(),
                "wall_s": time.perf_counter() - t0,
            }
            write_json(stage / STAGE_RECORD, record)
        rec = stage / STAGE_RECORD
        stages.append(json.loads(rec.read_text()) if rec.exists() else None)
        commands.append("jaxident tune " + shlex.join([*args, *start_name]))
        start = ["--start-gains", str(stage / "tuned.json")]
        start_name = ["--start-gains", f"<stage {i}>/tuned.json"]
    tuned = gains_io.load_gains(out / f"tune{len(v.stages)}" / "tuned.json")
    gains = {"paper": paper_gains(), "tuned": tuned}
    result = evaluate(plants, gains, out / "heldout", loops={"tuned": PRESET_LOOP})
    preset = {
        "schema": PRESET_SCHEMA,
        "name": "tuned",
        "description": "one gain set for the three experiments, tuned by gradient on the "
        "analytic plant over randomized physics (docs/TUNING.md)",
        "gains": gains_json(tuned),
        PRESET_LOOP_KEY: PRESET_LOOP,
        "made_by": {
            "command": f"python -m jaxident.studies.preset make --version {v.name} --out DIR",
            "version": v.name,
            "start": v.start,
            "tune": commands,
            "stages": stages,
            "date": datetime.date.today().isoformat(),
            "versions": _versions(),
            "device": jax.devices()[0].device_kind,
            "heldout_commit": _git_commit(),
        },
        "heldout": result,
    }
    write_json(out / "preset.json", preset)
    print(f"wrote {out / 'preset.json'}; ship it as jaxident/presets/tuned.json")
    print_bars(result, HELDOUT["initial_errors"][0])
    return preset


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    h = sub.add_parser("heldout", help="the held-out table of paper gains against a preset")
    h.add_argument("--gains", default="tuned", help="the preset or tuned.json to compare")
    h.add_argument(
        "--loop",
        choices=list(LOOPS),
        default=None,
        help="the loop to run those gains with (default: the one their preset names, else "
        f"'{DEFAULT_LOOP}'; a tuned.json names none: give the loop it was tuned with, its "
        "config's 'loop')",
    )
    h.add_argument(
        "--initial-errors",
        default=",".join(f"{e:g}" for e in HELDOUT["initial_errors"]),
        help="comma-separated initial errors [rad] (default: all of HELDOUT, the bar's first)",
    )
    m = sub.add_parser("make", help="run a version's recipe: tune, evaluate, write DIR/preset.json")
    m.add_argument(
        "--version",
        choices=[v.name for v in VERSIONS],
        default=VERSIONS[-1].name,
        help="the preset version to make (default: the newest, the one --gains tuned is)",
    )
    for s in (h, m):
        s.add_argument("--plants", default="analytic", help="comma-separated: analytic,mjx")
        s.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    from jaxident.jaxconfig import enable_compilation_cache

    enable_compilation_cache()
    plants = args.plants.split(",")
    if args.cmd == "make":
        make(args.out, plants, args.version)
        return 0
    other = gains_io.load_gains(args.gains)
    loops = {"tuned": args.loop or gains_io.loop_for(args.gains)}
    errors = tuple(float(e) for e in args.initial_errors.split(","))
    settings = {**HELDOUT, "initial_errors": errors}
    result = evaluate(plants, {"paper": paper_gains(), "tuned": other}, args.out, settings, loops)
    print_bars(result, errors[0])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
