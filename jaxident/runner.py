"""Batched closed-loop runs: vmap over trials, shard over devices, chunk to host."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxident.rollout import Horizon, all_finite, initial_carry, period_body, rollout
from jaxident.scenarios import Scenario, ScenarioData
from jaxident.types import Gains, Trace, TrialParams


def batched_rollout(plant: Any, scenario: Scenario, horizon: Horizon) -> Callable:
    """``f(gains, trials) -> (Trace, all_finite)`` vmapped over the trial axis (not jitted)."""

    def one(gains: Gains, trial: TrialParams):
        trace = rollout(plant, gains, trial, scenario, horizon)
        return trace, all_finite(trace)

    return jax.vmap(one, in_axes=(None, 0))


def trial_mesh(devices=None) -> Mesh:
    """A 1-D mesh named ``"trials"`` over the given (default: all) devices."""
    devices = jax.devices() if devices is None else devices
    return Mesh(np.asarray(devices), ("trials",))


def shard_trials(trials: TrialParams, mesh: Mesh) -> TrialParams:
    """Place the leading (trial) axis of every leaf across the mesh."""
    sharding = NamedSharding(mesh, PartitionSpec("trials"))
    return jax.device_put(trials, sharding)


_COMPILED: dict = {}


def compiled_mixed_batch(plant: Any, horizon: Horizon) -> Callable:
    """``jit(f(gains, trials, scenario_data))``, vmapped over trials and their scenarios."""
    key = (plant, "mixed", horizon)
    if key not in _COMPILED:

        def one(gains: Gains, trial: TrialParams, scenario: ScenarioData):
            trace = rollout(plant, gains, trial, scenario, horizon)
            return trace, all_finite(trace)

        _COMPILED[key] = jax.jit(jax.vmap(one, in_axes=(None, 0, 0)))
    return _COMPILED[key]


def compiled_batch(plant: Any, scenario: Scenario, horizon: Horizon) -> Callable:
    """The jitted batched rollout, cached per (plant, scenario, horizon)."""
    key = (plant, scenario, horizon)
    if key not in _COMPILED:
        _COMPILED[key] = jax.jit(batched_rollout(plant, scenario, horizon))
    return _COMPILED[key]


# Trials per device in one call. A trial's result is bit-identical whichever
# batch it is requested in as long as this stays the same: XLA may round
# differently for another batch shape (float32 rounding, ~1e-6 relative).
DEFAULT_CHUNK = 40


def _take(trials: TrialParams, idx: np.ndarray) -> TrialParams:
    return jax.tree_util.tree_map(lambda x: x[idx], trials)


def run(
    plant: Any,
    gains: Gains,
    trials: TrialParams,
    scenario: Scenario,
    horizon: Horizon = Horizon(),
    devices=None,
    chunk: int = DEFAULT_CHUNK,
    segment: int | None = None,
    progress=None,
) -> tuple[Trace, np.ndarray, float]:
    """Run a batch of trials and bring the decimated traces to the host.

    The batch is cut into calls of ``chunk`` trials per device (the last one
    padded by repeating its final trial), so every call has the same shape:
    one compilation, and a trial's result does not depend on the batch it
    was requested in. With more than one device each call shards the trial
    axis over a 1-D mesh.

    Args:
      segment: if set, each chunk runs the horizon in calls of ``segment``
        recording periods (`Segmented`), so control comes back to the host
        (and to ``progress``) between them; None: one call per chunk.
      progress: optional object with ``advance(trials, periods)`` (see
        `jaxident.progress.Progress`), told after every call.

    Returns:
      The trace as NumPy arrays (trials × samples × …), the per-trial
      ``all_finite`` flags, and the wall time in seconds (compilation included).
    """
    if segment is not None:
        seg = Segmented(plant, horizon, segment, scenario)
        call = lambda block, keep: seg.run(gains, block, progress=progress, keep=keep)
    else:
        fn = compiled_batch(plant, scenario, horizon)
        call = _whole(lambda block: fn(gains, block), horizon.layout(plant.dt)[0], progress)
    return _call_in_chunks(call, trials, devices, chunk, progress)


def _whole(fn, n_rec, progress):
    """A one-call-per-chunk ``call(block, keep)`` that reports the chunk to ``progress``."""

    def call(block, keep):
        out = fn(block)
        if progress is not None:
            jax.block_until_ready(out)
            progress.advance(keep, n_rec)
        return out

    return call


def _call_in_chunks(call, batch, devices, chunk, progress=None):
    """``call(block, keep)`` on fixed-shape blocks of ``chunk`` × devices rows of ``batch``
    (padded; ``keep`` of its rows are real trials)."""
    if chunk <= 0:
        raise ValueError(f"chunk must be a positive number of trials, got {chunk}")
    devices = jax.devices() if devices is None else list(devices)
    mesh = trial_mesh(devices) if len(devices) > 1 else None
    batch = jax.device_get(batch)  # cut blocks on the host: no per-leaf gather to compile
    n = jax.tree_util.tree_leaves(batch)[0].shape[0]
    per_call = chunk * len(devices)
    t0 = time.perf_counter()
    traces, flags = [], []
    for start in range(0, n, per_call):
        idx = np.minimum(np.arange(start, start + per_call), n - 1)
        block = _take(batch, idx)
        if mesh is not None:
            block = shard_trials(block, mesh)
        elif devices:
            block = jax.device_put(block, devices[0])
        keep = min(per_call, n - start)
        trace, finite = call(block, keep)
        traces.append(jax.tree_util.tree_map(lambda x, k=keep: np.asarray(x)[:k], trace))
        flags.append(np.asarray(finite)[:keep])
        if progress is not None and hasattr(progress, "chunk_done"):
            progress.chunk_done()
    trace = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *traces)
    return trace, np.concatenate(flags), time.perf_counter() - t0


def run_scenarios(
    plant: Any,
    gains: Gains,
    runs: Sequence[tuple[Scenario, TrialParams]],
    horizon: Horizon = Horizon(),
    devices=None,
    chunk: int | None = None,
    segment: int | None = None,
    progress=None,
) -> tuple[list[tuple[Trace, np.ndarray]], float]:
    """Several scenarios' trials in one batch: one compilation, one pass over time.

    The scenarios become per-trial data (`ScenarioData`), so at small batches,
    where a rollout's wall time is its number of sequential steps, the
    experiments cost about as much as one. Same chunking as `run`, with
    ``chunk`` defaulting to ``DEFAULT_CHUNK`` × the number of scenarios; a
    trial's result agrees with `run`'s to float32 rounding (another batch
    shape), not bit for bit. ``segment`` and ``progress`` as in `run`.

    Returns:
      [(trace, all_finite) per scenario, in order], and the wall time [s].
    """
    counts = [int(jax.tree_util.tree_leaves(t)[0].shape[0]) for _, t in runs]
    host = [jax.device_get(t) for _, t in runs]
    trials = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *host)
    data = ScenarioData.stack([sc for sc, _ in runs], counts)
    chunk = DEFAULT_CHUNK * len(runs) if chunk is None else chunk
    if segment is not None:
        seg = Segmented(plant, horizon, segment)
        call = lambda block, keep: seg.run(gains, *block, progress=progress, keep=keep)
    else:
        fn = compiled_mixed_batch(plant, horizon)
        call = _whole(lambda block: fn(gains, *block), horizon.layout(plant.dt)[0], progress)
    trace, finite, wall = _call_in_chunks(call, (trials, data), devices, chunk, progress)
    bounds = np.cumsum([0] + counts)
    out = [
        (jax.tree_util.tree_map(lambda x, a=a, b=b: x[a:b], trace), finite[a:b])
        for a, b in zip(bounds[:-1], bounds[1:], strict=True)
    ]
    return out, wall


def _batch_of(tree, batch: int):
    """Shapes of ``batch`` copies of a batch of one (arrays or ``jax.ShapeDtypeStruct``
    leaves; returns ``ShapeDtypeStruct`` leaves)."""
    grow = lambda x: jax.ShapeDtypeStruct((batch, *x.shape[1:]), x.dtype)
    return jax.tree_util.tree_map(grow, tree)


class Segmented:
    """A batched rollout run as a sequence of calls of ``segment`` recording periods.

    The first call builds the carry (`rollout.initial_carry`), each later one
    is ``jit(vmap(scan(rollout.period_body, carry, length=segment)))`` from
    the carry the previous call returned, so control comes back to the host
    between segments (progress, streaming) while the arithmetic of every
    control step is the one `rollout` scans. On the CPU the concatenated
    trace equals `rollout`'s bit for bit (tests/test_study.py); elsewhere
    treat it as equal to float rounding, and keep ``segment`` fixed within a
    study (it is recorded with the chunk).

    Args:
      plant: the plant.
      horizon: static timing; its samples are cut into segments of
        ``segment`` periods (the last one shorter if they do not divide).
      segment: recording periods per call.
      scenario: a static `Scenario`, or None to take per-trial `ScenarioData`
        as a third argument (mixed batches, as `run_scenarios`).
      reduce: optional ``reduce(trace) -> pytree`` applied on the device to
        one trial's segment trace before it comes back (to bring back less
        than the whole trace); ``all_finite`` is taken before it.
    """

    def __init__(self, plant, horizon: Horizon, segment: int, scenario=None, reduce=None):
        if segment <= 0:
            raise ValueError(f"segment must be a positive number of periods, got {segment}")
        self.plant, self.horizon, self.scenario, self.reduce = plant, horizon, scenario, reduce
        self.n_rec, self.per = horizon.layout(plant.dt)
        self.segment = min(int(segment), self.n_rec)
        # Executables compiled ahead (`precompile`), by "init" or periods; the
        # calls without one go through `init_fn` / `advance_fn`.
        self.executables: dict = {}

    def init_fn(self) -> Callable:
        """``jit(vmap(initial_carry))`` over trials."""
        key = (self.plant, "init")
        if key not in _COMPILED:

            def one(trial):
                with jax.default_matmul_precision("highest"):
                    return initial_carry(self.plant, trial)

            _COMPILED[key] = jax.jit(jax.vmap(one))
        return _COMPILED[key]

    def advance_fn(self, periods: int) -> Callable:
        """``f(gains, carry, scenario_data) -> (carry, out, finite)`` for ``periods`` periods."""
        sc = self.scenario
        key = (self.plant, sc if sc is not None else "mixed", self.horizon, periods, self.reduce)
        if key not in _COMPILED:
            plant, horizon, reduce = self.plant, self.horizon, self.reduce

            def one(gains, carry, data):
                with jax.default_matmul_precision("highest"):
                    body = period_body(plant, gains, data if sc is None else sc, horizon, "period")
                    carry, trace = jax.lax.scan(body, carry, None, length=periods)
                out = trace if reduce is None else reduce(trace)
                return carry, out, all_finite(trace)

            in_axes = (None, 0, 0 if sc is None else None)
            _COMPILED[key] = jax.jit(jax.vmap(one, in_axes=in_axes))
        return _COMPILED[key]

    def lengths(self) -> list[int]:
        """The periods of each call, in order (the last one shorter if they do not divide)."""
        return [min(self.segment, self.n_rec - s) for s in range(0, self.n_rec, self.segment)]

    def stream(self, gains: Gains, trials: TrialParams, consume: Callable, data=None) -> None:
        """Run every segment; ``consume(first period, periods, out, finite)`` takes each
        (out on the device) in a worker thread, in order, while the next one runs.

        On a GPU the call of a segment holds its thread until it has run
        (XLA's GPU while loop reads its condition back on the host each
        iteration; measured on an H100, benchmarks/README.md), so the copy
        and the reduction of segment i must run in another thread to overlap
        the call of i + 1; on a CPU the call returns at once and the worker
        waits for the outputs instead. At most two segments' outputs are alive. An error in
        ``consume`` is raised here.
        """
        ex = self.executables
        carry = ex.get("init", self.init_fn())(trials)
        start, prev = 0, None
        with ThreadPoolExecutor(max_workers=1) as worker:
            for k in self.lengths():
                carry, out, finite = (ex[k] if k in ex else self.advance_fn(k))(gains, carry, data)
                if prev is not None:
                    prev.result()  # segment i − 1 consumed before i + 1 is called
                prev = worker.submit(consume, start, k, out, finite)
                start += k
            if prev is not None:
                prev.result()

    def run(self, gains, trials, data=None, progress=None, keep=None):
        """The whole horizon: (outputs concatenated over time, as NumPy; finite flags).

        ``progress.advance(keep, periods)`` is called after each segment
        (``keep``: the number of real trials in the block, default all).
        """
        outs, flags = [], []

        def consume(_, k, out, finite):
            out, finite = jax.device_get((out, finite))
            outs.append(out)
            flags.append(finite)
            if progress is not None:
                progress.advance(np.asarray(finite).shape[0] if keep is None else keep, k)

        self.stream(gains, trials, consume, data)
        finite = np.logical_and.reduce(flags)
        return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=1), *outs), finite

    def memory_bytes(self, gains: Gains, trial: TrialParams, batch: int, data=None) -> int:
        """Device memory of one segment call at ``batch`` trials, from XLA's memory analysis.

        Lowers and compiles the segment call for ``batch`` copies of the
        shapes of ``trial`` (a batch of one, or its shapes; nothing runs) and adds the
        arguments, twice the outputs and the temporaries of
        ``memory_analysis()`` (`stream` keeps one segment's outputs while
        the next runs). With the
        persistent compilation cache on, the later call at that batch loads
        this compilation instead of compiling again.
        """
        return planned_bytes(self.compile(gains, trial, batch, self.segment, data))

    def compile(self, gains: Gains, trial: TrialParams, batch: int, periods: int, data=None):
        """The segment call of ``periods`` periods compiled for ``batch`` copies of the
        shapes of ``trial`` (a batch of one; nothing runs), as the ``Compiled`` object.

        With the persistent compilation cache on, a later call of that shape
        loads this compilation instead of compiling again (`precompile`).
        """
        trials = _batch_of(trial, batch)
        dd = None if data is None else _batch_of(data, batch)
        carry = jax.eval_shape(self.init_fn(), trials)
        return self.advance_fn(periods).lower(gains, carry, dd).compile()

    def precompile(self, gains: Gains, trial: TrialParams, batch: int, data=None) -> list:
        """Jobs compiling the reset, then each segment length in increasing order, at
        ``batch`` (`compile`): no-argument callables to run in threads
        (`compile_in_parallel`), each returning its ``Compiled`` (which
        `executables` takes, by "init" and periods, for `stream` to call
        without tracing again)."""
        trials = _batch_of(trial, batch)
        jobs = [lambda: self.init_fn().lower(trials).compile()]
        for k in sorted(set(self.lengths())):
            jobs.append(lambda k=k: self.compile(gains, trial, batch, k, data))
        return jobs


def planned_bytes(compiled) -> int:
    """Device memory a compiled segment call plans for (`Segmented.memory_bytes`):
    arguments, twice the outputs, temporaries, from XLA's memory analysis."""
    m = compiled.memory_analysis()
    if m is None:
        raise ValueError("this backend gives no memory analysis: pass --chunk N")
    # Outputs twice: the previous segment's are still alive while the next
    # one runs (`Segmented.stream`); counting its carry again errs large.
    return int(m.argument_size_in_bytes + 2 * m.output_size_in_bytes + m.temp_size_in_bytes)


