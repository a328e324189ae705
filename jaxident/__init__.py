"""jaxident: identify 2-DOF articulated objects by dual-arm manipulation, in JAX.

Importing the package changes one piece of global state: unless ``XLA_FLAGS``
is already set or ``JAXIDENT_NO_XLA_FLAGS=1``, it sets
``XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=false``
(jaxlib 0.10 on a CPU deadlocks on large vmapped MJX batches otherwise;
`jaxident.jaxconfig` says more). It selects no matplotlib backend and turns on
no compilation cache; the ``jaxident`` command does the latter.
"""

from jaxident import jaxconfig as _jaxconfig

_jaxconfig.apply_default_xla_flags()

from jaxident.physics import PHYSICS, PhysicsParams, PhysicsRanges, get_physics  # noqa: E402
from jaxident.plants.factory import plant_scenario  # noqa: E402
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
    "PHYSICS",
    "PhysicsParams",
    "PhysicsRanges",
    "SCENARIOS",
    "Scenario",
    "Trace",
    "TrialParams",
    "TrialRanges",
    "Truth",
    "get_physics",
    "get_scenario",
    "paper_gains",
    "plant_scenario",
    "rollout",
    "sample_trials",
]
