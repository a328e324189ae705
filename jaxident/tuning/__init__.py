"""Gradient-based gain tuning (docs/TUNING.md), one job per module.

- `params`: the free gains and reference motion in unconstrained coordinates (log,
  Cholesky, logit).
- `loss`: the time-weighted identification loss with peak penalties, its gradient.
- `optimise`: `TuneConfig`, Adam with clipping and non-finite steps skipped, `tune`.
- `checkpoint`: the run directory (config.json, checkpoint.npz), resume.
- `report`: held-out evaluation, ``tuned.json`` and the figures.

The names below are re-exported so that ``from jaxident import tuning`` gives
the whole API. The command line is `jaxident.cli.tune`.
"""

from jaxident.tuning.checkpoint import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    LEGACY_CHECKPOINT_FILE,
    check_resume_config,
)
from jaxident.tuning.loss import (
    Limits,
    LossConfig,
    Problem,
    batch_loss,
    cvar,
    loss_fn,
    peaks,
    time_weights,
    traces,
    trial_errors,
    trial_loss,
    value_and_grad,
)
from jaxident.tuning.optimise import (
    ALL_SCENARIOS,
    TEST_SEED_OFFSET,
    VAL_SEED_OFFSET,
    TuneConfig,
    TuneResult,
    make_eval,
    make_train_step,
    nonfinite_count,
    optimizer,
    trials_for,
    tune,
)
from jaxident.tuning.params import (
    COVARIANCES,
    DEFAULT_FREE,
    GAINS,
    POSITIVE,
    REFERENCE,
    TUNABLE,
    from_unconstrained,
    parse_free,
    reference_from_unconstrained,
    reference_names,
    reference_values,
    spd_to_unconstrained,
    to_unconstrained,
    unconstrained_to_spd,
)
from jaxident.tuning.report import (
    evaluate,
    gains_from_json,
    gains_json,
    plot_before_after,
    plot_loss_curve,
    theta_summary,
    write_report,
)

__all__ = [
    "ALL_SCENARIOS",
    "CHECKPOINT_FILE",
    "CONFIG_FILE",
    "COVARIANCES",
    "DEFAULT_FREE",
    "LEGACY_CHECKPOINT_FILE",
    "Limits",
    "LossConfig",
    "POSITIVE",
    "Problem",
    "TEST_SEED_OFFSET",
    "TUNABLE",
    "GAINS",
    "REFERENCE",
    "TuneConfig",
    "TuneResult",
    "VAL_SEED_OFFSET",
    "batch_loss",
    "check_resume_config",
    "cvar",
    "evaluate",
    "from_unconstrained",
    "reference_from_unconstrained",
    "reference_names",
    "reference_values",
    "gains_from_json",
    "gains_json",
    "loss_fn",
    "make_eval",
    "make_train_step",
    "nonfinite_count",
    "optimizer",
    "parse_free",
    "peaks",
    "plot_before_after",
    "plot_loss_curve",
    "spd_to_unconstrained",
    "theta_summary",
    "time_weights",
    "to_unconstrained",
    "traces",
    "trial_errors",
    "trial_loss",
    "tune",
    "trials_for",
    "unconstrained_to_spd",
    "value_and_grad",
    "write_report",
]
