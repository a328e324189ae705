"""The accuracy requirement: the paper's experiments at 40 trials, default options.

Mean over 40 trials at 25 s (sample 2500 of a 30 s trace at 100 Hz), seeds
0 and 1, the analytic plant with its default noise and friction:

| scenario              | requirement                                        |
|-----------------------|----------------------------------------------------|
| translational         | θ_t ≤ 0.045, pc_error < initial                    |
| rotational            | θ_k ≤ 0.04, pc_error < 0.5 × initial               |
| simultaneous          | θ_t ≤ 0.05, θ_k ≤ 0.05, pc_error < initial         |
| simultaneous_true_pc  | θ_t ≤ 0.045                                        |

and every recorded value finite. The simultaneous θ_t bar (the paper's
Fig. 6 value) holds with the default loop's decoupled excitation
(docs/ALGORITHM.md §2.7); `tests/test_loops.py` shows the paper's loop
missing it.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import jaxident
from jaxident import runner
from jaxident.plants.analytic import AnalyticPlant
from jaxident.rollout import Horizon

pytestmark = pytest.mark.slow

_N_TRIALS = 40
_HORIZON = Horizon(30.0, 100.0)
_AT = 2500  # 25 s

# scenario: {metric: bound on its mean at 25 s}; "pc_ratio" is pc_error / initial.
_REQUIREMENTS = {
    "translational": {"theta_t": 0.045, "pc_ratio": 1.0},
    "rotational": {"theta_k": 0.04, "pc_ratio": 0.5},
    "simultaneous": {"theta_t": 0.05, "theta_k": 0.05, "pc_ratio": 1.0},
    "simultaneous_true_pc": {"theta_t": 0.045},
}


_SEEDS = (0, 1)


@functools.cache
def _all_runs() -> dict:
    """{(scenario, seed): (trace, all_finite)}: every case in one batch of 8 × 40 trials.

    As `jaxident reproduce` runs its scenarios (`runner.run_scenarios`: the
    scenarios as per-trial data), so the eight cases cost one compilation and
    one pass over the 30 s rather than eight.
    """
    runs, keys = [], []
    for name in _REQUIREMENTS:
        scenario = jaxident.get_scenario(name)
        for seed in _SEEDS:
            trials = jaxident.sample_trials(
                seed, _N_TRIALS, estimate_t=scenario.translate, estimate_k=scenario.rotate
            )
            runs.append((scenario, trials))
            keys.append((name, seed))
    out, _ = runner.run_scenarios(AnalyticPlant(), jaxident.paper_gains(), runs, _HORIZON)
    return dict(zip(keys, out, strict=True))


@pytest.mark.parametrize("seed", _SEEDS)
@pytest.mark.parametrize("name", list(_REQUIREMENTS))
def test_accuracy(name, seed):
    scenario = jaxident.get_scenario(name)
    trace, finite = _all_runs()[name, seed]
    bad = [i for i, ok in enumerate(np.asarray(finite)) if not ok]
    assert not bad, f"{name}, seed {seed}: non-finite trials {bad}"
    mean = {
        "theta_t": float(np.mean(np.asarray(trace.theta_t)[:, _AT])),
        "theta_k": float(np.mean(np.asarray(trace.theta_k)[:, _AT])),
    }
    pc = np.asarray(trace.pc_error)
    if not scenario.oracle_pc:
        mean["pc_ratio"] = float(np.mean(pc[:, _AT]) / np.mean(pc[:, 0]))
    print(f"{name} seed {seed}: " + ", ".join(f"{k} {v:.4f}" for k, v in mean.items()))
    for metric, bound in _REQUIREMENTS[name].items():
        ok = mean[metric] < bound if metric == "pc_ratio" else mean[metric] <= bound
        assert ok, f"{name}, seed {seed}: mean {metric} at 25 s = {mean[metric]:.4f}, bound {bound}"
