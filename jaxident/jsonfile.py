"""Results as JSON files, written whole or not at all."""

from __future__ import annotations

import json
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
