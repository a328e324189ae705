"""`jaxident study` and `replay`: segmented rollouts, reductions, kill and resume, replay, tails."""

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxident as ji
from jaxident import report, runner, stats, study
from jaxident.plants.analytic import AnalyticPlant
from jaxident.progress import Progress

_REPO = Path(__file__).resolve().parents[1]
_PLANT = AnalyticPlant()

# The replay is a batch of one recorded every control step, the study a
# padded chunk recorded every 10: another program, float32 rounding over
# 1000 steps (as tests/test_runner.py's MIXED_ATOL for another batch shape).
REPLAY_ATOL = 1e-5  # rad, m
REPLAY_FORCE_ATOL = 2e-3  # N: the stiff constraint springs turn 1e-7 m into 5e-4 N
# The band figures' percentiles interpolated in float32 on a device vs NumPy's.
PERCENTILE_RTOL = 1e-6


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
def test_segmented_rollout_equals_one_scan_bit_for_bit():
    """Seven periods a call (not a divisor of 50), the carry back each time: the same bits."""
    sc, h = ji.get_scenario("simultaneous"), ji.Horizon(0.5)
    trials = ji.sample_trials(3, 4)
    whole, f1, _ = runner.run(_PLANT, ji.paper_gains(), trials, sc, h, chunk=4)
    calls = []

    class Counter:
        def advance(self, n, k):
            calls.append((n, k))

    seg, f2, _ = runner.run(
        _PLANT, ji.paper_gains(), trials, sc, h, chunk=4, segment=7, progress=Counter()
    )
    assert calls == [(4, 7)] * 7 + [(4, 1)]
    for field in whole._fields:
        np.testing.assert_array_equal(getattr(seg, field), getattr(whole, field), err_msg=field)
    np.testing.assert_array_equal(f1, f2)


@pytest.mark.slow  # three cold compilations
def test_precompiled_calls_are_the_programs_the_run_calls():
    """`Segmented.precompile` compiles the reset and each segment length; run on the
    same trials those executables give the bits of the segmented run's own calls
    (so the persistent cache they fill serves the run, `study.precompile`)."""
    sc, h, g = ji.get_scenario("rotational"), ji.Horizon(0.5), ji.paper_gains()
    seg = runner.Segmented(_PLANT, h, 20, sc, reduce=stats.SegmentReduce(10))
    assert seg.lengths() == [20, 20, 10]
    trials = ji.sample_trials(0, 4)
    (init, *calls), _ = runner.compile_in_parallel(seg.precompile(g, ji.sample_trials(0, 1), 4))
    call = dict(zip(sorted(set(seg.lengths())), calls, strict=True))  # one per length
    carry = init(trials)
    outs = []
    for k in seg.lengths():
        carry, out, finite = call[k](g, carry, None)
        outs.append((out, finite))
    # `stream` through the jitted calls, then with those executables: the same bits,
    # consumed in order in its worker.
    for executables in ({}, {"init": init, **call}):
        seg.executables = executables
        got = []
        keep = lambda s, k, out, fin, got=got: got.append((s, k, jax.device_get((out, fin))))
        seg.stream(g, trials, keep)
        assert [(s, k) for s, k, _ in got] == [(0, 20), (20, 20), (40, 10)]
        for (_, _, (out, finite)), (out_c, finite_c) in zip(got, outs, strict=True):
            leaves = jax.tree_util.tree_leaves_with_path(out)
            for (path, a), b in zip(leaves, jax.tree_util.tree_leaves(out_c), strict=True):
                np.testing.assert_array_equal(a, b, err_msg=jax.tree_util.keystr(path))
            np.testing.assert_array_equal(finite, finite_c)

    def fail(s, k, out, fin):
        if s > 0:
            raise RuntimeError("consumer failed")

    with pytest.raises(RuntimeError, match="consumer failed"):
        seg.stream(g, trials, fail)


def test_a_failed_compilation_job_is_raised():
    with pytest.raises(ZeroDivisionError):
        runner.compile_in_parallel([lambda: 1, lambda: 1 / 0])


def _reference(trace, angles, at):
    """The reductions written directly from their definitions, over the whole trace."""
    n, m = trace["theta_t"].shape
    conv = np.full(n, np.nan)
    for i in range(n):
        ok = trace["pc_error"][i] < stats.CONVERGED_PC
        for q in angles:
            ok &= trace[q][i] < stats.CONVERGED_THETA
        for j in range(m):
            if ok[j:].all():
                conv[i] = j / 100.0
                break
    return {
        "converge_s": conv,
        "peak_force": trace["force_peak"].max(1),
        "min_margin": trace["limit_margin"].min(1),
        "theta_k_at_report": trace["theta_k"][:, at],
        "theta_k_final": trace["theta_k"][:, -1],
        "series_theta_k": trace["theta_k"][:, ::4],
    }


