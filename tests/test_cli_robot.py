"""`--robot`, `--rod-site`, `--surface-site` at the command line: errors that name the fix."""

import pathlib

import pytest

from jaxident import cli

ROBOT = pathlib.Path(__file__).parent / "robots" / "six_dof_pair.xml"


def _run(capsys, *argv):
    rc = cli.main(list(argv))
    err = capsys.readouterr().err
    return rc, err


@pytest.mark.parametrize("command", ["reproduce", "alpha", "study", "tune"])
def test_missing_robot_file_is_one_line_and_exit_2(capsys, tmp_path, command):
    extra = ["--out", str(tmp_path / "o")]
    rc, err = _run(capsys, command, "--plant", "mjx", "--robot", str(tmp_path / "no.xml"), *extra)
    assert rc == 2 and err.count("\n") == 1
    assert "no.xml: no such file; give --robot the path of a MuJoCo XML file" in err


def test_unknown_site_lists_the_sites(capsys, tmp_path):
    rc, err = _run(
        capsys, "reproduce", "--plant", "mjx", "--robot", str(ROBOT), "--rod-site", "nowhere",
        "--surface-site", "b_tcp", "--out", str(tmp_path),
    )  # fmt: skip
    assert rc == 2 and "'nowhere' not found" in err and "a_tcp" in err


def test_robot_needs_the_mjx_plant(capsys, tmp_path):
    rc, err = _run(capsys, "reproduce", "--robot", str(ROBOT), "--out", str(tmp_path))
    assert rc == 2 and "need --plant mjx" in err
