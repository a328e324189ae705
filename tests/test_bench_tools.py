"""The benchmarks' own tools: kernel counting in optimized HLO, merged throughput series."""

from __future__ import annotations

import json

import pytest

from benchmarks import common, step_profile

# A loop of 10 trips whose body launches: one loop fusion (root: a
# dynamic-update-slice), one asynchronous fusion (start + done: one kernel),
# and a copy; outside the loop, one more fusion (root: add).
_HLO = """
HloModule m, entry_computation_layout={(f32[8]{0})->f32[8]{0}}

%fused_dus (p0: f32[10,8], p1: f32[8], p2: s32[]) -> f32[10,8] {
  %p0 = f32[10,8]{1,0} parameter(0)
  ROOT %dynamic-update-slice.1 = f32[10,8]{1,0} dynamic-update-slice(%p0, %p1, %p2)
}

%fused_add (p0: f32[8]) -> f32[8] {
  %p0 = f32[8]{0} parameter(0)
  ROOT %add.1 = f32[8]{0} add(%p0, %p0)
}

%body (t: (s32[], f32[8])) -> (s32[], f32[8]) {
  %t = (s32[], f32[8]{0}) parameter(0)
  %x = f32[8]{0} get-tuple-element(%t), index=1
  %fusion.1 = f32[10,8]{1,0} fusion(%x), kind=kLoop, calls=%fused_dus
  %fusion-start.1 = ((f32[8]{0}), f32[8]{0}, u32[]) fusion-start(%x), kind=kLoop, calls=%fused_add
  %fusion-done.1 = f32[8]{0} fusion-done(%fusion-start.1)
  %copy.1 = f32[8]{0} copy(%fusion-done.1)
  ROOT %tuple.1 = (s32[], f32[8]{0}) tuple(%i, %copy.1)
}

%cond (t: (s32[], f32[8])) -> pred[] {
  %t = (s32[], f32[8]{0}) parameter(0)
  ROOT %c = pred[] constant(true)
}

ENTRY %main (a: f32[8]) -> f32[8] {
  %a = f32[8]{0} parameter(0)
  %w = (s32[], f32[8]{0}) while(%init), condition=%cond, body=%body, TRIPS
  ROOT %fusion.2 = f32[8]{0} fusion(%a), kind=kLoop, calls=%fused_add
}
""".replace("TRIPS", 'backend_config={"known_trip_count":{"n":"10"}}')


def test_kernel_kinds_counts_loop_trips_roots_and_async_once():
    comps, entry, roots = step_profile.parse_hlo(_HLO)
    assert entry == "main"
    assert roots["fused_dus"] == "dynamic-update-slice"
    kinds = step_profile.kernel_kinds(comps, entry, roots)
    assert dict(kinds) == {
        "fusion:kLoop:dynamic-update-slice": 10,
        "fusion-start:kLoop:add": 10,
        "copy": 10,
        "fusion:kLoop:add": 1,
    }
    # Without roots, fusions are told apart by kind only.
    plain = step_profile.kernel_kinds(comps, entry)
    assert plain["fusion:kLoop"] == 11 and sum(plain.values()) == 31


def test_throughput_series_merges_runs_per_plant_device_and_horizon(tmp_path):
    def payload(device, rows):
        return {"env": {"device": device}, "rows": rows}

    row = lambda b, v, h=1.0: {"plant": "mjx", "batch": b, "horizon_s": h, "steps_per_s": v}
    a = payload("gpu:A", [row(1024, 3.0), row(1, 1.0)])
    b = payload("gpu:A", [row(64, 2.0), row(1024, 4.0), {"plant": "mjx", "batch": 8}])
    c = payload("gpu:B", [row(8192, 9.0), row(8192, 5.0, h=0.5)])
    series = common.throughput_series([a, b, c])
    assert series == {
        "mjx, gpu:A, 1 s": ([1, 64, 1024], [1.0, 2.0, 4.0]),  # the later file's 1024 wins
        "mjx, gpu:B, 1 s": ([8192], [9.0]),
        "mjx, gpu:B, 0.5 s": ([8192], [5.0]),
    }
    path = tmp_path / "x.json"
    common.write_json(path, a, quiet=True)
    assert json.loads(path.read_text()) == a and not list(tmp_path.glob("*.tmp"))


@pytest.mark.slow  # a benchmark tool's rollout compile (~70 s)
def test_soak_runs_a_preset_with_its_loop_and_records_what_ran(tmp_path):
    """benchmarks.soak reads --gains like the CLI: the preset runs the loop it names."""
    from benchmarks import soak

    argv = ["--plant", "analytic", "--trials", "3", "--chunk", "3", "--horizon", "1"]
    argv += ["--scenarios", "rotational", "--gains", "tuned", "--physics", "wide"]
    assert soak.main([*argv, "--out", str(tmp_path / "a")]) == 0
    data = json.loads((tmp_path / "a" / "soak.json").read_text())
    assert (data["gains"], data["loop"], data["physics"]) == ("tuned", "tracking", "wide")
    assert data["observation"] == "paper"  # the analytic plant's joint model
    table = data["scenarios"]["rotational"]
    assert table["n"] == 3 and table["non_finite_trials"] == []
    assert 0 < table["theta_k"]["mean"] <= table["theta_k"]["max"]
    # The tail's trials by index in the draw, largest first, the first of them the max.
    worst = table["theta_k"]["worst"]
    assert sorted(i for i, _ in worst) == [0, 1, 2]
    assert [v for _, v in worst] == sorted((v for _, v in worst), reverse=True)
    assert worst[0][1] == table["theta_k"]["max"]
    # A second call into the same --out adds its scenario and keeps the first's; any
    # scenario of the library has its table, with the errors it estimates ...
    more = [a if a != "rotational" else "simultaneous_true_pc" for a in argv]
    assert soak.main([*more, "--out", str(tmp_path / "a")]) == 0
    data = json.loads((tmp_path / "a" / "soak.json").read_text())
    assert sorted(data["scenarios"]) == ["rotational", "simultaneous_true_pc"]
    assert data["scenarios"]["rotational"] == table
    added = data["scenarios"]["simultaneous_true_pc"]
    assert added["environment"] == data["environment"]  # where it ran
    assert {"theta_t", "theta_k", "pc_error"} <= set(added) and "theta_t" not in table
    # ... and one with other settings is refused before it runs, naming the fix.
    with pytest.raises(SystemExit, match="other settings \\(loop\\).*another --out"):
        soak.main([*argv, "--loop", "safe", "--out", str(tmp_path / "a")])
    assert json.loads((tmp_path / "a" / "soak.json").read_text()) == data
    assert soak.main([*argv, "--loop", "safe", "--out", str(tmp_path / "b")]) == 0
    assert json.loads((tmp_path / "b" / "soak.json").read_text())["loop"] == "safe"
