"""Monte-Carlo studies streamed to disk in chunks: settings, resume, summaries of distributions.

A study runs N trials per scenario in fixed-shape chunks (`runner.run_chunked`),
each chunk's horizon in segments (`runner.Segmented`) whose outputs are
reduced as they arrive: on the device to each field's extremes and every
``store_every``-th sample (`stats.SegmentReduce`), then on the host
(`stats.TrialReducer`): only per-trial numbers and a decimated series of the
errors reach the disk, and only one chunk is in memory. ``DIR/settings.json``
records everything a trial's result depends on — the seed and the trial's
index, and also the chunk and the segment length, because XLA compiles
another program for another batch shape and may fuse and reduce in another
order, which in float32 changes the last bits of a trajectory that a
30 000-step closed loop then carries. A resumed run reuses the recorded chunk,
so its results are bit-identical to an uninterrupted run's; a rerun with
other settings into the same DIR is refused.
"""

from __future__ import annotations

import importlib
import json
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxident import report, runner, stats, validation
from jaxident.jsonfile import write_json
from jaxident.physics import get_physics
from jaxident.rollout import Horizon
from jaxident.scenarios import DEFAULT_LOOP, ScenarioData, get_scenario
from jaxident.trials import sample_trials
from jaxident.types import Gains

SETTINGS = "settings.json"
VERSION = 1
# Settings a study recorded before they existed had, implicitly (a resume
# compares against these): the default physics (docs/ALGORITHM.md §3).
LEGACY_SETTINGS = {"physics": "default", "observation": "paper", "limit_stop": None}

# Largest chunk `--chunk auto` picks, per plant and backend (trials per call,
# all devices together). Throughput stops growing well before memory runs out
# (benchmarks/README.md): on an H100 the analytic loop steps 1.18e8/s at
# 16 384 and 1.63e8/s at 65 536 (875 MB), only 1.81e8/s at 262 144; MJX 2.1e6/s
# at 8 192 and, on an H200, 3.5e6/s at 65 536 (1.8 GB) — 16 384 keeps one MJX
# chunk of 30 s near 3 minutes, the work a kill can lose. On the 2-core CPU
# the analytic loop gains little past 512 (4.1e5 steps/s, 1.8e5 at 64) and
# MJX past 40 (1.0e4 steps/s).
CHUNK_CAPS = {
    ("analytic", "gpu"): 65536,
    ("analytic", "cpu"): 1024,
    ("mjx", "gpu"): 16384,
    ("mjx", "cpu"): 64,
}
DEFAULT_CAP = 1024
# Fraction of the free memory a chunk may plan for: XLA's analysis covers the
# segment call (arguments, outputs, temporaries), not the reset, the
# allocator's fragmentation or the host's copies of the outputs.
MEMORY_SAFETY = 0.5
# Errors kept as series (for the percentile bands) at this rate [Hz].
STORE_HZ = 10.0
# Simulated seconds per device call within a chunk: short enough that one
# call at the capped chunk takes a few seconds (the progress display moves at
# least every 5 s): analytic 1024 trials × 1 s on the 2-core CPU ≈ 2.5 s,
# 65 536 on an H100 ≈ 0.4 s; MJX 64 × 0.25 s on the CPU ≈ 1.6 s, 16 384 on an
# H100 ≈ 1.6 s.
SEGMENT_S = {"analytic": 1.0, "mjx": 0.25}


def default_segment_s(plant: str) -> float:
    """Simulated seconds per device call for a plant (`SEGMENT_S`, else 0.25)."""
    return SEGMENT_S.get(plant, 0.25)


def _backend() -> str:
    b = jax.default_backend()
    return "gpu" if b in ("gpu", "cuda", "rocm") else b


def scenario_of(settings: dict, name: str):
    """The `Scenario` ``name`` with the study's loop, force limit, observation model
    and joint-limit slow-down."""
    return (
        get_scenario(name)
        .with_loop(settings.get("loop", DEFAULT_LOOP), settings.get("max_force"))
        .with_observation(settings.get("observation", "paper"))
        .with_limit_stop(settings.get("limit_stop"))
    )


