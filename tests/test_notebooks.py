"""The example notebooks: committed executed (at the reduced size below), and they still run.

The committed outputs are those of one execution at `REDUCED` sizes, so that
browsing the repository shows the figures; the slow test executes them again
at the same size.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from jaxident import jaxconfig

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
NAMES = ["01_rollout.ipynb", "02_monte_carlo.ipynb", "03_tuning.ipynb"]

# The environment that makes each notebook small (the notebooks read it).
REDUCED = {
    "JAXIDENT_NB_SMALL": "1",  # 01, 02: 2 s horizons, a few trials
    "JAXIDENT_NB_STEPS": "2",  # 03: two optimiser steps ...
    "JAXIDENT_NB_BATCH": "2",  # ... of two trials ...
    "JAXIDENT_NB_HORIZON": "0.2",  # ... of 0.2 s
    "JAXIDENT_NB_VAL_TRIALS": "2",
    "JAXIDENT_NB_OUT": "tuning_notebook",  # relative to the notebook's working directory
}
# No output may show where it was run (absolute paths of a machine).
_MACHINE_PATH = re.compile(r"(/work/|/tmp/|/home/|/root/|/Users/|[A-Z]:\\\\)")


def _read(name):
    nbformat = pytest.importorskip("nbformat")
    return nbformat.read(NOTEBOOKS / name, as_version=4)


@pytest.mark.parametrize("name", NAMES)
def test_committed_executed_with_figures(name):
    nb = _read(name)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1)), (
        "execute the notebook top to bottom once (at the REDUCED size) and commit it"
    )
    outputs = [o for c in code for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "no figure in the outputs"
    text = "".join(
        o.get("text", "") + "".join(v for k, v in o.get("data", {}).items() if k == "text/plain")
        for o in outputs
    )
    assert not _MACHINE_PATH.search(text), _MACHINE_PATH.search(text)


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs_at_reduced_size(name, tmp_path, monkeypatch):
    nbclient = pytest.importorskip("nbclient")
    for k, v in REDUCED.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", jaxconfig.CPU_XLA_FLAGS))
    nb = _read(name)
    nbclient.NotebookClient(
        nb, timeout=900, resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert any("image/png" in o.get("data", {}) for o in outputs)
    if name == "03_tuning.ipynb":
        assert (tmp_path / "tuning_notebook" / "tuned.json").exists()
