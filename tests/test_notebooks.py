"""The example notebooks run top to bottom at a reduced size, with outputs kept out of git."""

import os
from pathlib import Path

import pytest

from jaxident import jaxconfig

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


@pytest.mark.parametrize("name", ["01_rollout.ipynb", "02_monte_carlo.ipynb"])
def test_outputs_are_cleared(name):
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    assert all(c.get("outputs", []) == [] for c in nb.cells if c.cell_type == "code")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["01_rollout.ipynb", "02_monte_carlo.ipynb"])
def test_notebook_runs_small(name, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("JAXIDENT_NB_SMALL", "1")
    monkeypatch.setenv(
        "XLA_FLAGS",
        os.environ.get("XLA_FLAGS", jaxconfig.CPU_XLA_FLAGS),
    )
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    nbclient.NotebookClient(
        nb, timeout=900, resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
