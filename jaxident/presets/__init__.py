"""Gain presets shipped with the package, as data (``--gains NAME``; docs/TUNING.md).

``paper`` is the paper's gains (`jaxident.types.paper_gains`, no file); every
other name is a JSON file next to this module in the schema that
`jaxident.gains_io.check_preset` reads: the gains, the command, seeds, date
and versions that made them, and their held-out table.
"""

from __future__ import annotations

from pathlib import Path

PAPER = "paper"
# Name -> file next to this module: ``tuned`` is the newest version of the
# preset (`jaxident.studies.preset.VERSIONS`); a version it replaced stays
# here under its own name (``tuned-<date>``), the start of the next one's recipe.
FILES = {"tuned": "tuned.json", "tuned-2026-12-18": "tuned-2026-12-18.json"}
NAMES = (PAPER, *FILES)


def path(name: str) -> Path:
    """The file of preset ``name``.

    Raises:
      ValueError: for ``paper`` (no file) or an unknown name, listing the valid ones.
    """
    if name not in FILES:
        raise ValueError(
            f"no preset file called {name!r}; presets with a file: {', '.join(FILES)} "
            f"({PAPER!r} is the paper's gains)"
        )
    return Path(__file__).with_name(FILES[name])


__all__ = ["FILES", "NAMES", "PAPER", "path"]