def settings_for(
    *,
    plant: str,
    scenarios: list[str],
    trials: int,
    seed: int,
    horizon_s: float,
    initial_error: float,
    gains: Gains,
    dt: float,
    sensors: int,
    chunk: int | None,
    segment_s: float | None = None,
    report_s: float = report.REPORT_TIME_S,
    record_hz: float = 100.0,
    robot: list | None = None,
    loop: str = DEFAULT_LOOP,
    max_force: float | None = None,
    physics: str = "default",
    observation: str = "paper",
    limit_stop: float | None = None,
) -> dict:
    """Every setting a study's results depend on, as JSON data (``chunk`` None: auto)."""
    get_physics(physics)
    method = dict(loop=loop, max_force=max_force, observation=observation, limit_stop=limit_stop)
    for name in scenarios:  # each name and method setting checked as a run will build it
        scenario_of(method, name)
    horizon = Horizon(seconds=horizon_s, record_hz=record_hz)
    n_rec, _ = horizon.layout(dt)
    segment_s = default_segment_s(plant) if segment_s is None else segment_s
    segment = max(1, round(segment_s * record_hz))
    store_every = max(1, round(record_hz / STORE_HZ))
    if not 0 < report_s <= horizon_s:
        raise ValueError(f"--report-time must be in (0, horizon = {horizon_s:g}] s, got {report_s}")
    return {
        "version": VERSION,
        "plant": plant,
        "robot": robot,
        "loop": loop,
        "max_force": None if max_force is None else float(max_force),
        "physics": physics,
        "observation": observation,
        "limit_stop": None if limit_stop is None else float(limit_stop),
        "scenarios": list(scenarios),
        "trials": int(trials),
        "seed": int(seed),
        "horizon_s": float(horizon_s),
        "record_hz": float(record_hz),
        "samples": int(n_rec),
        "control_hz": float(round(1.0 / dt, 6)),
        "sensors": int(sensors),
        "initial_error": float(initial_error),
        "gains": {k: np.asarray(v).tolist() for k, v in gains._asdict().items()},
        "chunk": chunk,
        "segment": int(min(segment, n_rec)),
        "store_every": int(store_every),
        "report_s": float(report_s),
        "backend": _backend(),
        "devices": len(jax.devices()),
        "jax": jax.__version__,
    }


def gains_of(settings: dict) -> Gains:
    """The `Gains` recorded in a study's settings."""
    return Gains(**{k: np.asarray(v, np.float32) for k, v in settings["gains"].items()})


def horizon_of(settings: dict) -> Horizon:
    return Horizon(seconds=settings["horizon_s"], record_hz=settings["record_hz"])


def load_settings(out) -> dict:
    """``DIR/settings.json``, or a ValueError saying DIR holds no study."""
    path = Path(out) / SETTINGS
    if not path.exists():
        raise ValueError(f"{out} holds no study ({SETTINGS} is missing); run 'jaxident study'")
    return json.loads(path.read_text())


