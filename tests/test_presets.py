"""The shipped gain preset (``--gains tuned``): found by name, checked on load, and its
held-out table reproduced from the file (jaxident/studies/preset.py, docs/TUNING.md)."""

from __future__ import annotations

import copy
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from jaxident import cli, gains_io, presets
from jaxident.cli import options
from jaxident.plants.factory import default_limit_stop, default_observation
from jaxident.scenarios import DEFAULT_LOOP
from jaxident.studies import preset as study
from jaxident.tuning.optimise import TEST_SEED_OFFSET, VAL_SEED_OFFSET
from jaxident.types import paper_gains

# A held-out mean recomputed on another CPU agrees with the file to float32
# rounding carried through 30 000 steps; measured here: bit for bit.
_CROSS_MACHINE_RTOL = 1e-3
# Bars of `study.BARS` the shipped preset misses on the analytic plant, by the
# start of `study.bars`' message (the issue stays open; docs/TUNING.md says by
# how much and what bounds it). The test fails on any other miss, and once
# one of these is met.
KNOWN_MISSES: tuple[str, ...] = ()


def _data() -> dict:
    return json.loads(presets.path("tuned").read_text())


def _same(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a, b, strict=True))


def test_gains_names_resolve_to_presets():
    tuned, data = gains_io.load_preset("tuned")
    assert _same(options.gains_file("tuned"), tuned)
    assert _same(options.gains_file("paper"), paper_gains())
    assert _same(options.gains_file(None), paper_gains())
    assert _same(gains_io.load_gains("tuned"), tuned)  # the library's loader (benchmarks, studies)
    assert _same(gains_io.load_gains(None), paper_gains())
    assert not _same(tuned, paper_gains())
    assert data["name"] == "tuned"


def test_a_file_called_like_a_preset_is_read_as_a_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tuned").write_text(json.dumps({"gamma_t": 7.0}))
    assert float(options.gains_file("./tuned").gamma_t) == 7.0
    assert not _same(options.gains_file("tuned"), options.gains_file("./tuned"))
    assert float(gains_io.load_gains(Path("tuned")).gamma_t) == 7.0  # a Path is a file


def test_the_preset_file_says_how_it_was_made_on_trials_tuning_never_saw():
    data = gains_io.check_preset(_data())
    made = data["made_by"]
    for key in ("command", "tune", "date", "versions", "device"):
        assert made[key], key
    assert len(made["tune"]) == len(study.TUNE_STAGES)
    for command, args in zip(made["tune"], study.TUNE_STAGES, strict=True):
        assert command.startswith("jaxident tune " + " ".join(args))
    settings = data["heldout"]["settings"]
    assert settings["seed"] not in study.stage_seeds()
    assert study.stage_seeds() >= {0, VAL_SEED_OFFSET, TEST_SEED_OFFSET}
    loops = settings.pop("loops")
    # Each plant's rows were made with its observation model for each gain set's loop
    # (--observation's default; recorded per gain set since 2026-12-23; the shipped
    # file's analytic rows predate it and record one model, which every gain set ran).
    plants = data["heldout"]["table"]
    observations = {
        p: {g: default_observation(p, loop) for g, loop in loops.items()} for p in plants
    }
    recorded = settings.pop("observations")
    for p in plants:
        got = recorded[p] if isinstance(recorded[p], dict) else dict.fromkeys(loops, recorded[p])
        assert got == observations[p], p
    # and its joint-limit slow-down (recorded since 2026-12-21; the shipped file predates it,
    # and its analytic rows had none: the plant has no joint limits).
    stops = {p: {g: default_limit_stop(p, loop) for g, loop in loops.items()} for p in plants}
    assert settings.pop("limit_stops", stops) == stops
    assert settings == {**study.HELDOUT, "initial_errors": list(study.HELDOUT["initial_errors"])}
    # The table was made with the loop the preset is shipped for (the paper's gains: the default).
    assert loops == {"paper": DEFAULT_LOOP, "tuned": data["loop"]}
    assert data["loop"] == study.PRESET_LOOP
    assert settings["trials"] >= 200 and settings["physics"] == "wide"


