"""Gains as JSON: the format of ``tuned.json`` and of ``--gains`` / ``--start-gains`` files."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxident.types import Gains, paper_gains


def gains_json(g: Gains, names: Sequence[str] | None = None) -> dict:
    """JSON-ready values (lists for Q and R) of the named gains (default: all)."""
    names = g._fields if names is None else names
    return {n: np.asarray(getattr(g, n), np.float64).tolist() for n in names}


def gains_from_json(values: dict) -> Gains:
    """The paper's gains with the entries of ``values`` (as written by `gains_json`).

    Raises:
      ValueError: for a name that is not a gain; the message lists the valid names.
    """
    g = paper_gains()
    if not isinstance(values, dict):
        raise ValueError(f"gains must be a JSON object of name: value, got {type(values).__name__}")
    unknown = sorted(set(values) - set(g._fields))
    if unknown:
        raise ValueError(f"unknown gains {unknown}; valid: {', '.join(g._fields)}")
    return g._replace(**{k: jnp.asarray(v, getattr(g, k).dtype) for k, v in values.items()})


def gains_from_file_data(data) -> Gains:
    """The gains of a parsed gains file: its ``tuned``, else ``gains``, else top-level entries."""
    if not isinstance(data, dict):
        raise ValueError(f"a gains file holds a JSON object, got {type(data).__name__}")
    return gains_from_json(data.get("tuned", data.get("gains", data)))


def load_gains(path: str | Path | None) -> Gains:
    """Paper gains, overridden by the gains of a JSON file (see `gains_from_file_data`).

    Raises:
      OSError: if the file cannot be read.
      ValueError: naming the file, for invalid JSON or unknown gains.
    """
    if path is None:
        return paper_gains()
    text = Path(path).read_text()
    try:
        return gains_from_file_data(json.loads(text))
    except ValueError as e:  # json.JSONDecodeError is a ValueError
        raise ValueError(f"{path}: {e}") from None