def prepare(out, settings: dict) -> dict:
    """Record the settings in a new DIR, or check them against the DIR's.

    A ``chunk`` of None (auto) adopts the recorded chunk. Returns the
    recorded settings.

    Raises:
      ValueError: naming each differing setting with its recorded and new value.
    """
    out = Path(out)
    path = out / SETTINGS
    if not path.exists():
        return settings
    old = {**LEGACY_SETTINGS, **json.loads(path.read_text())}
    new = dict(settings)
    if new["chunk"] is None:
        new["chunk"] = old.get("chunk")
    differ = [k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
    if differ:
        shown = "; ".join(
            f"{k}: {'(gains)' if k == 'gains' else old.get(k)} → "
            f"{'(other gains)' if k == 'gains' else new.get(k)}"
            for k in differ
        )
        raise ValueError(
            f"{out} holds a study with other settings ({shown}); rerun with the recorded "
            "settings to resume, or use another --out"
        )
    return old


def _host_available() -> int:
    """Bytes of host memory available (MemAvailable), or free pages if unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def chunk_candidate(plant_name: str, n_trials: int) -> tuple[int, int]:
    """(the chunk `auto_chunk` tries first, the cap): the smaller of the cap
    (`CHUNK_CAPS`) and the study's trials rounded up to the devices."""
    n_dev = len(jax.devices())
    cap = CHUNK_CAPS.get((plant_name, _backend()), DEFAULT_CAP)
    return min(cap, -(-n_trials // n_dev) * n_dev), cap


def auto_chunk(plant_name: str, seg: runner.Segmented, gains: Gains, trial, n_trials: int,
               n_store: int, compiled=None, data=None):  # fmt: skip
    """The largest chunk that fits in ``MEMORY_SAFETY`` of the free memory, up to the cap.

    XLA's memory analysis of the segment call compiled at the candidate
    batch (`chunk_candidate`; `runner.planned_bytes`) gives the bytes per
    trial, fixed costs included (so it errs large), and the chunk shrinks to
    what fits.

    Args:
      seg: the segmented rollout the study runs.
      trial: one trial (a batch of one) or its shapes (`trial_shapes`).
      n_trials: the study's trials per scenario.
      n_store: numbers kept on the host per trial (series and reductions).
      compiled: that segment call already compiled at the candidate batch
        (`precompile`), or None to compile it here.
      data: a `ScenarioData` of one trial, for a segmented rollout of mixed scenarios.

    Returns:
      (chunk, details for the log).
    """
    backend = _backend()
    n_dev = len(jax.devices())
    want, cap = chunk_candidate(plant_name, n_trials)
    if compiled is None:
        device_bpt = seg.memory_bytes(gains, trial, want, data) / want
    else:
        device_bpt = runner.planned_bytes(compiled) / want
    per_segment = seg.reduce.floats(seg.segment) if seg.reduce else len(stats.FIELDS) * seg.segment
    host_bpt = 4 * (per_segment + n_store)
    host = _host_available()
    if backend == "cpu":
        fit = MEMORY_SAFETY * host / (device_bpt + host_bpt)
    else:
        free = []
        for d in jax.devices():
            m = d.memory_stats() or {}
            if "bytes_limit" in m:
                free.append(m["bytes_limit"] - m.get("bytes_in_use", 0))
        dev_fit = MEMORY_SAFETY * min(free) * n_dev / device_bpt if free else float("inf")
        fit = min(dev_fit, MEMORY_SAFETY * host / host_bpt)
    chunk = int(min(want, fit))
    chunk -= chunk % n_dev
    if chunk < n_dev:
        raise ValueError(
            f"not even {n_dev} trial(s) fit the free memory ({device_bpt:.3g} B a trial): "
            "pass a smaller --chunk N or free memory"
        )
    return chunk, {"bytes_per_trial": float(device_bpt), "fit": float(fit), "cap": cap}


def segment_reduce(settings: dict) -> stats.SegmentReduce:
    """What a segment brings back (`stats.SegmentReduce`): the extremes and the samples
    the reductions read, at the study's ``store_every`` where they all lie on it."""
    n_rec, at = settings["samples"], report_index(settings)
    stride = stats.point_stride(
        n_rec, settings["record_hz"], at, settings["segment"], settings["store_every"]
    )
    return stats.SegmentReduce(stride)


def segmented(plant, settings: dict) -> runner.Segmented:
    """The study's segmented rollout (its segment, its `segment_reduce`).

    The scenario is data (`ScenarioData`, one row a trial), not a static
    argument, so that one program serves every scenario: a third of the
    compilations (each 13–15 s for the analytic plant on an H100). A step
    computes both adaptive laws and selects: on an H100 the scenarios ran
    no slower than with their own programs, on the 2-core CPU 14 % slower
    (benchmarks/README.md).
    """
    return runner.Segmented(
        plant, horizon_of(settings), settings["segment"], None, segment_reduce(settings)
    )


def scenario_data(scenario, n: int) -> ScenarioData:
    """``scenario`` for each of ``n`` trials, as the study's segment calls take it."""
    return ScenarioData.stack([scenario], [n])


def report_index(settings: dict) -> int:
    """The sample reported as "at the report time" (the last one if the horizon is shorter)."""
    return min(round(settings["report_s"] * settings["record_hz"]), settings["samples"] - 1)


def sampler(plant: Any, ranges, settings: dict, scenario):
    """``sample(start, n)``: a scenario's trials ``start … start + n − 1``, validated."""

    def sample(start: int, n: int):
        trials = _draw(ranges, settings, scenario, start, n)
        validation.check_trials(trials)
        return trials

    return sample


def trial_shapes(ranges, settings: dict, scenario):
    """The shapes of one trial (``jax.ShapeDtypeStruct`` leaves), traced but not
    compiled (compiling the sampler for a batch of one takes 6 s on a GPU host)."""
    return jax.eval_shape(lambda: _draw(ranges, settings, scenario, 0, 1))


def _draw(ranges, settings: dict, scenario, start: int, n: int):
    return sample_trials(
        settings["seed"], n, ranges, settings["initial_error"],
        estimate_t=scenario.translate, estimate_k=scenario.rotate, start=start,
    )  # fmt: skip


def _reachable(plant: Any, trials) -> np.ndarray:
    """Per-trial: can the plant run it (`Plant.reachable`; the MJX reset IK)."""
    return np.asarray(plant.reachable(trials), bool)


def chunk_compute(plant, gains, scenario, settings: dict, progress=None, clock=None,
                  executables=None):  # fmt: skip
    """``compute(trials, n)`` for `runner.run_chunked`: the per-trial reductions of a chunk.

    ``executables``: the calls from `precompile`, if any. ``clock``, a dict,
    accumulates ``compute_s`` (the whole call),
    ``segments_s`` (its loop over segments), ``device_wait_s`` (blocked on a
    segment's outputs) and ``host_reduce_s`` (reducing them).
    """
    clock = {} if clock is None else clock
    for key in ("compute_s", "segments_s", "device_wait_s", "host_reduce_s"):
        clock.setdefault(key, 0.0)
    seg = segmented(plant, settings)
    reduce = seg.reduce
    seg.executables = executables or {}
    chunk = settings["chunk"]
    devices = jax.devices()
    mesh = runner.trial_mesh(devices) if len(devices) > 1 else None
    data = scenario_data(scenario, chunk)
    data = runner.shard_trials(data, mesh) if mesh is not None else data
    angles = tuple(q for q in stats.estimated(scenario) if q != "pc_error")

    def compute(trials, n):
        t_in = time.perf_counter()
        trials = jax.device_get(trials)
        idx = np.minimum(np.arange(chunk), n - 1)  # pad to the chunk: one shape, one compile
        block = jax.tree_util.tree_map(lambda x: x[idx], trials)
        block = runner.shard_trials(block, mesh) if mesh is not None else block
        red = stats.TrialReducer(
            n, seg.n_rec, settings["record_hz"], report_index(settings), angles,
            settings["store_every"],
        )  # fmt: skip

        def consume(start, k, out, finite):  # in `stream`'s worker thread, in order
            t0 = time.perf_counter()
            out, finite = jax.device_get((out, finite))
            t1 = time.perf_counter()
            out = jax.tree_util.tree_map(lambda v: v[:n], out)
            red.add_summary(start, k, out, finite[:n], reduce.stride)
            clock["device_wait_s"] += t1 - t0
            clock["host_reduce_s"] += time.perf_counter() - t1
            if progress is not None:
                progress.advance(n, k)

        t_seg = time.perf_counter()
        seg.stream(gains, block, consume, data)
        clock["segments_s"] += time.perf_counter() - t_seg
        res = red.result()
        res["reachable"] = _reachable(plant, trials)
        clock["compute_s"] += time.perf_counter() - t_in
        return res

    return compute


def can_precompile() -> bool:
    """Whether `precompile` serves the run: one device (the sharded calls of several
    are other programs)."""
    return len(jax.devices()) == 1


def precompile(plant, gains, settings: dict, ranges, chunk: int, one=None) -> dict:
    """Compile the reset and the segment calls, one per segment length, at ``chunk``,
    and the trial sampler at the first chunk's size.

    Compiled in parallel threads (`runner.compile_in_parallel`; 13–15 s each
    for the analytic plant on an H100, 1–2 min for MJX), the run calls these
    executables (`runner.Segmented.executables`) for every scenario
    (`segmented`); with the persistent compilation cache on, a later run
    loads them from it. Call only where `can_precompile`.

    ``one``: a trial (a batch of one) or its shapes (`trial_shapes`, the default).

    Returns:
      ``{"init": reset, periods: segment call}``, the ``Compiled``s.
    """
    sc = scenario_of(settings, settings["scenarios"][0])  # any: they are data
    sample = sampler(plant, ranges, settings, sc)
    one = trial_shapes(ranges, settings, sc) if one is None else one
    seg = segmented(plant, settings)
    jobs = seg.precompile(gains, one, chunk, scenario_data(sc, 1))
    # And the sampler at the first chunk's size (4 s to compile, as long on a GPU host).
    first = min(chunk, settings["trials"])
    jobs.append(lambda: jax.block_until_ready(sample(0, first)))
    done, wall = runner.compile_in_parallel(jobs)
    print(f"compiled {len(jobs)} calls in {wall:.1f} s")
    return dict(zip(["init", *sorted(set(seg.lengths()))], done[:-1], strict=True))


def _chunk_dir(out: Path, name: str) -> Path:
    return out / "chunks" / name


def run(out, settings: dict, plant, ranges, progress_factory=None, phases=None) -> dict:
    """Run (or resume) a study into ``out`` and write its summary.

    Args:
      out: the study's directory.
      settings: from `settings_for`; a ``chunk`` of None is chosen by
        `auto_chunk` (or adopted from a study already in ``out``).
      plant, ranges: the plant and its trial ranges (`jaxident.cli.make_plant`).
      progress_factory: ``f(total_trials, n_periods, steps_per_period, done)``
        returning a `jaxident.progress.Progress`, or None for none.
      phases: a dict that receives the wall time of each phase [s]:
        ``compile`` (`precompile`, and choosing the chunk), ``run_<scenario>`` (each
        scenario's chunks: drawing the trials, `chunk_compute`, writing;
        their compilation where not precompiled), within the runs
        ``compute``, ``segments``, ``device_wait`` and ``host_reduce``
        (`chunk_compute`'s clock), and ``summary``.

    Returns:
      The summary (also written to ``out/summary.json``).
    """
    out = Path(out)
    phases = {} if phases is None else phases
    tick = time.perf_counter()
    settings = prepare(out, settings)
    gains = gains_of(settings)
    validation.check_gains(gains)
    horizon = horizon_of(settings)
    scenarios = [scenario_of(settings, n) for n in settings["scenarios"]]
    precompiled_at, executables = None, {}  # the chunk `precompile` compiled for, and what
    # The figures' module takes 0.5–2 s to import: in a thread, while XLA compiles.
    threading.Thread(target=importlib.import_module, args=("matplotlib.figure",)).start()
    if settings["chunk"] is None:  # a new study: every scenario to run
        sc = scenarios[0]
        seg = segmented(plant, settings)
        one = trial_shapes(ranges, settings, sc)
        n_store = len(stats.SERIES) * (settings["samples"] // settings["store_every"] + 1) + 48
        call = None
        if can_precompile():  # all calls at the candidate at once; one gives the analysis
            precompiled_at, _ = chunk_candidate(settings["plant"], settings["trials"])
            executables = precompile(plant, gains, settings, ranges, precompiled_at, one)
            call = executables[seg.segment]
        chunk, info = auto_chunk(
            settings["plant"], seg, gains, one, settings["trials"], n_store, call,
            scenario_data(sc, 1),
        )  # fmt: skip
        settings = {**settings, "chunk": chunk}
        print(
            f"--chunk auto: {chunk} trials ({info['bytes_per_trial']:.3g} B a trial, "
            f"{info['fit']:.3g} would fit, cap {info['cap']})",
            flush=True,
        )
    elif settings["chunk"] % len(jax.devices()):
        raise ValueError(f"--chunk must be a multiple of the {len(jax.devices())} devices")
    out.mkdir(parents=True, exist_ok=True)
    if not (out / SETTINGS).exists():
        write_json(out / SETTINGS, settings, indent=1)

    n, chunk = settings["trials"], settings["chunk"]
    done_of = {}
    for sc in scenarios:
        idx = _chunk_dir(out, sc.name) / "index.json"
        starts = json.loads(idx.read_text())["chunks"] if idx.exists() else []
        done_of[sc.name] = sum(min(chunk, n - int(s)) for s in starts)
    done = sum(done_of.values())
    todo = [sc for sc in scenarios if done_of[sc.name] < n]
    if todo and can_precompile() and precompiled_at != chunk:
        executables = precompile(plant, gains, settings, ranges, chunk)
    tick = _phase(phases, "compile", tick)
    n_rec, per = horizon.layout(plant.dt)
    progress = None
    if progress_factory is not None:
        progress = progress_factory(n * len(scenarios), n_rec, per, done)
    clock = {}
    try:
        for sc in scenarios:
            compute = chunk_compute(plant, gains, sc, settings, progress, clock, executables)
            label = lambda d, _n, name=sc.name: progress.chunk_done(name) if progress else None
            runner.run_chunked(
                plant,
                gains,
                sc,
                horizon,
                _chunk_dir(out, sc.name),
                n,
                chunk,
                sampler(plant, ranges, settings, sc),
                progress=label,
                compute=compute,
                settings={"segment": settings["segment"], "seed": settings["seed"]},
            )
            tick = _phase(phases, f"run_{sc.name}", tick)
    finally:
        if progress is not None:
            progress.close()
    phases.update({k.removesuffix("_s"): round(v, 3) for k, v in clock.items()})
    summary = summarize(out)
    _phase(phases, "summary", tick)
    return summary


def _phase(phases: dict, name: str, since: float) -> float:
    """Record the seconds since ``since`` as phase ``name``; returns now."""
    now = time.perf_counter()
    phases[name] = round(now - since, 3)
    return now


def format_phases(phases: dict) -> str:
    """One line: each phase's seconds."""
    return ", ".join(f"{k} {v:.1f} s" for k, v in phases.items())


def record_timing(out, wall_s: float, phases: dict | None = None) -> None:
    """Append this invocation's wall time (and its `run` phases) to ``out/timing.json``
    (kept out of the summary: timings differ between runs that agree bit for bit)."""
    path = Path(out) / "timing.json"
    runs = json.loads(path.read_text())["runs"] if path.exists() else []
    row = {"wall_s": float(wall_s), **({"phases_s": phases} if phases else {})}
    write_json(path, {"runs": [*runs, row]}, indent=1)


def load_results(out, name: str, series: bool = False, keys=None) -> dict[str, np.ndarray]:
    """One scenario's per-trial results, in trial order.

    Args:
      series: also load the ``series_*`` arrays (the largest part).
      keys: load only these arrays (overrides ``series``).
    """
    d = _chunk_dir(Path(out), name)
    index = json.loads((d / "index.json").read_text())
    parts = []
    for s in sorted(index["chunks"], key=int):
        with np.load(d / index["chunks"][s]) as z:
            if keys is not None:
                names = [k for k in keys if k in z.files]
            else:
                names = [k for k in z.files if k != "wall_s"]
                names = [k for k in names if series or not k.startswith("series")]
            parts.append({k: z[k] for k in names})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def summarize(out) -> dict:
    """Write ``summary.json``, ``summary.md``, the CDF and band figures of a finished study."""
    out = Path(out)
    settings = load_settings(out)
    summary = {"settings": settings, "scenarios": {}}
    finals, missing = {}, []
    for name in settings["scenarios"]:
        sc = scenario_of(settings, name)
        res = load_results(out, name)
        if res["trial_index"].size != settings["trials"]:
            missing.append(name)
            continue
        ok = res["reachable"]
        use = {k: v[ok] for k, v in res.items()}
        s = stats.summarize(use, sc, settings["seed"], use["trial_index"])
        s["unreachable_trials"] = [int(i) for i in res["trial_index"][~ok]]
        summary["scenarios"][name] = s
        fin = use["finite"]
        finals[name] = {q: use[f"{q}_at_report"][fin] for q in stats.estimated(sc)}
    if missing:
        raise ValueError(f"{out}: scenarios {missing} are not finished; rerun the study")
    write_json(out / "summary.json", summary, indent=1)
    (out / "summary.md").write_text(markdown(summary))
    report.plot_cdf(out / "cdf.png", finals, settings["report_s"])
    for name in settings["scenarios"]:
        plot_study_bands(out, name, settings)
    return summary


def plot_study_bands(out: Path, name: str, settings: dict) -> None:
    """The stored error series of a scenario as 5–50–95 % bands (all trials if ≤ 100)."""
    import matplotlib.pyplot as plt

    sc = scenario_of(settings, name)
    flags = load_results(out, name, keys=("finite", "reachable"))
    keep = flags["finite"] & flags["reachable"]
    qs = stats.estimated(sc)
    # The errors' series and their bounds' (absent in a study from before §2.9),
    # the bulk of a study's data.
    names = [f"series_{x}" for q in qs for x in (q, stats.BOUND_OF[q])]
    loaded = load_results(out, name, keys=names).items()
    series = {k: v if keep.all() else v[keep] for k, v in loaded}
    bands = int(keep.sum()) > report.BAND_ABOVE
    pct = _band_percentiles(series) if bands else {}
    fig, axes = plt.subplots(len(qs), 1, figsize=(6, 2.2 * len(qs)), sharex=True, squeeze=False)
    for ax, q in zip(axes[:, 0], qs, strict=True):
        y = series[f"series_{q}"]
        t = np.arange(y.shape[1]) * settings["store_every"] / settings["record_hz"]
        if bands:
            report.plot_bands(ax, t, y, pct[f"series_{q}"])
        elif y.shape[0]:
            ax.plot(t, y.T, color="0.7", lw=0.6)
            ax.plot(t, y.mean(0), color="k", lw=1.5)
        b = f"series_{stats.BOUND_OF[q]}"
        if b in series and series[b].size:
            report.plot_bound(ax, t, series[b], pct.get(b))
        ax.set_ylabel(report._NAMES[q])
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    axes[0, 0].set_title(f"{name}: {int(keep.sum())} finite trials")
    fig.tight_layout()
    fig.savefig(out / f"{name}_bands.png", dpi=120)
    plt.close(fig)


def _band_percentiles(series: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """`report.BAND_PERCENTILES` of each (trials × samples) series over the trials.

    On an accelerator, sorting there takes milliseconds (on a GPU host's cores
    NumPy took about a second a scenario at 65 536 trials); on a CPU, in
    threads (NumPy's partition releases the GIL). The same order statistics,
    interpolated in float32 on the device: a figure's values, not a table's.
    """
    if _backend() == "cpu":
        pct = lambda v: report.percentiles(v, report.BAND_PERCENTILES)
        with ThreadPoolExecutor(max_workers=max(1, len(series))) as pool:
            return dict(zip(series, pool.map(pct, series.values()), strict=True))
    import jax.numpy as jnp

    qs = jnp.asarray(report.BAND_PERCENTILES, jnp.float32)
    return {k: np.asarray(jnp.nanpercentile(jnp.asarray(v), qs, axis=0)) for k, v in series.items()}


def _row(d: dict | None) -> str:
    if d is None:
        return "| — | — | — | — | — | — | — |"
    return (
        "| "
        + " | ".join(f"{d[k]:.4g}" for k in ("mean", "std", "p5", "p50", "p95", "p99", "max"))
        + " |"
    )


def markdown(summary: dict) -> str:
    """summary.md: the distribution tables of a study."""
    st = summary["settings"]
    at = st["report_s"]
    lines = [
        f"# jaxident study — plant `{st['plant']}`",
        "",
        f"{st['trials']} trials per scenario, seed {st['seed']}, {st['horizon_s']:g} s at "
        f"{st['control_hz']:g} Hz, chunk {st['chunk']}, initial error {st['initial_error']:g} "
        f"rad. Statistics over the finite trials; radians, metres, newtons.",
        "",
        f"## Errors at {at:g} s",
        "",
        "| scenario | error | mean | std | p5 | p50 | p95 | p99 | max | worse than start |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summary["scenarios"].items():
        for q, d in s["errors"].items():
            w = s["worse_than_start"][q]
            lines.append(
                f"| {name} | {report._NAMES[q]} {_row(d['at_report'])} "
                f"{'—' if w is None else f'{w:.4f}'} |"
            )
    lines += [
        "",
        "## Convergence, peaks, failures",
        "",
        "Convergence: the first time from which the estimated angles stay below "
        f"{stats.CONVERGED_THETA} rad and ‖p_c − p̂_c‖ below {stats.CONVERGED_PC} m.",
        "",
        "| scenario | quantity | mean | std | p5 | p50 | p95 | p99 | max |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summary["scenarios"].items():
        lines.append(f"| {name} | convergence time [s] {_row(s['convergence']['time_s'])}")
        lines.append(f"| {name} | peak force [N] {_row(s['peak_force_N'])}")
        lines.append(f"| {name} | peak joint speed [rad/s] {_row(s['peak_qdot_rad_s'])}")
    lines += [
        "",
        "| scenario | finite | never converged | non-finite trials | joint-limit trials "
        "| min margin |",
        "|---|---|---|---|---|---|",
    ]
    show = lambda idx: (
        "none" if not idx else ", ".join(map(str, idx[:20])) + (" …" if len(idx) > 20 else "")
    )
    for name, s in summary["scenarios"].items():
        never = s["convergence"]["fraction_never"]
        mm = s["min_margin"]
        lines.append(
            f"| {name} | {s['n_finite']}/{s['n_trials']} | "
            f"{'—' if never is None else f'{never:.4f}'} | {show(s['nonfinite_trials'])} | "
            f"{show(s['joint_limit_trials'])} | {'—' if mm is None else f'{mm:.3f}'} |"
        )
    covs = {name: s.get("coverage", {}) for name, s in summary["scenarios"].items()}
    lines += ["", *report.coverage_table(covs)]
    lines += ["", f"## The {stats.N_WORST} worst trials (seed, index: value)", ""]
    for name, s in summary["scenarios"].items():
        for key, rows in s["worst"].items():
            cells = ", ".join(f"({r['seed']}, {r['index']}: {r['value']:.4g})" for r in rows)
            lines.append(f"- {name}, {key}: {cells}")
    lines += [
        "",
        "Replay one: `jaxident replay DIR --scenario NAME --trial INDEX`.",
    ]
    return "\n".join(lines) + "\n"