def test_every_version_the_newest_replaced_stays_shipped_as_its_recipes_start():
    """`tuned` is the newest version; each older one loads by its name, and each
    version's recipe starts from the version before it (the paper's gains first)."""
    names = [v.name for v in study.VERSIONS]
    assert [v.start for v in study.VERSIONS] == [None, *names[:-1]]
    made = _data()["made_by"]
    assert made["version"] == names[-1] and made["start"] == names[-2]
    for rec in made["stages"]:  # where the newest's stages ran, as the recipe says
        assert rec["commit"].startswith(study.VERSIONS[-1].commit)
    assert set(presets.FILES) == {"tuned", *names[:-1]}
    for name in names[:-1]:
        old, data = gains_io.load_preset(name)
        assert data["heldout"] and not _same(old, gains_io.load_gains("tuned")), name
    assert study.version() is study.VERSIONS[-1]
    assert study.version(names[0]) is study.VERSIONS[0]


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d.update(schema="jaxident.gains-preset/0"), "is not 'jaxident.gains-preset/1'"),
        (lambda d: d.pop("schema"), "is not 'jaxident.gains-preset/1'"),
        (lambda d: d.pop("heldout"), "missing heldout"),
        (lambda d: d.update(gains=[1, 2]), "'gains' must be a JSON object"),
        (lambda d: d["gains"].update(gamma_x=1.0), "unknown gains ['gamma_x']"),
        (lambda d: d.update(loop="fast"), "preset 'loop' 'fast' is not a loop variant"),
    ],
)
def test_a_preset_of_the_wrong_schema_names_the_fix(change, message):
    data = copy.deepcopy(_data())
    change(data)
    with pytest.raises(ValueError) as e:
        if "schema" in data:
            gains_io.gains_from_file_data(data)
        else:
            gains_io.check_preset(data)
    assert message in str(e.value)
    assert gains_io.REMAKE in str(e.value)


def test_the_cli_refuses_a_preset_file_of_another_schema(tmp_path, capsys):
    data = _data()
    data["schema"] = "jaxident.gains-preset/9"
    bad = tmp_path / "preset.json"
    bad.write_text(json.dumps(data))
    args = ["reproduce", "--gains", str(bad), "--trials", "1", "--out", str(tmp_path / "o")]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert "jaxident.gains-preset/9" in err and gains_io.REMAKE in err


def test_a_preset_runs_with_its_own_loop_unless_told_otherwise(tmp_path):
    """--gains tuned runs the loop the preset names; --loop wins; other gains: the default."""
    assert gains_io.gains_loop("tuned") == "tracking" == study.PRESET_LOOP
    assert gains_io.gains_loop("paper") is None and gains_io.gains_loop(None) is None
    plain = tmp_path / "tuned.json"  # what 'jaxident tune' writes: gains, no loop
    plain.write_text(json.dumps({"tuned": {"gamma_t": 7.0}}))
    assert gains_io.gains_loop(plain) is None
    copied = tmp_path / "preset.json"  # a preset file given by path keeps its loop
    copied.write_text(json.dumps(_data()))
    assert gains_io.gains_loop(copied) == "tracking"
    assert gains_io.loop_for("tuned") == "tracking" and gains_io.loop_for(plain) == DEFAULT_LOOP
    assert options.resolve_loop(None, "tuned") == "tracking"
    assert options.resolve_loop("safe", "tuned") == "safe"
    assert options.resolve_loop(None, "paper") == DEFAULT_LOOP
    assert options.resolve_loop(None, str(plain)) == DEFAULT_LOOP
    assert options.resolve_loop(None, None) == DEFAULT_LOOP
    args = cli.build_parser().parse_args(["reproduce", "--gains", "tuned"])
    assert args.loop is None  # resolved when the command runs, recorded in summary.json


def test_heldout_runs_a_tuned_json_with_the_loop_it_is_given(tmp_path, monkeypatch):
    """A tuned.json names no loop: heldout runs it with --loop, else the default."""
    plain = tmp_path / "tuned.json"
    plain.write_text(json.dumps({"tuned": {"gamma_t": 7.0}}))
    seen = []

    def fake_evaluate(plants, gains, out, settings, loops):
        seen.append((float(gains["tuned"].gamma_t), loops))
        return {}

    monkeypatch.setattr(study, "evaluate", fake_evaluate)
    monkeypatch.setattr(study, "print_bars", lambda result, error: None)
    base = ["heldout", "--gains", str(plain), "--out", str(tmp_path / "h")]
    assert study.main([*base, "--loop", "tracking"]) == 0
    assert study.main(base) == 0
    assert study.main(["heldout", "--out", str(tmp_path / "p")]) == 0  # the preset
    assert seen == [
        (7.0, {"tuned": "tracking"}),
        (7.0, {"tuned": DEFAULT_LOOP}),
        (float(gains_io.load_gains("tuned").gamma_t), {"tuned": study.PRESET_LOOP}),
    ]
    with pytest.raises(SystemExit):
        study.main([*base, "--loop", "fast"])


def test_unknown_preset_lists_the_valid_names():
    with pytest.raises(ValueError, match="choose one of paper, tuned"):
        gains_io.load_preset("tunde")
    with pytest.raises(ValueError, match="no preset file called 'paper'"):
        presets.path("paper")


def test_friction_bins_split_each_range_at_its_middle():
    from jaxident.physics import get_physics
    from jaxident.trials import TrialRanges

    ranges = get_physics("wide").apply(TrialRanges())
    lo, hi = ranges.physics.friction_t
    phys = type("P", (), {"friction_t": np.array([lo, 0.49 * hi, 0.51 * hi, hi])})
    np.testing.assert_array_equal(
        study.friction_bin("translational", phys, ranges), [False, False, True, True]
    )
    assert study.friction_bin("translational", phys, TrialRanges()) is None


