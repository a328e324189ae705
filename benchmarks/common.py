"""Shared benchmark plumbing: timing apart from compilation, memory, JSON, plots."""

from __future__ import annotations

import json
import platform
import resource
import statistics
import time
from pathlib import Path

import jax
import numpy as np


def environment() -> dict:
    """Device and library versions, recorded with every result."""
    import mujoco

    dev = jax.devices()[0]
    try:
        from importlib.metadata import version

        import mujoco.mjx as mjx  # noqa: F401

        mjx_version = version("mujoco-mjx")
    except Exception:  # pragma: no cover - mjx missing
        mjx_version = None
    return {
        "date": time.strftime("%Y-%m-%d"),
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
        "n_devices": jax.device_count(),
        "host_cpus": _cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "mujoco_mjx": mjx_version,
    }


def _cpu_count() -> int:
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        return os.cpu_count() or 1


def compile_fn(fn, *args):
    """Lower and compile ``fn`` for ``args``; returns (compiled, seconds)."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def time_call(compiled, *args, repeats: int = 3) -> dict:
    """Median and spread of ``repeats`` calls (after one warm-up), blocking on results."""
    jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return {
        "median_s": statistics.median(times),
        "min_s": min(times),
        "max_s": max(times),
        "repeats": repeats,
    }


def peak_memory_bytes() -> int | None:
    """Peak device memory where the backend reports it, else the process's peak RSS."""
    stats = jax.devices()[0].memory_stats() if hasattr(jax.devices()[0], "memory_stats") else None
    if stats and "peak_bytes_in_use" in stats:
        return int(stats["peak_bytes_in_use"])
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def compiled_memory_bytes(compiled) -> int | None:
    """Temporary + output bytes XLA planned for a compiled function, if known."""
    try:
        m = compiled.memory_analysis()
        return int(m.temp_size_in_bytes + m.output_size_in_bytes + m.argument_size_in_bytes)
    except Exception:
        return None


def write_json(path: Path, payload: dict, quiet: bool = False) -> None:
    """Write atomically (a killed run leaves the previous complete file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2, default=_default))
    tmp.replace(path)
    if not quiet:
        print(f"wrote {path}")


def _default(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(type(x))


def print_table(rows: list[dict], columns: list[str]) -> None:
    """A plain fixed-width table."""
    widths = [max(len(c), *(len(_cell(r.get(c))) for r in rows)) for c in columns]
    print("  ".join(c.rjust(w) for c, w in zip(columns, widths, strict=True)))
    for r in rows:
        print("  ".join(_cell(r.get(c)).rjust(w) for c, w in zip(columns, widths, strict=True)))


def _cell(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def throughput_series(payloads: list[dict]) -> dict[str, tuple[list, list]]:
    """Steps/s against batch from closed-loop JSON payloads, one series per
    (plant, device, horizon), batches sorted (a later row of a batch wins)."""
    series: dict[str, dict[int, float]] = {}
    for payload in payloads:
        device = payload["env"]["device"]
        for r in payload["rows"]:
            if "steps_per_s" in r:
                name = f"{r['plant']}, {device}, {r['horizon_s']:g} s"
                series.setdefault(name, {})[r["batch"]] = r["steps_per_s"]
    return {n: (sorted(d), [d[b] for b in sorted(d)]) for n, d in series.items()}


def plot_throughput(path: Path, series: dict[str, tuple[list, list]], ylabel: str) -> None:
    """Log-log throughput against batch size, one line per series."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    for name, (x, y) in series.items():
        ax.loglog(x, y, "o-", label=name)
    ax.set_xlabel("batch (trials)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
