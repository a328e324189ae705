"""Every file a user names on the command line: a bad one gives one line and exit code 2.

Missing, a directory, unreadable, not valid JSON, not gains; output
directories that are files; a run to resume that is not there. The errors
come before any simulation, so these tests run no rollout.
"""

from __future__ import annotations

import json
import os

import pytest

from jaxident import cli
from jaxident.cli import options

# (subcommand argv before the option, option) for every option that names an input JSON file.
INPUTS = [
    (["reproduce"], "--gains"),
    (["tune"], "--start-gains"),
    (["study"], "--gains"),
    (["alpha", "--plant", "analytic"], "--gains"),
    (["alpha", "--plant", "analytic"], "--tuned"),
]


def _bad_inputs(tmp_path):
    """name -> (path, the words the message must contain)."""
    d = tmp_path / "adir"
    d.mkdir()
    bad_json = tmp_path / "bad.json"
    bad_json.write_text('{"tuned": {"gamma_t": 1.0,}}')
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    not_gains = tmp_path / "not_gains.json"
    not_gains.write_text(json.dumps({"tuned": {"gamma_z": 1.0}}))
    a_list = tmp_path / "list.json"
    a_list.write_text("[1, 2]")
    return {
        "missing": (tmp_path / "nope.json", "no such file"),
        "directory": (d, "is a directory"),
        "undecodable": (binary, "cannot be read"),
        "invalid_json": (bad_json, "not valid JSON (line 1"),
        "unknown_gain": (not_gains, "unknown gains ['gamma_z']"),
        "not_an_object": (a_list, "holds a JSON object"),
    }


def _run(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    return rc, err


@pytest.mark.parametrize("prefix, option", INPUTS, ids=[f"{p[0]}{o}" for p, o in INPUTS])
@pytest.mark.parametrize(
    "case", ["missing", "directory", "undecodable", "invalid_json", "unknown_gain", "not_an_object"]
)
def test_bad_input_file_is_one_line_and_exit_2(prefix, option, case, tmp_path, capsys):
    path, words = _bad_inputs(tmp_path)[case]
    rc, err = _run([*prefix, option, path, "--out", tmp_path / "out"], capsys)
    assert rc == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{option} {path}" in err and words in err, err
    assert "give " + option in err, err  # the fix
    assert not (tmp_path / "out").exists()  # nothing written before the check


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their mode")
def test_unreadable_input_file(tmp_path, capsys):
    path = tmp_path / "secret.json"
    path.write_text("{}")
    path.chmod(0)
    rc, err = _run(["reproduce", "--gains", path, "--out", tmp_path / "o"], capsys)
    assert rc == 2 and "cannot be read" in err and err.count("\n") == 1, err


@pytest.mark.parametrize("sub", [["reproduce"], ["tune"], ["alpha", "--plant", "analytic"]])
def test_out_that_is_a_file(sub, tmp_path, capsys):
    f = tmp_path / "results"
    f.write_text("")
    rc, err = _run([*sub, "--out", f], capsys)
    assert rc == 2 and err.count("\n") == 1, err
    assert f"--out {f}: exists and is not a directory" in err and "give --out" in err, err


def test_out_that_cannot_be_created(tmp_path, capsys):
    parent = tmp_path / "file"
    parent.write_text("")
    rc, err = _run(["reproduce", "--out", parent / "sub"], capsys)
    assert rc == 2 and err.count("\n") == 1 and "cannot be created" in err, err


def test_resume_needs_a_run(tmp_path, capsys):
    rc, err = _run(["tune", "--resume", "--out", tmp_path / "none"], capsys)
    assert rc == 2 and "no such directory" in err and err.count("\n") == 1, err
    empty = tmp_path / "empty"
    empty.mkdir()
    rc, err = _run(["tune", "--resume", "--out", empty], capsys)
    assert rc == 2 and "holds no tuning checkpoint to resume" in err, err
    f = tmp_path / "f"
    f.write_text("")
    rc, err = _run(["tune", "--resume", "--out", f], capsys)
    assert rc == 2 and "is not a directory" in err, err
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "checkpoint.npz").write_bytes(b"")
    (broken / "config.json").write_text("{")
    rc, err = _run(["tune", "--resume", "--out", broken], capsys)
    assert rc == 2 and "config.json: not valid JSON" in err and err.count("\n") == 1, err


def test_helpers_for_future_options(tmp_path):
    """The helpers take any option name (e.g. a future --robot)."""
    f = tmp_path / "robot.json"
    f.write_text('{"arms": 2}')
    assert options.read_json_file(f, "--robot", "a robot JSON file") == {"arms": 2}
    with pytest.raises(options.UsageError, match=r"--robot .*nope\.json: no such file; give"):
        options.read_json_file(tmp_path / "nope.json", "--robot", "a robot JSON file")
    assert options.existing_dir(tmp_path, "--data", "a directory") == tmp_path
    assert options.output_dir(tmp_path / "new" / "dir").is_dir()
