"""Gains as JSON: the format of ``tuned.json``, of ``--gains`` / ``--start-gains`` files
and of the shipped presets (``--gains tuned``, `jaxident.presets`)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxident import presets
from jaxident.scenarios import DEFAULT_LOOP, LOOPS
from jaxident.types import Gains, paper_gains

# The schema of a preset file (`jaxident.presets`); a file that names another
# schema was written by another version and is refused.
PRESET_SCHEMA = "jaxident.gains-preset/1"
# What a preset file holds besides its gains (`check_preset`).
PRESET_KEYS = ("schema", "name", "description", "gains", "made_by", "heldout")
# Optional: the loop variant (`jaxident.scenarios.LOOPS`) the preset's gains are
# meant for and were validated with; commands that run a preset use it unless
# ``--loop`` says otherwise (`gains_loop`).
PRESET_LOOP_KEY = "loop"
REMAKE = "python -m jaxident.studies.preset make --out DIR"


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
    """The gains of a parsed gains file: a preset's ``gains`` (checked by `check_preset`
    when the file names a ``schema``), else its ``tuned``, else ``gains``, else top-level
    entries."""
    if not isinstance(data, dict):
        raise ValueError(f"a gains file holds a JSON object, got {type(data).__name__}")
    if "schema" in data:
        return gains_from_json(check_preset(data)["gains"])
    return gains_from_json(data.get("tuned", data.get("gains", data)))


def check_preset(data) -> dict:
    """``data`` if it is a preset in `PRESET_SCHEMA` with valid gains.

    Raises:
      ValueError: naming what is wrong and the command that remakes a preset.
    """
    fix = f"remake it with '{REMAKE}' (it writes DIR/preset.json)"
    if not isinstance(data, dict):
        raise ValueError(f"a preset file holds a JSON object, got {type(data).__name__}; {fix}")
    if data.get("schema") != PRESET_SCHEMA:
        raise ValueError(
            f"preset schema {data.get('schema')!r} is not {PRESET_SCHEMA!r} (written by another "
            f"version of jaxident?); {fix}"
        )
    missing = [k for k in PRESET_KEYS if k not in data]
    if missing:
        raise ValueError(f"preset is missing {', '.join(missing)}; {fix}")
    for key in ("gains", "made_by", "heldout"):
        if not isinstance(data[key], dict):
            raise ValueError(f"preset {key!r} must be a JSON object; {fix}")
    try:
        gains_from_json(data["gains"])
    except ValueError as e:
        raise ValueError(f"preset gains: {e}; {fix}") from None
    loop = data.get(PRESET_LOOP_KEY)
    if loop is not None and loop not in LOOPS:
        raise ValueError(
            f"preset {PRESET_LOOP_KEY!r} {loop!r} is not a loop variant ({', '.join(LOOPS)}); {fix}"
        )
    return data


def load_preset(name: str) -> tuple[Gains, dict | None]:
    """The gains of the shipped preset ``name`` and its file's data (None for ``paper``).

    Raises:
      ValueError: for an unknown name (listing `jaxident.presets.NAMES`) or a
        broken file.
    """
    if name == presets.PAPER:
        return paper_gains(), None
    if name not in presets.NAMES:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(presets.NAMES)}")
    path = presets.path(name)
    try:
        data = check_preset(json.loads(path.read_text()))
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    return gains_from_json(data["gains"]), data


def gains_loop(source: str | Path | None) -> str | None:
    """The loop variant that the gains of ``source`` (as `load_gains` reads it) are
    meant for: a preset's ``loop`` entry, None for the paper's gains, a preset
    that names no loop or a plain gains file (such as a ``tuned.json``).

    Raises:
      OSError: if a file cannot be read.
      ValueError: for invalid JSON or a broken preset file.
    """
    if source is None or (isinstance(source, str) and source in presets.NAMES):
        data = load_preset(presets.PAPER if source is None else source)[1]
    else:
        data = json.loads(Path(source).read_text())
        if not (isinstance(data, dict) and "schema" in data):
            return None
        data = check_preset(data)
    return None if data is None else data.get(PRESET_LOOP_KEY)


def loop_for(source: str | Path | None) -> str:
    """The loop to run the gains of ``source`` with: the one its preset names
    (`gains_loop`), else `jaxident.scenarios.DEFAULT_LOOP`."""
    return gains_loop(source) or DEFAULT_LOOP


def load_gains(path: str | Path | None) -> Gains:
    """The gains of a shipped preset (a str in `jaxident.presets.NAMES`; None is
    ``paper``) or paper gains overridden by a JSON file (see `gains_from_file_data`;
    a `Path` is always a file, so ``Path("./tuned")`` reads the file ``tuned``).

    Raises:
      OSError: if the file cannot be read.
      ValueError: naming the file, for invalid JSON or unknown gains.
    """
    if path is None or (isinstance(path, str) and path in presets.NAMES):
        return load_preset(presets.PAPER if path is None else path)[0]
    text = Path(path).read_text()
    try:
        return gains_from_file_data(json.loads(text))
    except ValueError as e:  # json.JSONDecodeError is a ValueError
        raise ValueError(f"{path}: {e}") from None
