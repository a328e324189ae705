"""Process-wide JAX/XLA settings: the CPU scheduler flag and the compilation cache.

The only place that writes either. Importing `jaxident` calls
`apply_default_xla_flags` (and nothing else here): on a CPU, jaxlib 0.10
deadlocks on large vmapped MJX batches with XLA's concurrency-optimised
scheduler, so the package sets ``XLA_FLAGS`` to `CPU_XLA_FLAGS` unless the
user already set ``XLA_FLAGS`` or set ``JAXIDENT_NO_XLA_FLAGS=1``. The flag
only changes how XLA schedules CPU work, not what it computes. XLA reads
``XLA_FLAGS`` when JAX creates its first backend, so the package must be
imported before the first JAX computation for the flag to apply.

`enable_compilation_cache` turns on JAX's persistent compilation cache; the
``jaxident`` command calls it, library code never does.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from pathlib import Path

CPU_XLA_FLAGS = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
OPT_OUT_ENV = "JAXIDENT_NO_XLA_FLAGS"
CACHE_ENV = "JAXIDENT_CACHE_DIR"


def apply_default_xla_flags(environ: MutableMapping[str, str] | None = None) -> bool:
    """Set ``XLA_FLAGS`` to `CPU_XLA_FLAGS` unless the user chose flags or opted out.

    Args:
      environ: the environment to edit (default: ``os.environ``).

    Returns:
      True if ``XLA_FLAGS`` was set by this call.
    """
    env = os.environ if environ is None else environ
    if "XLA_FLAGS" in env or env.get(OPT_OUT_ENV, "") not in ("", "0"):
        return False
    env["XLA_FLAGS"] = CPU_XLA_FLAGS
    return True


def xla_flags(*extra: str) -> str:
    """`CPU_XLA_FLAGS` with ``extra`` flags, for the environment of a subprocess."""
    return " ".join((*extra, CPU_XLA_FLAGS))


def default_cache_dir() -> str:
    """``$JAXIDENT_CACHE_DIR``, else ``~/.cache/jaxident/jax``."""
    return os.environ.get(CACHE_ENV) or str(Path.home() / ".cache" / "jaxident" / "jax")


def enable_compilation_cache(
    path: str | None = None,
    min_compile_time_s: float | None = 0.5,
    min_entry_size_bytes: int | None = None,
) -> None:
    """Turn on JAX's persistent compilation cache so a second run does not recompile.

    Args:
      path: cache directory (default: `default_cache_dir`).
      min_compile_time_s: compilations faster than this are not cached
        (None: JAX's own default).
      min_entry_size_bytes: smaller executables are not cached (None: JAX's default).
    """
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path or default_cache_dir()))
    if min_compile_time_s is not None:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_time_s)
    if min_entry_size_bytes is not None:
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", min_entry_size_bytes)
