"""Tuning checkpoints: arrays + JSON, resumable across versions of `Gains`.

``tests/data/tune_v0`` is a run directory written by the pickle-based
checkpoint of an earlier version after 2 of 4 steps, with the parameters of
the uninterrupted 4-step run (``expected.json``, same version). Resuming it,
or a new-format checkpoint that lacks a `Gains` field (as one written before
that field was added would), must end where the uninterrupted run did.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from jaxident import tuning
from jaxident.plants.analytic import AnalyticPlant
from jaxident.trials import TrialRanges
from jaxident.tuning import checkpoint

FIXTURE = Path(__file__).resolve().parent / "data" / "tune_v0"


def _resume(out: Path) -> tuning.TuneResult:
    cfg = tuning.TuneConfig.from_json(json.loads((out / tuning.CONFIG_FILE).read_text()))
    return tuning.tune(cfg, AnalyticPlant(), TrialRanges(), out=out, resume=True, log=None)


def _expected():
    return json.loads((FIXTURE / "expected.json").read_text())


def _check_same_end(res: tuning.TuneResult, want: dict) -> None:
    for name, v in want["u"].items():
        np.testing.assert_array_equal(np.asarray(res.u[name]), np.float32(v), err_msg=name)
        np.testing.assert_array_equal(
            np.asarray(res.best_u[name]), np.float32(want["best_u"][name]), err_msg=name
        )
    assert [h.get("val") for h in res.history] == want["val"]


@pytest.fixture
def legacy_run(tmp_path):
    out = tmp_path / "run"
    shutil.copytree(FIXTURE, out)
    (out / "expected.json").unlink()
    return out


def test_legacy_pickle_checkpoint_resumes_to_the_same_end(legacy_run):
    assert (legacy_run / checkpoint.LEGACY_CHECKPOINT_FILE).exists()
    res = _resume(legacy_run)
    _check_same_end(res, _expected())
    # The run is now in the new format only.
    assert (legacy_run / checkpoint.CHECKPOINT_FILE).exists()
    assert not (legacy_run / checkpoint.LEGACY_CHECKPOINT_FILE).exists()


def _rewrite_npz(path: Path, edit) -> None:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    edit(arrays)
    np.savez(path, **arrays)


def test_new_checkpoint_without_a_gains_field_resumes(legacy_run):
    """A checkpoint that predates a `Gains` field takes it from the run's start gains."""
    cfg = tuning.TuneConfig.from_json(json.loads((legacy_run / tuning.CONFIG_FILE).read_text()))
    plant, ranges = AnalyticPlant(), TrialRanges()
    tuning.tune(cfg, plant, ranges, out=legacy_run, resume=True, log=None, stop_after=3)
    path = legacy_run / checkpoint.CHECKPOINT_FILE
    assert not (legacy_run / checkpoint.LEGACY_CHECKPOINT_FILE).exists()
    with np.load(path, allow_pickle=False) as z:  # no object arrays anywhere
        assert "fixed/null_gain" in z.files and json.loads(str(z["state.json"]))["step"] == 3
    _rewrite_npz(path, lambda a: a.pop("fixed/null_gain"))
    _check_same_end(_resume(legacy_run), _expected())


def test_checkpoint_with_an_unknown_gains_field_is_refused(legacy_run):
    _resume(legacy_run)  # converts to the new format
    path = legacy_run / checkpoint.CHECKPOINT_FILE
    _rewrite_npz(path, lambda a: a.update({"fixed/gamma_z": np.float32(1.0)}))
    with pytest.raises(ValueError, match=r"Gains fields this version does not know: \['gamma_z'\]"):
        _resume(legacy_run)


def test_unreadable_checkpoint_names_the_file(legacy_run):
    _resume(legacy_run)
    (legacy_run / checkpoint.CHECKPOINT_FILE).write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match=r"checkpoint\.npz is not a readable tuning checkpoint"):
        _resume(legacy_run)