def test_reducer_in_segments_matches_definitions():
    rng = np.random.default_rng(0)
    n, m = 6, 37
    decay = np.exp(-np.linspace(0, 4, m))
    trace = {f: rng.uniform(0, 1, (n, m)).astype(np.float32) for f in stats.FIELDS}
    trace["theta_k"] = (0.2 * decay * rng.uniform(0.2, 1.5, (n, 1))).astype(np.float32)
    trace["pc_error"] = (0.1 * decay * rng.uniform(0.2, 1.5, (n, 1))).astype(np.float32)
    trace["theta_k"][2, 30] = 0.3  # a late excursion: converges only after it
    trace["theta_k"][3, -1] = 1.0  # never converged
    trace["theta_k"][4] = 0.0  # converged from the start
    trace["pc_error"][4] = 0.0
    red = stats.TrialReducer(n, m, 100.0, 25, ("theta_k",), store_every=4)
    for start in range(0, m, 5):  # segments of 5 (last one 2) with the store stride 4
        red.add(start, {f: v[:, start : start + 5] for f, v in trace.items()})
    got = red.result()
    ref = _reference(trace, ("theta_k",), 25)
    for key, want in ref.items():
        np.testing.assert_allclose(got[key], want, rtol=0, atol=1e-6, err_msg=key)
    assert np.isnan(got["converge_s"][3]) and got["converge_s"][4] == 0.0
    assert got["converge_s"][2] == pytest.approx(0.31)


