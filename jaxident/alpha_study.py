"""How the ECTS linking number α (eq. (10)) affects identification: ``jaxident alpha``.

The paper fixes α = 0.5 and leaves its effect open. `alpha_sweep` runs the
same randomized trials at every α of a grid in one vmapped call (α is data:
one compilation for the whole grid) and reports, per α, the identification
error at 25 s and the peak joint speed. ``--tuned DIR/tuned.json`` adds the
α found by gradient (`jaxident tune --free ...,alpha`) as one more point,
evaluated with the sweep's other gains so that only α differs.

Command line: `jaxident.cli.alpha`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxident.report import REPORT_TIME_S, report_index
from jaxident.rollout import Horizon, all_finite, rollout
from jaxident.scenarios import Scenario
from jaxident.types import Gains, TrialParams, paper_gains


def _tile(tree, n: int):
    """``n`` copies of a batch along its leading axis (on the host: no eager ops)."""
    return jax.tree_util.tree_map(lambda x: np.concatenate([x] * n, axis=0), jax.device_get(tree))


def alpha_sweep(
    plant: Any,
    scenario: Scenario,
    trials: TrialParams,
    alphas: Sequence[float],
    gains: Gains | None = None,
    horizon: Horizon = Horizon(seconds=30.0, record_hz=10.0),
) -> dict[float, dict]:
    """Forward rollouts of every trial at every α (one call, α-major batch).

    Args:
      plant, scenario: as for `jaxident.rollout.rollout`.
      trials: a batch (leading axis) of B trials, reused for every α.
      alphas: the grid, values in [0, 1].
      gains: the other gains (default: the paper's).
      horizon: static timing; must reach 25 s.

    Returns:
      {α: {"theta_t"/"theta_k" (estimated DOFs only), "pc_error": mean at 25 s
      over finite trials, "qdot_peak": mean over trials of the peak ‖q̇‖_∞,
      "qdot_peak_max", "force_peak": mean peak ‖f‖, "finite": count}}.
    """
    alphas = [float(a) for a in alphas]
    bad = [a for a in alphas if not 0.0 <= a <= 1.0]
    if bad:
        raise ValueError(f"α must lie in [0, 1], got {bad}")
    if horizon.seconds < REPORT_TIME_S:
        raise ValueError(f"the horizon must reach {REPORT_TIME_S:g} s, got {horizon.seconds:g} s")
    gains = gains if gains is not None else paper_gains()
    B = int(trials.key.shape[0])
    A = len(alphas)
    batched = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (A * B,) + x.shape), gains)
    batched = batched._replace(
        alpha=jnp.repeat(jnp.asarray(alphas, gains.alpha.dtype), B, total_repeat_length=A * B)
    )

    def one(g, tr):
        trace = rollout(plant, g, tr, scenario, horizon)
        return trace, all_finite(trace)

    trace, finite = jax.jit(jax.vmap(one))(batched, _tile(trials, A))
    trace = jax.tree_util.tree_map(lambda x: np.asarray(x).reshape((A, B) + x.shape[1:]), trace)
    finite = np.asarray(finite).reshape(A, B)
    at = report_index(trace)
    fields = ["theta_t"] * scenario.translate + ["theta_k"] * scenario.rotate + ["pc_error"]
    out = {}
    for i, a in enumerate(alphas):
        ok = finite[i]
        mean = lambda x, ok=ok: float(np.mean(x[ok])) if ok.any() else None
        qd = np.max(trace.qdot_peak[i], -1)
        out[a] = {f: mean(getattr(trace, f)[i, :, at]) for f in fields}
        out[a].update(
            qdot_peak=mean(qd),
            qdot_peak_max=float(np.max(qd[ok])) if ok.any() else None,
            force_peak=mean(np.max(trace.force_peak[i], -1)),
            finite=int(ok.sum()),
        )
    return out


def plot(path: Path, scenario: Scenario, sweep: dict, tuned: dict | None, title: str) -> None:
    """Identification error at 25 s and peak joint speed against α."""
    import matplotlib.pyplot as plt

    a = np.asarray(sorted(sweep))
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(6, 5.2), sharex=True)
    for f, style in (("theta_t", "o-"), ("theta_k", "s-")):
        if f in sweep[a[0]]:
            ax0.plot(a, [sweep[x][f] for x in a], style, ms=4, label=f"{f} at 25 s [rad]")
    ax0.plot(a, [sweep[x]["pc_error"] for x in a], "^-", ms=4, label=r"$\|p_c-\hat p_c\|$ [m]")
    ax1.plot(a, [sweep[x]["qdot_peak"] for x in a], "k.-", label="mean over trials")
    ax1.plot(a, [sweep[x]["qdot_peak_max"] for x in a], "k:", label="worst trial")
    if tuned is not None:
        ((at, row),) = tuned.items()
        for ax in (ax0, ax1):
            ax.axvline(at, color="tab:red", lw=1, label=f"gradient-tuned α = {at:.3f}")
        for f in ("theta_t", "theta_k", "pc_error"):
            if f in row:
                ax0.plot([at], [row[f]], "*", color="tab:red", ms=10)
        ax1.plot([at], [row["qdot_peak"]], "*", color="tab:red", ms=10)
    ax0.set_ylabel("error at 25 s")
    ax0.set_title(title)
    ax1.set_ylabel(r"peak $\|\dot q\|_\infty$ [rad/s]")
    ax1.set_xlabel(r"ECTS linking number $\alpha$ (eq. (10))")
    for ax in (ax0, ax1):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
