"""Shared test configuration.

- A persistent compilation cache under the repository's ``.jax_cache/``
  (git-ignored), so that a rerun of the suite skips most XLA compiles;
  ``JAX_COMPILATION_CACHE_DIR`` overrides the location (e.g. a fresh
  directory to time a cold run).
- ``x64``: float64 with ``jax_numpy_rank_promotion="raise"``, for every
  comparison with a reference (NumPy, SciPy, finite differences).
- ``strict``: rank promotion raises, at the default precision.
- The files that take longest run first (`HEAVY_FIRST`): pytest-xdist hands
  whole files to its workers in collection order (``--no-loadscope-reorder``
  in pyproject.toml; by default it would order them by their number of
  tests), so a long file collected last would run alone at the end.
"""

from __future__ import annotations

import os
import pathlib

import jax
import pytest

from jaxident import jaxconfig

_REPO = pathlib.Path(__file__).resolve().parents[1]

jaxconfig.enable_compilation_cache(
    os.environ.get("JAX_COMPILATION_CACHE_DIR") or str(_REPO / ".jax_cache"),
    min_compile_time_s=0.0,
    min_entry_size_bytes=0,
)


@pytest.fixture
def x64():
    """Run the test in float64 with implicit rank promotion an error."""
    with jax.enable_x64(True), jax.numpy_rank_promotion("raise"):
        yield


@pytest.fixture
def strict():
    """Implicit rank promotion is an error (default precision)."""
    with jax.numpy_rank_promotion("raise"):
        yield


# Longest first (measured on 2 CPU cores, slow set): MJX rollouts over 30 s,
# MJX compilations, the notebooks.
HEAVY_FIRST = (
    "test_robot_accuracy.py",
    "test_worst_trials.py",
    "test_mjx_plant.py",
    "test_physics.py",
    "test_notebooks.py",
    "test_mjx_gradients.py",
    "test_baselines.py",
    "test_presets.py",
    "test_tuning.py",
)


def pytest_collection_modifyitems(config, items):
    """Files of `HEAVY_FIRST` first, in its order; the rest as collected."""
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
