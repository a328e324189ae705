"""Batched closed-loop runs: vmap over trials, shard over devices, chunk to host."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxident.rollout import Horizon, all_finite, rollout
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
) -> tuple[Trace, np.ndarray, float]:
    """Run a batch of trials and bring the decimated traces to the host.

    The batch is cut into calls of ``chunk`` trials per device (the last one
    padded by repeating its final trial), so every call has the same shape:
    one compilation, and a trial's result does not depend on the batch it
    was requested in. With more than one device each call shards the trial
    axis over a 1-D mesh.

    Returns:
      The trace as NumPy arrays (trials × samples × …), the per-trial
      ``all_finite`` flags, and the wall time in seconds (compilation included).
    """
    fn = compiled_batch(plant, scenario, horizon)
    return _call_in_chunks(lambda block: fn(gains, block), trials, devices, chunk)


def _call_in_chunks(call, batch, devices, chunk):
    """``call`` on fixed-shape blocks of ``chunk`` × devices rows of ``batch`` (padded)."""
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
        trace, finite = call(block)
        keep = min(per_call, n - start)
        traces.append(jax.tree_util.tree_map(lambda x, k=keep: np.asarray(x)[:k], trace))
        flags.append(np.asarray(finite)[:keep])
    trace = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *traces)
    return trace, np.concatenate(flags), time.perf_counter() - t0


def run_scenarios(
    plant: Any,
    gains: Gains,
    runs: Sequence[tuple[Scenario, TrialParams]],
    horizon: Horizon = Horizon(),
    devices=None,
    chunk: int | None = None,
) -> tuple[list[tuple[Trace, np.ndarray]], float]:
    """Several scenarios' trials in one batch: one compilation, one pass over time.

    The scenarios become per-trial data (`ScenarioData`), so at small batches,
    where a rollout's wall time is its number of sequential steps, the
    experiments cost about as much as one. Same chunking as `run`, with
    ``chunk`` defaulting to ``DEFAULT_CHUNK`` × the number of scenarios; a
    trial's result agrees with `run`'s to float32 rounding (another batch
    shape), not bit for bit.

    Returns:
      [(trace, all_finite) per scenario, in order], and the wall time [s].
    """
    counts = [int(jax.tree_util.tree_leaves(t)[0].shape[0]) for _, t in runs]
    host = [jax.device_get(t) for _, t in runs]
    trials = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *host)
    data = ScenarioData.stack([sc for sc, _ in runs], counts)
    fn = compiled_mixed_batch(plant, horizon)
    chunk = DEFAULT_CHUNK * len(runs) if chunk is None else chunk
    trace, finite, wall = _call_in_chunks(
        lambda block: fn(gains, *block), (trials, data), devices, chunk
    )
    bounds = np.cumsum([0] + counts)
    out = [
        (jax.tree_util.tree_map(lambda x, a=a, b=b: x[a:b], trace), finite[a:b])
        for a, b in zip(bounds[:-1], bounds[1:], strict=True)
    ]
    return out, wall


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
        trace, finite, wall = run(plant, gains, trials, scenario, horizon, devices, chunk)
        arrays = {f: np.asarray(getattr(trace, f))[:n] for f in trace._fields}
        name = f"chunk_{start:07d}.npz"
        tmp = out / (name + ".tmp.npz")
        np.savez(
            tmp,
            all_finite=finite[:n],
            trial_index=np.arange(start, start + n),
            wall_s=wall,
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
