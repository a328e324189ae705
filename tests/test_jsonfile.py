"""`jsonfile.write_json`: a result file is written whole or not at all."""

import json
import math

import pytest

from jaxident.jsonfile import write_json


def test_write_json_replaces_whole_and_keeps_the_last_good_version(tmp_path):
    path = tmp_path / "result.json"
    write_json(path, {"rows": [1, 2]})
    assert json.loads(path.read_text()) == {"rows": [1, 2]}
    write_json(path, {"rows": [1, 2, 3]})  # a study's next part
    assert json.loads(path.read_text()) == {"rows": [1, 2, 3]}
    with pytest.raises(ValueError):  # NaN is not JSON: refused, the file stays as it was
        write_json(path, {"rows": [math.nan]})
    assert json.loads(path.read_text()) == {"rows": [1, 2, 3]}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]


def test_write_final_adds_the_wall_time(tmp_path, capsys):
    import time

    from jaxident.jsonfile import write_final

    path = write_final(tmp_path / "r.json", {"rows": [1]}, time.perf_counter() - 2.0)
    got = json.loads(path.read_text())
    assert got["rows"] == [1] and 2.0 <= got["wall_s"] < 60.0
    assert f"wrote {path}" in capsys.readouterr().out