def compile_in_parallel(jobs: Sequence[Callable], workers: int | None = None) -> tuple[list, float]:
    """Run compilation jobs (`Segmented.precompile`) in threads.

    Returns:
      (each job's result, in order; the wall time [s]).

    XLA compiles with the GIL released, so the jobs overlap where the host
    has cores to spare (a GPU host compiling several scenarios' calls); on
    a small CPU they take about as long as one after another. ``workers``
    defaults to one thread a job, at most one a core (each compilation
    holds its own memory while it runs). A job's error is raised here.
    """
    t0 = time.perf_counter()
    workers = workers or max(1, min(len(jobs), os.cpu_count() or 1))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        results = [f.result() for f in [pool.submit(job) for job in jobs]]
    return results, time.perf_counter() - t0


def run_chunked(
    plant: Any,
    gains: Gains,
    scenario: Scenario,
    horizon: Horizon,
    out_dir,
    n_trials: int,
    chunk: int,
    sample: Callable[[int, int], TrialParams],
    devices=None,
    progress: Callable[[int, int], None] | None = None,
    compute: Callable[[TrialParams, int], dict[str, np.ndarray]] | None = None,
    settings: dict | None = None,
) -> dict:
    """Run ``n_trials`` in chunks, streaming each chunk's decimated traces to disk.

    Each finished chunk is written to ``out_dir/chunk_NNNNN.npz`` (written to a
    temporary name, then renamed, so a killed run never leaves a half chunk)
    and recorded in ``out_dir/index.json``; a rerun with the same arguments
    skips the chunks already on disk, so an interrupted run keeps what it
    finished. Only one chunk's traces are held in memory at a time.

    Args:
      sample: ``sample(start, n)`` draws trials ``start … start + n − 1``
        (e.g. ``lambda s, n: sample_trials(seed, n, start=s)``).
      chunk: trials per chunk and per device call.
      progress: optional callback ``progress(done_trials, n_trials)``.
      compute: optional ``compute(trials, n) -> {name: array}``: what to
        store for a chunk of ``n`` real trials (leading axis n). Default:
        the whole decimated trace of `run` at this chunk.
      settings: further settings that a rerun must match (recorded in the
        index next to the run's own).

    Returns:
      The index: ``{"n_trials", "chunk", "scenario", "chunks": {start: file}}``.
    """
    import json
    from pathlib import Path

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    index_path = out / "index.json"
    config = {
        "n_trials": n_trials,
        "chunk": chunk,
        "scenario": scenario.name,
        "horizon_s": horizon.seconds,
        "record_hz": horizon.record_hz,
        "dt": plant.dt,
        **(settings or {}),
    }
    index = {**config, "chunks": {}}
    if index_path.exists():
        old = json.loads(index_path.read_text())
        differ = [k for k in config if old.get(k) != config[k]]
        if differ:
            raise ValueError(
                f"{out} holds a run with different settings ({', '.join(differ)}); "
                "use another directory or delete it"
            )
        index["chunks"] = {k: v for k, v in old["chunks"].items() if (out / v).exists()}
    done = sum(min(chunk, n_trials - int(s)) for s in index["chunks"])
    for start in range(0, n_trials, chunk):
        if str(start) in index["chunks"]:
            continue
        n = min(chunk, n_trials - start)
        trials = sample(start, n)
        t0 = time.perf_counter()
        if compute is None:
            trace, finite, _ = run(plant, gains, trials, scenario, horizon, devices, chunk)
            arrays = {f: np.asarray(getattr(trace, f))[:n] for f in trace._fields}
            arrays["all_finite"] = finite[:n]
        else:
            arrays = compute(trials, n)
        name = f"chunk_{start:07d}.npz"
        tmp = out / (name + ".tmp.npz")
        np.savez(
            tmp,
            trial_index=np.arange(start, start + n),
            wall_s=time.perf_counter() - t0,
            **arrays,
        )
        tmp.replace(out / name)
        index["chunks"][str(start)] = name
        tmp_index = out / "index.json.tmp"
        tmp_index.write_text(json.dumps(index, indent=1))
        tmp_index.replace(index_path)
        done += n
        if progress is not None:
            progress(done, n_trials)
    return index


def load_chunks(out_dir) -> dict[str, np.ndarray]:
    """Concatenate the chunks of a `run_chunked` directory, in trial order."""
    import json
    from pathlib import Path

    out = Path(out_dir)
    index = json.loads((out / "index.json").read_text())
    parts = [np.load(out / index["chunks"][s]) for s in sorted(index["chunks"], key=int)]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0].files if k != "wall_s"}
