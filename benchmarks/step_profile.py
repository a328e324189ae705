"""What one control step costs: kernels per step from the optimized HLO, and time per step.

    python -m benchmarks.step_profile --plant analytic --batch 40,65536

At small batches a rollout is a chain of 30 000 dependent control steps, so
its wall time is (kernels per step) × (time per kernel), however few trials
run. This counts the kernels XLA emits for the innermost loop body (the
control step: every instruction that launches work, with nested loops
multiplied by their trip counts) and divides the measured time
per step by that count. Writes ``results/bench/step_profile_<plant>.json``.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import jaxident as ji
from benchmarks import common
from jaxident import runner
from jaxident.cli import make_plant

# HLO ops that launch no kernel of their own.
_FREE = {
    "parameter",
    "get-tuple-element",
    "tuple",
    "bitcast",
    "constant",
    "after-all",
    "partition-id",
    "replica-id",
    "opt-barrier",
}
_COMP = re.compile(r"^\s*(?:ENTRY\s+)?%?([\w.\-]+)\s*\(.*\)\s*->.*\{\s*$")
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?[\w.\-]+\s*=\s*.*?\s([a-z][\w\-]*)\((.*)$")
_TRIPS = re.compile(r'known_trip_count":\{"n":"(\d+)"')
_CALLS = re.compile(r"(?:body|condition|to_apply|calls|branch_computations)=\{?%?([\w.\-, %]+)\}?")


def parse_hlo(text: str) -> tuple[dict[str, list[tuple[str, str]]], str | None]:
    """({computation: [(opcode, rest of line)]}, name of the ENTRY computation)."""
    comps, cur, entry = {}, None, None
    for line in text.splitlines():
        m = _COMP.match(line)
        if m:
            cur = comps.setdefault(m.group(1), [])
            if line.lstrip().startswith("ENTRY"):
                entry = m.group(1)
            continue
        if line.strip() == "}":
            cur = None
            continue
        if cur is not None:
            i = _INSTR.match(line)
            if i:
                cur.append((i.group(1), i.group(2)))
    return comps, entry


def _callees(rest: str) -> list[str]:
    out = []
    for m in _CALLS.finditer(rest):
        out += [c.strip().lstrip("%") for c in m.group(1).split(",") if c.strip()]
    return out


def _trips(rest: str) -> int:
    m = _TRIPS.search(rest)
    return int(m.group(1)) if m else 1


def kernels(comps: dict, name: str) -> int:
    """Kernel launches of one execution of a computation (loops × their known trip counts)."""
    n = 0
    for op, rest in comps.get(name, []):
        if op in _FREE:
            continue
        if op == "while":
            n += _trips(rest) * sum(kernels(comps, c) for c in _callees(rest))
        elif op in ("conditional", "call"):
            n += sum(kernels(comps, c) for c in _callees(rest))
        else:
            n += 1  # fusion, custom-call (cuBLAS, solver), copy, dot, …
    return n


def _loop_bodies(comps: dict, name: str) -> list[str]:
    return [
        b
        for op, rest in comps.get(name, [])
        if op == "while"
        for b in re.findall(r"body=%?([\w.\-]+)", rest)
    ]


def control_step_body(comps: dict, entry: str) -> str | None:
    """The body of the rollout's inner scan: a loop inside a loop of the ENTRY computation.

    The rollout scans recording periods (outer loop) of control steps (inner
    loop); the largest second-level loop body is the control step.
    """
    inner = [b for outer in _loop_bodies(comps, entry) for b in _loop_bodies(comps, outer)]
    return max(inner, key=lambda b: kernels(comps, b)) if inner else None


def profile(plant_name: str, batch: int, horizon_s: float, scenario: str) -> dict:
    plant, ranges = make_plant(plant_name, None, 1)
    sc, h = ji.get_scenario(scenario), ji.Horizon(horizon_s)
    trials = ji.sample_trials(0, batch, ranges)
    fn = runner.batched_rollout(plant, sc, h)
    compiled, t_compile = common.compile_fn(fn, ji.paper_gains(), trials)
    comps, entry = parse_hlo(compiled.as_text())
    body = control_step_body(comps, entry)
    k = kernels(comps, body) if body else None
    t = common.time_call(compiled, ji.paper_gains(), trials)["median_s"]
    n_steps = round(horizon_s / plant.dt)
    us = 1e6 * t / n_steps
    row = dict(
        plant=plant_name,
        batch=batch,
        horizon_s=horizon_s,
        compile_s=t_compile,
        us_per_step=us,
        kernels_per_step=k,
        us_per_kernel=us / k if k else None,
        steps_per_s=batch * n_steps / t,
    )
    print(row)
    return row


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plant", default="analytic", choices=["analytic", "mjx"])
    p.add_argument("--batch", default="40")
    p.add_argument("--horizon", type=float, default=1.0)
    p.add_argument("--scenario", default="simultaneous")
    p.add_argument("--out", type=Path, default=Path("results/bench"))
    a = p.parse_args(argv)
    rows = [profile(a.plant, int(b), a.horizon, a.scenario) for b in a.batch.split(",")]
    cols = ["batch", "us_per_step", "kernels_per_step", "us_per_kernel", "steps_per_s"]
    common.print_table(rows, cols)
    common.write_json(
        a.out / f"step_profile_{a.plant}.json", {"env": common.environment(), "rows": rows}
    )
    return rows


if __name__ == "__main__":
    main()
