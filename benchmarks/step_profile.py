"""What one control step costs: kernels per step from the optimized HLO, and time per step.

    python -m benchmarks.step_profile --plant analytic --batch 40,65536

At small batches a rollout is a chain of 30 000 dependent control steps, so
its wall time is (kernels per step) × (time per kernel), however few trials
run. This counts the kernels XLA emits for one recording period (the body of
the rollout's outer loop: every instruction that launches work, nested loops
multiplied by their trip counts) per control step, and divides the measured
time per step by that count. Writes ``results/bench/step_profile_<plant>.json``.
"""

from __future__ import annotations

import argparse
import collections
import re
from pathlib import Path

import jaxident as ji
from benchmarks import common
from jaxident import runner
from jaxident.plants.factory import make_plant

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
    # the second half of an asynchronous op: its kernel was counted at the start
    "fusion-done",
    "copy-done",
    "async-done",
}
_COMP = re.compile(r"^\s*(?:ENTRY\s+)?%?([\w.\-]+)\s*\(.*\)\s*->.*\{\s*$")
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?[\w.\-]+\s*=\s*.*?\s([a-z][\w\-]*)\((.*)$")
_TRIPS = re.compile(r'known_trip_count":\{"n":"(\d+)"')
_CALLS = re.compile(r"(?:body|condition|to_apply|calls)=%?([\w.\-]+)")
_BRANCHES = re.compile(r"branch_computations=\{([^}]*)\}")
_KIND = re.compile(r'(?:custom_call_target="([^"]+)"|kind=(k\w+)|"kind":"(__\w+)")')


def parse_hlo(text: str) -> tuple[dict[str, list[tuple[str, str]]], str | None, dict[str, str]]:
    """({computation: [(opcode, rest of line)]}, ENTRY's name, {computation: root opcode})."""
    comps, roots, cur, name, entry = {}, {}, None, None, None
    for line in text.splitlines():
        m = _COMP.match(line)
        if m:
            name = m.group(1)
            cur = comps.setdefault(name, [])
            if line.lstrip().startswith("ENTRY"):
                entry = name
            continue
        if line.strip() == "}":
            cur = None
            continue
        if cur is not None:
            i = _INSTR.match(line)
            if i:
                cur.append((i.group(1), i.group(2)))
                if line.lstrip().startswith("ROOT"):
                    roots[name] = i.group(1)
    return comps, entry, roots


def _callees(rest: str) -> list[str]:
    out = [m.group(1) for m in _CALLS.finditer(rest)]
    for m in _BRANCHES.finditer(rest):
        out += [c.strip().lstrip("%") for c in m.group(1).split(",") if c.strip()]
    return out


def _trips(rest: str) -> int:
    m = _TRIPS.search(rest)
    return int(m.group(1)) if m else 1


def kernel_kinds(comps: dict, name: str, roots: dict | None = None) -> collections.Counter:
    """Kernel launches of one execution of a computation, by kind.

    Loops count × their known trip counts. A kind is the opcode, with a
    fusion's kind (kLoop, kInput, ..., or a Triton GEMM's backend kind) or a
    custom call's target (cuBLAS GEMM, cuSOLVER) after a colon; given the
    computations' ``roots``, a fusion's kind ends with its root opcode
    (``fusion:kLoop:dynamic-update-slice``; ``tuple`` for a multi-output one).
    """
    n = collections.Counter()
    for op, rest in comps.get(name, []):
        if op in _FREE:
            continue
        if op == "while":
            for c in _callees(rest):
                for k, v in kernel_kinds(comps, c, roots).items():
                    n[k] += _trips(rest) * v
        elif op in ("conditional", "call"):
            for c in _callees(rest):
                n.update(kernel_kinds(comps, c, roots))
        else:
            m = [g for g in (_KIND.search(rest) or re.match("", "")).groups() if g]
            kind = f"{op}:{m[0]}" if m else op
            if op in ("fusion", "fusion-start") and roots:
                called = _callees(rest)
                kind += f":{roots.get(called[0], '?')}" if called else ""
            n[kind] += 1
    return n


def period_body(comps: dict, entry: str, n_periods: int) -> str | None:
    """The body of the rollout's outer scan: the ENTRY loop that runs ``n_periods`` times.

    One execution of it is one recording period: the record, then the
    (possibly unrolled) inner scan over its control steps.
    """
    for op, rest in comps.get(entry, []):
        if op == "while" and _trips(rest) == n_periods:
            bodies = re.findall(r"body=%?([\w.\-]+)", rest)
            if bodies:
                return bodies[0]
    return None


def profile(plant_name: str, batch: int, horizon_s: float, scenario: str, unroll: int = 1) -> dict:
    plant, ranges = make_plant(plant_name, None, 1)
    sc, h = ji.get_scenario(scenario), ji.Horizon(horizon_s, unroll=unroll)
    trials = ji.sample_trials(0, batch, ranges)
    fn = runner.batched_rollout(plant, sc, h)
    compiled, t_compile = common.compile_fn(fn, ji.paper_gains(), trials)
    comps, entry, roots = parse_hlo(compiled.as_text())
    n_rec, per = h.layout(plant.dt)
    body = period_body(comps, entry, n_rec)
    kinds = kernel_kinds(comps, body, roots) if body else collections.Counter()
    k = sum(kinds.values()) / per if body else None
    t = common.time_call(compiled, ji.paper_gains(), trials)["median_s"]
    n_steps = round(horizon_s / plant.dt)
    us = 1e6 * t / n_steps
    row = dict(
        plant=plant_name,
        batch=batch,
        unroll=unroll,
        horizon_s=horizon_s,
        compile_s=t_compile,
        us_per_step=us,
        kernels_per_step=k,
        us_per_kernel=us / k if k else None,
        steps_per_s=batch * n_steps / t,
        kernels_by_kind={kind: n / per for kind, n in kinds.most_common()},
    )
    print(row)
    return row


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plant", default="analytic", choices=["analytic", "mjx"])
    p.add_argument("--batch", default="40")
    p.add_argument("--horizon", type=float, default=1.0)
    p.add_argument("--scenario", default="simultaneous")
    p.add_argument("--unroll", default="1", help="inner-scan unroll factors to compare")
    p.add_argument("--out", type=Path, default=Path("results/bench"))
    a = p.parse_args(argv)
    rows = [
        profile(a.plant, int(b), a.horizon, a.scenario, int(u))
        for u in a.unroll.split(",")
        for b in a.batch.split(",")
    ]
    cols = ["batch", "unroll", "us_per_step", "kernels_per_step", "us_per_kernel", "steps_per_s"]
    common.print_table(rows, cols)
    common.write_json(
        a.out / f"step_profile_{a.plant}.json", {"env": common.environment(), "rows": rows}
    )
    return rows


if __name__ == "__main__":
    main()
