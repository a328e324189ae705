"""Packaging: every package is listed, each model file exists once, the wheel ships it."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from jaxident import models, presets

ROOT = Path(__file__).resolve().parents[1]
CONFIG = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_package_is_listed():
    found = {
        ".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "jaxident").rglob("__init__.py")
    }
    listed = set(CONFIG["packages"])
    assert found - listed == set(), "add these to [tool.setuptools] packages in pyproject.toml"
    assert listed - found == {"jaxident.mjcf"}


def test_models_directory_is_the_mjcf_data_package():
    assert CONFIG["package-dir"] == {"jaxident.mjcf": "models"}
    assert (ROOT / "models" / models.MODEL_FILE).is_file()


def test_each_model_file_exists_once():
    names = [p.name for p in (ROOT / "models").glob("*.xml")]
    copies = [p for p in ROOT.rglob("*.xml") if p.name in names and ".git" not in p.parts]
    copies = [p for p in copies if not {"build", ".venv"} & set(p.relative_to(ROOT).parts)]
    assert sorted(p.relative_to(ROOT).parts[0] for p in copies) == ["models"] * len(names)


@pytest.mark.slow
def test_wheel_ships_the_model_and_finds_it(tmp_path):
    """Build the wheel, unpack it, import it from outside the checkout, load the model
    and the shipped gain preset."""
    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(tmp_path / "whl"), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    (wheel,) = (tmp_path / "whl").glob("jaxident-*.whl")
    with zipfile.ZipFile(wheel) as z:
        assert f"jaxident/mjcf/{models.MODEL_FILE}" in z.namelist()
        for name in presets.FILES.values():  # every version of the preset
            assert f"jaxident/presets/{name}" in z.namelist()
        z.extractall(tmp_path / "site")
    code = (
        "import jaxident.models as m, pathlib; p = m.model_path(); m.load_model(); "
        "from jaxident import gains_io, presets; gains_io.load_preset('tuned'); "
        f"site = pathlib.Path({str(tmp_path / 'site')!r}); "
        "assert site in p.parents, p; assert site in presets.path('tuned').parents; print('ok')"
    )
    env = dict(os.environ, PYTHONPATH=str(tmp_path / "site"))
    run = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert run.returncode == 0 and "ok" in run.stdout, run.stderr[-3000:]
