"""Batched closed-loop runs: vmap over trials, shard over devices, chunk to host."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxident.rollout import Horizon, all_finite, rollout
from jaxident.scenarios import Scenario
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


def compiled_batch(plant: Any, scenario: Scenario, horizon: Horizon) -> Callable:
    """The jitted batched rollout, cached per (plant, scenario, horizon)."""
    key = (plant, scenario, horizon)
    if key not in _COMPILED:
        _COMPILED[key] = jax.jit(batched_rollout(plant, scenario, horizon))
    return _COMPILED[key]


def run(
    plant: Any,
    gains: Gains,
    trials: TrialParams,
    scenario: Scenario,
    horizon: Horizon = Horizon(),
    devices=None,
) -> tuple[Trace, np.ndarray, float]:
    """Run a batch of trials and bring the decimated traces to the host.

    With more than one device the trial axis is sharded over a 1-D mesh (the
    batch must divide evenly; pad the batch otherwise).

    Returns:
      The trace as NumPy arrays (trials × samples × …), the per-trial
      ``all_finite`` flags, and the wall time in seconds (compilation included).
    """
    fn = compiled_batch(plant, scenario, horizon)
    devices = jax.devices() if devices is None else devices
    n = jax.tree_util.tree_leaves(trials)[0].shape[0]
    if len(devices) > 1:
        if n % len(devices):
            raise ValueError(
                f"{n} trials do not split evenly over {len(devices)} devices; "
                f"use a multiple of {len(devices)}"
            )
        trials = shard_trials(trials, trial_mesh(devices))
    t0 = time.perf_counter()
    trace, finite = fn(gains, trials)
    trace = jax.tree_util.tree_map(np.asarray, jax.block_until_ready(trace))
    return trace, np.asarray(finite), time.perf_counter() - t0
