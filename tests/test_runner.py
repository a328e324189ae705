"""The batched runner: fixed-shape chunks, sharding over devices, streaming to disk."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import jaxident as ji
from jaxident import jaxconfig, runner
from jaxident.plants.analytic import AnalyticPlant

_PLANT = AnalyticPlant()
_SC = ji.get_scenario("simultaneous")
_H = ji.Horizon(0.5)


def _sample(start, n):
    return ji.sample_trials(3, n, start=start)


def test_result_independent_of_requesting_batch():
    """Trial 5 is bit-identical whether asked for alone, in 7 or in 9 trials."""
    a, _, _ = runner.run(_PLANT, ji.paper_gains(), _sample(0, 9), _SC, _H, chunk=4)
    b, _, _ = runner.run(_PLANT, ji.paper_gains(), _sample(5, 1), _SC, _H, chunk=4)
    c, _, _ = runner.run(_PLANT, ji.paper_gains(), _sample(2, 7), _SC, _H, chunk=4)
    for field in ("theta_t", "theta_k", "p_hat", "f"):
        x = getattr(a, field)
        np.testing.assert_array_equal(x[5], getattr(b, field)[0], err_msg=field)
        np.testing.assert_array_equal(x[5], getattr(c, field)[3], err_msg=field)


def test_chunked_run_streams_and_resumes(tmp_path):
    calls = []

    def sample(start, n):
        calls.append(start)
        return _sample(start, n)

    full, _, _ = runner.run(_PLANT, ji.paper_gains(), _sample(0, 10), _SC, _H, chunk=4)
    runner.run_chunked(_PLANT, ji.paper_gains(), _SC, _H, tmp_path, 10, 4, sample)
    assert calls == [0, 4, 8]
    got = runner.load_chunks(tmp_path)
    np.testing.assert_array_equal(got["theta_t"], full.theta_t)
    np.testing.assert_array_equal(got["trial_index"], np.arange(10))

    # A run killed after its first chunk keeps it, and a rerun does only the rest.
    index = json.loads((tmp_path / "index.json").read_text())
    for start in ("4", "8"):
        (tmp_path / index["chunks"].pop(start)).unlink()
    (tmp_path / "index.json").write_text(json.dumps(index))
    calls.clear()
    runner.run_chunked(_PLANT, ji.paper_gains(), _SC, _H, tmp_path, 10, 4, sample)
    assert calls == [4, 8]
    np.testing.assert_array_equal(runner.load_chunks(tmp_path)["theta_t"], full.theta_t)


def test_chunked_run_refuses_other_settings(tmp_path):
    runner.run_chunked(_PLANT, ji.paper_gains(), _SC, _H, tmp_path, 4, 4, _sample)
    with pytest.raises(ValueError, match="different settings.*chunk"):
        runner.run_chunked(_PLANT, ji.paper_gains(), _SC, _H, tmp_path, 4, 2, _sample)


_SHARDED = textwrap.dedent(
    """
    import jax, numpy as np, jaxident as ji
    from jaxident import runner
    from jaxident.plants.analytic import AnalyticPlant
    assert len(jax.devices()) == 4, jax.devices()
    p, g = AnalyticPlant(), ji.paper_gains()
    sc, h = ji.get_scenario("simultaneous"), ji.Horizon(0.5)
    tr = ji.sample_trials(3, 10)
    a, fa, _ = runner.run(p, g, tr, sc, h, chunk=2)
    b, fb, _ = runner.run(p, g, tr, sc, h, devices=jax.devices()[:1], chunk=2)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert fa.all() and (fa == fb).all()
    print("OK")
    """
)


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
def test_sharded_over_four_host_devices_matches_one_device():
    env = dict(os.environ)
    env["XLA_FLAGS"] = jaxconfig.xla_flags("--xla_force_host_platform_device_count=4")
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run(
        [sys.executable, "-c", _SHARDED], env=env, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0 and "OK" in out.stdout, out.stderr[-3000:]


# One batch of mixed scenarios has another shape than each scenario's own
# batch: float32 rounding over 1000 steps, ~1e-6 in angles and metres; the
# wrench is a stiff spring on those positions (K_t = 5000 N/m), so ~1e-7 m
# of rounding reads as ~5e-4 N.
MIXED_ATOL = 1e-5
MIXED_WRENCH_ATOL = {"f": 2e-3, "tau": 5e-4}  # N, N m


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
def test_scenarios_in_one_batch_match_separate_runs():
    """The data path (jnp.where on per-trial flags) equals each scenario's static path."""
    h = ji.Horizon(1.0)
    runs = []
    for name in ("translational", "rotational", "simultaneous", "simultaneous_true_pc"):
        sc = ji.get_scenario(name)
        runs.append((sc, ji.sample_trials(4, 3, estimate_t=sc.translate, estimate_k=sc.rotate)))
    mixed, _ = runner.run_scenarios(_PLANT, ji.paper_gains(), runs, h, chunk=5)
    for (sc, trials), (trace, finite) in zip(runs, mixed, strict=True):
        alone, ok, _ = runner.run(_PLANT, ji.paper_gains(), trials, sc, h, chunk=3)
        assert finite.all() and ok.all()
        for field in ("theta_t", "theta_k", "pc_error", "p_hat", "t_hat", "k_hat", "f", "tau"):
            np.testing.assert_allclose(
                getattr(trace, field),
                getattr(alone, field),
                0,
                MIXED_WRENCH_ATOL.get(field, MIXED_ATOL),
                err_msg=field,
            )
        # What a scenario does not estimate stays put (the oracle hands over p_c).
        if not sc.translate:
            assert np.ptp(trace.theta_t, axis=1).max() < 1e-6
        if not sc.rotate:
            assert np.ptp(trace.theta_k, axis=1).max() < 1e-6
        if sc.oracle_pc:
            assert trace.pc_error.max() < 1e-6
