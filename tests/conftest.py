"""Shared test configuration.

- A persistent compilation cache under the repository's ``.jax_cache/``
  (git-ignored), so that a rerun of the suite skips most XLA compiles;
  ``JAX_COMPILATION_CACHE_DIR`` overrides the location (e.g. a fresh
  directory to time a cold run).
- ``x64``: float64 with ``jax_numpy_rank_promotion="raise"``, for every
  comparison with a reference (NumPy, SciPy, finite differences).
- ``strict``: rank promotion raises, at the default precision.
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