@pytest.mark.slow  # 2 × 600 analytic trials × 30 s (~4 min on 2 CPU cores)
def test_the_preset_reproduces_its_heldout_table_and_meets_the_bars():
    data = _data()
    settings = {**data["heldout"]["settings"]}
    err = settings["initial_errors"][0]
    want = data["heldout"]["table"]["analytic"][f"{err:g}"]
    gains = {"paper": paper_gains(), "tuned": gains_io.load_preset("tuned")[0]}
    got, _ = study.heldout("analytic", gains, err, settings)
    for g, by_sc in want.items():
        for sc, row in by_sc.items():
            for q in ("theta_t", "theta_k", "pc_error", "force_peak"):
                if q in row:
                    np.testing.assert_allclose(
                        got[g][sc][q], row[q], rtol=_CROSS_MACHINE_RTOL, err_msg=f"{g} {sc} {q}"
                    )
            assert got[g][sc]["finite"] == row["finite"]
    misses = study.bars(got)
    unexpected = [m for m in misses if not m.startswith(KNOWN_MISSES)]
    assert not unexpected, unexpected
    now_met = [k for k in KNOWN_MISSES if not any(m.startswith(k) for m in misses)]
    assert not now_met, f"now met, remove from KNOWN_MISSES: {now_met}"
    if misses:
        pytest.xfail(f"bars still missed (issue open, docs/TUNING.md): {misses}")


def test_make_chains_a_versions_stages_from_its_start_and_records_where_each_ran(
    tmp_path, monkeypatch
):
    """Stage 1 starts from the version's start preset, stage 2 from stage 1's
    tuned.json; a finished stage is not rerun and keeps its record."""
    start = tmp_path / "old.json"
    start.write_text(json.dumps(_data()))
    v = study.Version("tuned-x", "tuned-old", (["--seed", "3"], ["--seed", "4"]), "abc")
    monkeypatch.setattr(study, "VERSIONS", (*study.VERSIONS, v))
    monkeypatch.setattr(presets, "path", {"tuned-old": start}.__getitem__)
    ran = []

    root = Path(study.__file__).resolve().parents[2]

    def fake_run(cmd, **kw):
        if cmd[:2] == ["git", "rev-parse"]:
            return subprocess.CompletedProcess(cmd, 0, f"{root}\nc0ffee\n")
        if cmd[0] == "git":
            return subprocess.CompletedProcess(cmd, 0, "")
        ran.append(cmd)
        out = Path(cmd[cmd.index("--out") + 1])
        out.mkdir(parents=True)
        (out / "tuned.json").write_text(json.dumps({"tuned": {"gamma_t": float(len(ran))}}))
        return subprocess.CompletedProcess(cmd, 0)

    monkeypatch.setattr(study.subprocess, "run", fake_run)
    monkeypatch.setattr(study, "evaluate", lambda plants, gains, out, loops: {"table": {}})
    monkeypatch.setattr(study, "print_bars", lambda result, error: None)
    made = study.make(tmp_path / "m", ["analytic"], "tuned-x")
    starts = [c[c.index("--start-gains") + 1] for c in ran]
    assert starts == [str(presets.path("tuned-old")), str(tmp_path / "m" / "tune1" / "tuned.json")]
    assert made["made_by"]["tune"] == [
        "jaxident tune --seed 3 --start-gains tuned-old",
        "jaxident tune --seed 4 --start-gains '<stage 1>/tuned.json'",
    ]
    assert made["made_by"]["version"] == "tuned-x" and made["made_by"]["start"] == "tuned-old"
    assert [s["commit"] for s in made["made_by"]["stages"]] == ["c0ffee", "c0ffee"]
    assert made["gains"]["gamma_t"] == 2.0  # the last stage's
    # Rerun: both stages are done and keep their records; nothing is tuned again.
    again = study.make(tmp_path / "m", ["analytic"], "tuned-x")
    assert len(ran) == 2 and again["made_by"]["stages"] == made["made_by"]["stages"]
    with pytest.raises(ValueError, match="versions: tuned-2026-12-18"):
        study.version("tuned-y")


def test_the_recorded_commit_is_none_outside_the_packages_own_checkout(tmp_path, monkeypatch):
    """An installed package inside some other git checkout records no commit."""
    answers = iter([(0, f"{tmp_path}\nabc1234\n"), (128, "")])

    def fake_run(cmd, **kw):
        code, out = next(answers)
        return subprocess.CompletedProcess(cmd, code, out)

    monkeypatch.setattr(study.subprocess, "run", fake_run)
    assert study._git_commit() is None  # the checkout of something else
    assert study._git_commit() is None  # not a git checkout at all