def test_device_reduction_at_a_stride_gives_the_host_reduction_bits():
    """`SegmentReduce` on the device, points kept at the stride, then `add_summary`: the
    bits of the host's reduction of the whole segments (NaN, a late excursion and the
    coverage samples included)."""
    import collections

    rng = np.random.default_rng(1)
    n, m, hz, at, every, k = 5, 41, 4.0, 24, 4, 8  # coverage at 5 s and 10 s: samples 20, 40
    trace = {f: rng.uniform(0, 0.1, (n, m)).astype(np.float32) for f in stats.FIELDS}
    trace["pc_error"] *= 0.15  # converged but for these:
    trace["theta_k"] *= 0.4
    trace["theta_k"][1, 33] = 0.3  # not converged at sample 33, off the stride
    trace["force_peak"][2, 13] = np.nan
    trace["pc_error"][3, 7] = np.nan
    stride = stats.point_stride(m, hz, at, k, every)
    assert stride == every and stats.point_stride(m, hz, at, 6, every) == 1
    Seg = collections.namedtuple("Seg", stats.FIELDS)
    reduce = jax.jit(jax.vmap(stats.SegmentReduce(stride)))
    host, device = (stats.TrialReducer(n, m, hz, at, ("theta_k",), every) for _ in range(2))
    for start in range(0, m, k):
        part = {f: v[:, start : start + k] for f, v in trace.items()}
        host.add(start, part)
        got = jax.device_get(reduce(Seg(**part)))
        assert got["points"]["theta_k"].shape[1] == -(-part["theta_k"].shape[1] // stride)
        device.add_summary(start, part["theta_k"].shape[1], got, None, stride)
    want, got = host.result(), device.result()
    assert want.keys() == got.keys() and "inside_theta_k_10s" in got
    for key in want:
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    assert got["converge_s"][1] == 34 / hz and got["converge_s"][3] == 8 / hz
    assert got["converge_s"][0] == 0.0 and np.isnan(got["peak_force"][2])
    off = stats.summarize_segment({f: v[:, 2:10] for f, v in trace.items()}, stride)
    with pytest.raises(ValueError, match="not among the points"):
        device.add_summary(2, k, off, None, stride)  # a segment that starts off the stride


def test_band_percentiles_on_an_accelerator_are_numpys(monkeypatch):
    """The band figures' percentiles: in NumPy threads on a CPU, on the device
    elsewhere (here forced onto the CPU's JAX), the same values to float32 rounding."""
    rng = np.random.default_rng(2)
    series = {"a": rng.lognormal(size=(501, 7)).astype(np.float32)}
    series["b"] = series["a"].copy()
    series["b"][3, 2] = np.nan
    want = {k: np.nanpercentile(v, report.BAND_PERCENTILES, axis=0) for k, v in series.items()}
    for backend in ("cpu", "gpu"):
        monkeypatch.setattr(study, "_backend", lambda b=backend: b)
        got = study._band_percentiles(series)
        for k in series:
            np.testing.assert_allclose(got[k], want[k], rtol=PERCENTILE_RTOL, err_msg=backend + k)


def test_distribution_and_worst_trials():
    x = np.arange(1, 101, dtype=float)
    x[7] = np.nan
    d = stats.distribution(x)
    ref = x[np.isfinite(x)]
    assert d["n"] == 99 and d["max"] == 100.0
    assert d["p99"] == pytest.approx(np.percentile(ref, 99))
    assert d["std"] == pytest.approx(ref.std())
    w = stats.worst(x, np.arange(100) + 1000, 5, np.isfinite(x), n=3)
    assert [r["index"] for r in w] == [1099, 1098, 1097] and w[0]["seed"] == 5


def test_summary_coverage_counts_the_truth_inside_the_reported_regions():
    """Synthetic NEES and bounds at 10 Hz: the coverage block against direct counts."""
    rng = np.random.default_rng(3)
    n, m = 40, 260
    fields = {f: rng.uniform(0.01, 0.2, (n, m)).astype(np.float32) for f in stats.FIELDS}
    fields["pc_nees"] = rng.chisquare(3, (n, m)).astype(np.float32)
    fields["pc_nees_perp"] = rng.chisquare(2, (n, m)).astype(np.float32)
    fields["limit_margin"][:] = 0.5
    finite = np.ones(n, bool)
    finite[7] = False  # a non-finite trial is left out of every fraction
    sc = ji.get_scenario("simultaneous")
    red = stats.TrialReducer(n, m, 10.0, 250, ("theta_t", "theta_k"))
    red.add(0, {f: v[:, :100] for f, v in fields.items()}, finite)  # in two segments
    red.add(100, {f: v[:, 100:] for f, v in fields.items()})
    cov = stats.summarize(red.result(), sc, 0)["coverage"]
    for at in stats.COVERAGE_TIMES_S:
        j, row = int(at * 10), cov[f"at_{at:g}s"]
        x = {f: v[finite, j] for f, v in fields.items()}
        assert row["pc_region"]["fraction"] == np.mean(x["pc_nees"] <= 7.8147279)
        assert row["pc_region_off_axis"]["fraction"] == np.mean(x["pc_nees_perp"] <= 5.9914645)
        assert row["theta_t"]["fraction"] == np.mean(x["theta_t"] <= x["theta_t_bound"])
        assert row["theta_k"]["fraction"] == np.mean(x["theta_k"] <= x["theta_k_bound"])
        assert row["theta_k"]["median_size"] == pytest.approx(np.median(x["theta_k_bound"]))
        assert row["pc_region"]["median_size"] == pytest.approx(np.median(x["pc_radius"]))
    # About 95 % of χ² draws fall inside their 95 % quantile.
    assert 0.8 < cov["at_25s"]["pc_region"]["fraction"] <= 1.0
    # summary.md of reproduce and study: one row per region, a cell per time.
    rows = [r for r in report.coverage_table({"simultaneous": cov}) if r.startswith("| simul")]
    assert len(rows) == 4
    c = cov["at_10s"]["theta_k"]
    want = f"{c['fraction']:.3f} ({c['median_size']:.3g})"
    assert want in next(r for r in rows if "| theta_k |" in r)
    # A rotation-only scenario has no θ_t row.
    assert (
        "theta_t"
        not in stats.summarize(red.result(), ji.get_scenario("rotational"), 0)["coverage"]["at_5s"]
    )


def test_reproduce_summary_keeps_keys_and_adds_tails(tmp_path):
    """A synthetic trace: the tails against NumPy, the old keys unchanged, a tail table."""
    rng = np.random.default_rng(1)
    n, m = 5, 30
    shape = {
        "t_hat": (3,),
        "k_hat": (3,),
        "p_hat": (3,),
        "pc_error_c": (3,),
        "pc_error_e1": (3,),
        "f": (1, 3),
        "tau": (1, 3),
        "pc_cov": (3, 3),
    }
    arrays = {
        f: rng.uniform(0.01, 0.2, (n, m) + shape.get(f, ())).astype(np.float32)
        for f in ji.Trace._fields
    }
    arrays["time"] = np.tile(np.arange(m, dtype=np.float32) / 100.0, (n, 1))
    arrays["limit_margin"][:] = 0.5
    arrays["limit_margin"][3, 10] = 0.0  # trial 3 touches a limit
    arrays["theta_k"][1, -1] = 10.0  # trial 1 ends worse than it started
    trace = ji.Trace(**arrays)
    finite = np.array([True, True, True, True, False])
    sc = ji.get_scenario("rotational")
    s = report.scenario_summary(sc, trace, finite, 1.0)
    for key in ("theta_t", "theta_k", "pc_error", "all_finite", "joint_limits", "wall_s"):
        assert key in s
    t = s["tails"]
    at = report.report_index(trace)
    v = arrays["theta_k"][:4, at]
    assert t["errors_at_report"]["theta_k"]["p99"] == pytest.approx(np.percentile(v, 99))
    assert t["errors_at_report"]["theta_k"]["max"] == pytest.approx(v.max())
    assert t["worse_than_start"]["theta_k"] == pytest.approx(
        np.mean(arrays["theta_k"][:4, -1] > arrays["theta_k"][:4, 0])
    )
    assert t["nonfinite_trials"] == [4] and t["joint_limit_trials"] == [3]
    peaks = arrays["force_peak"][:4].max(1)
    assert t["peak_force_N"]["p95"] == pytest.approx(np.percentile(peaks, 95))
    header = {"plant": "analytic", "trials": n, "seed": 0, "horizon_s": 0.3, "control_hz": 1e3}
    report.write_summary_json(tmp_path / "s.json", header, {"rotational": s})
    md = report.summary_markdown(header, {"rotational": s}, {})
    assert "## Tails" in md and "| rotational | θ_k |" in md


def test_progress_prints_one_line_per_chunk_without_a_terminal():
    out = io.StringIO()
    p = Progress(8, 10, 10, desc="study", stream=out)
    assert not p.tty
    for _ in range(2):
        for _ in range(5):
            p.advance(4, 2)  # 4 trials, 2 of their 10 periods
        p.chunk_done("rotational")
    p.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 2, lines
    assert lines[0].startswith("study rotational: 4/8 trials")
    assert lines[1].startswith("study rotational: 8/8 trials") and "steps/s" in lines[1]


def _settings(**kw):
    base = dict(
        plant="analytic",
        scenarios=["rotational"],
        trials=5,
        seed=2,
        horizon_s=0.5,
        initial_error=0.15,
        gains=ji.paper_gains(),
        dt=_PLANT.dt,
        sensors=1,
        chunk=2,
        segment_s=0.2,
        report_s=0.4,
    )
    return study.settings_for(**{**base, **kw})


def test_other_settings_are_refused_naming_them(tmp_path):
    s = _settings()
    (tmp_path / study.SETTINGS).write_text(json.dumps(s))
    assert study.prepare(tmp_path, _settings(chunk=None))["chunk"] == 2  # auto adopts it
    with pytest.raises(ValueError, match=r"other settings \(chunk: 2 → 3; seed: 2 → 4\)"):
        study.prepare(tmp_path, _settings(chunk=3, seed=4))
    with pytest.raises(ValueError, match=r"gains: \(gains\)"):
        study.prepare(tmp_path, _settings(gains=ji.paper_gains()._replace(gamma_k=50.0)))


@pytest.mark.slow  # compiles the memory analysis at two batch sizes
def test_auto_chunk_from_memory_analysis_is_capped():
    sc, h = ji.get_scenario("rotational"), ji.Horizon(0.5)
    seg = runner.Segmented(_PLANT, h, 20, sc, reduce=stats.SegmentReduce())
    one = ji.sample_trials(0, 1)
    small, large = (
        seg.memory_bytes(ji.paper_gains(), one, 4),
        seg.memory_bytes(ji.paper_gains(), one, 8),
    )
    # Four more trials cost at least their carry in and out and what 20 samples bring back.
    assert large - small > 4 * 4 * seg.reduce.floats(20)
    chunk, info = study.auto_chunk("analytic", seg, ji.paper_gains(), one, 6, 100)
    assert chunk == 6 and info["cap"] == 1024  # no more than the study's trials
    assert info["fit"] > 1e4  # a 2-core CPU with a few GB free: memory is not what binds
    assert study.chunk_candidate("analytic", 6) == (6, 1024)
    # The call `precompile` compiled at the candidate gives the same analysis.
    call = seg.compile(ji.paper_gains(), one, 6, seg.segment)
    again, info2 = study.auto_chunk("analytic", seg, ji.paper_gains(), one, 6, 100, call)
    assert again == chunk and info2["bytes_per_trial"] == info["bytes_per_trial"]


def _study_cmd(out):
    return [
        sys.executable, "-m", "jaxident.cli", "study", "--scenarios", "rotational,translational",
        "--trials", "6", "--chunk", "2", "--horizon", "1", "--segment-s", "0.1",
        "--report-time", "0.8", "--seed", "5", "--out", str(out),
    ]  # fmt: skip


def _env():
    env = dict(os.environ, PYTHONPATH=str(_REPO), JAX_PLATFORMS="cpu")
    env.setdefault("JAXIDENT_CACHE_DIR", str(_REPO / ".jax_cache"))
    return env


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
def test_killed_study_resumes_to_the_same_summary_bit_for_bit(tmp_path):
    """A real process, a real SIGKILL once some chunks are on disk, the same command again."""
    full, cut = tmp_path / "full", tmp_path / "cut"
    done = subprocess.run(_study_cmd(full), env=_env(), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    proc = subprocess.Popen(_study_cmd(cut), env=_env(), stderr=subprocess.PIPE, text=True)
    chunks = cut / "chunks" / "rotational"
    t0 = time.time()
    while len(list(chunks.glob("chunk_*.npz"))) < 2 and time.time() - t0 < 300:
        assert proc.poll() is None, proc.stderr.read()[-3000:]
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (cut / "summary.json").exists()
    kept = list((cut / "chunks").glob("*/chunk_*.npz"))
    assert 2 <= len(kept) < 6  # of 2 scenarios × 3 chunks
    again = subprocess.run(_study_cmd(cut), env=_env(), capture_output=True, text=True)
    assert again.returncode == 0, again.stderr[-3000:]
    assert (cut / "summary.json").read_bytes() == (full / "summary.json").read_bytes()
    # Each finished invocation records its wall time split into phases; the
    # killed one recorded nothing.
    for d in (full, cut):
        (row,) = json.loads((d / "timing.json").read_text())["runs"]
        ph, ms = row["phases_s"], 2e-3  # each phase is rounded to the millisecond
        assert set(ph) == {"compile", "run_rotational", "run_translational", "compute",
                           "segments", "device_wait", "host_reduce", "summary"}  # fmt: skip
        assert min(ph.values()) >= 0.0
        top = ph["compile"] + ph["run_rotational"] + ph["run_translational"] + ph["summary"]
        assert top <= row["wall_s"] + ms  # the phases lie within the invocation
        runs = ph["run_rotational"] + ph["run_translational"]
        assert ph["device_wait"] + ph["host_reduce"] <= ph["segments"] + ms
        assert ph["segments"] <= ph["compute"] <= runs + ms
    # Not a tty: one line per chunk, and the resumed run starts from what was kept.
    lines = [x for x in again.stderr.splitlines() if x.startswith("study ")]
    assert lines and lines[-1].startswith("study translational: 12/12 trials")
    # Another seed into the same directory is refused, naming it.
    other = subprocess.run(
        [*_study_cmd(cut)[:-4], "--seed", "6", "--out", str(cut)],
        env=_env(),
        capture_output=True,
        text=True,
    )
    assert other.returncode == 2 and "seed: 5 → 6" in other.stderr, other.stderr[-2000:]


@pytest.mark.slow  # compiles the full-rate replay
def test_replay_equals_the_study_trial(tmp_path):
    from jaxident import replay

    s = _settings()
    summary = study.run(tmp_path, s, _PLANT, ji.TrialRanges())
    assert summary["scenarios"]["rotational"]["n_trials"] == 5
    got = replay.replay(tmp_path, _PLANT, ji.TrialRanges(), None, 3)
    row, tr, k = got["study"], got["trace"], got["stride"]
    assert k == 10 and tr["time"].shape == (500,) and got["png"].stat().st_size > 0
    assert np.load(got["npz"])["theta_k"].shape == (500,)
    last = (s["samples"] - 1) * k
    for q in ("theta_t", "theta_k", "pc_error"):
        np.testing.assert_allclose(tr[q][last], row[f"{q}_final"], rtol=0, atol=REPLAY_ATOL)
        np.testing.assert_allclose(
            tr[q][::k][:: s["store_every"]], row[f"series_{q}"], 0, REPLAY_ATOL
        )
    np.testing.assert_allclose(tr["force_peak"].max(), row["peak_force"], 0, REPLAY_FORCE_ATOL)
    assert row["finite"] and got["finite"]


def test_band_percentiles_equal_nanpercentile():
    """The bands' fast path (no NaN: one partition) gives nanpercentile's values."""
    from jaxident import report

    y = np.random.default_rng(3).lognormal(size=(1001, 17)).astype(np.float32)
    qs = (5, 50, 95)
    np.testing.assert_array_equal(report.percentiles(y, qs), np.nanpercentile(y, qs, axis=0))
    y[::7, 3] = np.nan  # with NaN it is nanpercentile itself
    np.testing.assert_array_equal(report.percentiles(y, qs), np.nanpercentile(y, qs, axis=0))
