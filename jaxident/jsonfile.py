"""Results as JSON files, written whole or not at all."""

from __future__ import annotations

import json
import time
from pathlib import Path


def write_json(path, data, indent: int = 2) -> Path:
    """Write ``data`` to ``path`` as JSON (NaN refused) through a temporary file renamed
    over it, so a run killed while writing leaves the previous version, never half a file.

    A long study calls it after each part it finishes (a gain set, a sensor
    count, an initial error), so a run cut short keeps what it had done.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=indent, allow_nan=False))
    tmp.replace(path)
    return path


def write_final(path, result: dict, t0: float) -> Path:
    """A study's last write: ``result["wall_s"]`` since ``t0`` (`time.perf_counter`),
    `write_json`, and a line saying so. A result without ``wall_s`` is a run cut short."""
    result["wall_s"] = time.perf_counter() - t0
    path = write_json(path, result)
    print(f"wrote {path} ({result['wall_s']:.0f} s)")
    return path
