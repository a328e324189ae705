"""jaxident: identify 2-DOF articulated objects by dual-arm manipulation, in JAX."""

import os as _os

# jaxlib 0.10 on CPU deadlocks on large vmapped MJX batches with the
# concurrency-optimised scheduler; turn it off unless the user chose flags.
if "XLA_FLAGS" not in _os.environ:
    _os.environ["XLA_FLAGS"] = "--xla_cpu_enable_concurrency_optimized_scheduler=false"

from jaxident.rollout import Horizon, rollout  # noqa: E402
from jaxident.scenarios import SCENARIOS, Scenario, get_scenario  # noqa: E402
from jaxident.trials import TrialRanges, sample_trials  # noqa: E402
from jaxident.types import (  # noqa: E402
    CtrlState,
    EstimatorInit,
    Gains,
    Measurement,
    ObjectParams,
    Trace,
    TrialParams,
    Truth,
    paper_gains,
)

__all__ = [
    "CtrlState",
    "EstimatorInit",
    "Gains",
    "Horizon",
    "Measurement",
    "ObjectParams",
    "SCENARIOS",
    "Scenario",
    "Trace",
    "TrialParams",
    "TrialRanges",
    "Truth",
    "get_scenario",
    "paper_gains",
    "rollout",
    "sample_trials",
]
