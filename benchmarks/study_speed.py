"""Wall time, throughput, peak host memory and disk of `jaxident study` against `reproduce`.

Each case is one `jaxident` process, timed whole (start-up and compilation
included), its peak resident memory read from ``os.wait4``'s rusage:

- ``study3``: ``jaxident study``, 3 scenarios × N analytic (or ``--plant``) trials;
- ``mjx``: ``jaxident study --plant mjx --scenarios simultaneous``, N_MJX trials;
- ``reproduce``: ``jaxident reproduce --trials N`` over the same 3 scenarios
  (which adds the diagnostic ``simultaneous_true_pc``: 4 × N trials);
  ``--before PATH`` runs it from another checkout (the code before the study
  existed) for the comparison the issue asks for.

Throughput is trials × simulated seconds per wall second. A case counts as
run when it wrote its ``summary.json`` (exit code 0, or 1 where some trial
was not finite); otherwise its output's tail is printed and the benchmark
exits 1. The child processes see this checkout in front of the caller's
``PYTHONPATH`` (a machine whose packages sit in a directory on the path).
Run from the repository root, e.g. on the 2-core CPU::

    python -m benchmarks.study_speed --trials 1000 --cases study3,reproduce
    python -m benchmarks.study_speed --trials 65536 --mjx-trials 16384   # a GPU
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import environment
from jaxident.study import format_phases

_REPO = Path(__file__).resolve().parents[1]
SCENARIOS = "translational,rotational,simultaneous"


def run_case(cmd: list[str], env: dict) -> dict:
    """Run ``cmd``; wall seconds, exit code, peak RSS [MB] of the process, its output tail."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    out = proc.stdout.read().decode(errors="replace")
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    return {
        "wall_s": wall,
        "rc": proc.returncode,
        "peak_rss_MB": usage.ru_maxrss / 1024.0,  # Linux: kilobytes
        "tail": out[-1500:],
    }


def _du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=1000, help="analytic trials per scenario")
    p.add_argument("--mjx-trials", type=int, default=16, help="trials of the MJX case")
    p.add_argument("--horizon", type=float, default=30.0)
    p.add_argument("--plant", default="analytic", help="plant of the study3 case")
    p.add_argument("--chunk", default="auto")
    p.add_argument("--cases", default="study3,mjx,reproduce")
    p.add_argument("--before", type=Path, default=None, help="checkout to run reproduce from")
    p.add_argument("--warm", action="store_true", help="use the compilation cache of a prior run")
    p.add_argument("--out", type=Path, default=Path("results/bench"))
    args = p.parse_args(argv)

    work = Path(tempfile.mkdtemp(prefix="study_speed_"))
    cache = str(_REPO / ".jax_cache") if args.warm else str(work / "cache")
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    cli = [sys.executable, "-m", "jaxident.cli"]
    rows = []
    for case in cases:
        repo = _REPO
        if case == "study3":
            n_sc, n, plant = 3, args.trials, args.plant
            cmd = [*cli, "study", "--plant", plant, "--scenarios", SCENARIOS]
        elif case == "mjx":
            n_sc, n, plant = 1, args.mjx_trials, "mjx"
            cmd = [*cli, "study", "--plant", "mjx", "--scenarios", "simultaneous"]
        elif case == "reproduce":
            n_sc, n, plant = 4, args.trials, args.plant
            cmd = [*cli, "reproduce", "--plant", plant, "--scenarios", SCENARIOS]
            repo = args.before or _REPO
        else:
            raise SystemExit(f"unknown case {case!r}; choose from study3, mjx, reproduce")
        out = work / case
        cmd += ["--trials", str(n), "--horizon", str(args.horizon), "--out", str(out)]
        if case != "reproduce":
            cmd += ["--chunk", args.chunk, "--progress", "lines"]
        path = os.pathsep.join(p for p in (str(repo), os.environ.get("PYTHONPATH")) if p)
        env = dict(os.environ, PYTHONPATH=path, JAXIDENT_CACHE_DIR=cache)
        print(f"{case}: {' '.join(cmd[2:])} ...", flush=True)
        r = run_case(cmd, env)
        disk = _du(out) if out.exists() else 0
        chunk, phases = None, {}
        if (out / "settings.json").exists():
            chunk = json.loads((out / "settings.json").read_text())["chunk"]
        if (out / "timing.json").exists():  # the study's own split of its wall time
            last = json.loads((out / "timing.json").read_text())["runs"][-1]
            phases = {"startup": round(r["wall_s"] - last["wall_s"], 3), **last.get("phases_s", {})}
        row = {
            "case": case,
            "plant": plant,
            "scenarios": n_sc,
            "trials_per_scenario": n,
            "horizon_s": args.horizon,
            "chunk": chunk,
            **{k: r[k] for k in ("wall_s", "rc", "peak_rss_MB")},
            "completed": r["rc"] in (0, 1) and (out / "summary.json").exists(),
            "trial_sim_s_per_s": n_sc * n * args.horizon / r["wall_s"],
            "disk_bytes_per_trial": disk / (n_sc * n),
            "from": "before" if repo != _REPO else "this checkout",
            "phases_s": phases,
        }
        rows.append(row)
        print(
            f"  {r['wall_s']:.1f} s, rc {r['rc']}, {row['trial_sim_s_per_s']:.4g} trial·s/s, "
            f"peak RSS {r['peak_rss_MB']:.0f} MB, {row['disk_bytes_per_trial']:.0f} B a trial "
            f"on disk, chunk {chunk}",
            flush=True,
        )
        if phases:
            print("  " + format_phases(phases), flush=True)
        if not row["completed"]:
            print(f"  {case} did not complete; its output ends:\n{r['tail']}", file=sys.stderr)
    dest = args.out / time.strftime("%Y-%m-%d")
    dest.mkdir(parents=True, exist_ok=True)
    path = dest / "study_speed.json"
    path.write_text(json.dumps({"env": environment(), "cache": "warm" if args.warm else "cold",
                                "rows": rows}, indent=1))  # fmt: skip
    print(f"wrote {path}")
    return 0 if all(r["completed"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
