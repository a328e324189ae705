"""Summaries and figures in the style of the paper's Fig. 4–6."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxident.scenarios import Scenario
from jaxident.types import Trace

# Mean of 40 trials at 25 s reported by the paper (Sec. V-A).
PAPER_AT_25S = {
    "translational": {"theta_t": 0.04},
    "rotational": {"theta_k": 0.03},
    "simultaneous": {"theta_t": 0.05, "theta_k": 0.05},
}

REPORT_TIME_S = 25.0


def report_index(trace: Trace, at_s: float = REPORT_TIME_S) -> int:
    """Index of the sample at ``at_s`` seconds (the last one if the run is shorter).

    ``trace.time`` may have any leading (trial, …) axes; all share one clock.
    """
    t = np.asarray(trace.time)
    times = t.reshape(-1, t.shape[-1])[0]
    return int(min(np.searchsorted(times, at_s - 1e-6), times.shape[0] - 1))


def _stats(values: np.ndarray, at: int, finite: np.ndarray) -> dict | None:
    good = values[finite]
    if good.shape[0] == 0:
        return None
    v = good[:, at]
    return {
        "initial_mean": float(good[:, 0].mean()),
        "at_25s": {
            "mean": float(v.mean()),
            "median": float(np.median(v)),
            "std": float(v.std()),
            "max": float(v.max()),
        },
    }


def scenario_summary(scenario: Scenario, trace: Trace, finite: np.ndarray, wall_s: float) -> dict:
    """The per-scenario entry of summary.json (statistics over finite trials)."""
    at = report_index(trace)
    return {
        "theta_t": _stats(trace.theta_t, at, finite) if scenario.translate else None,
        "theta_k": _stats(trace.theta_k, at, finite) if scenario.rotate else None,
        "pc_error": _stats(trace.pc_error, at, finite),
        "all_finite": bool(finite.all()),
        "joint_limits": _limit_stats(trace, finite),
        "peak_qdot_max": _finite_max(trace.qdot_peak, finite),
        "peak_force_max": _finite_max(trace.force_peak, finite),
        "wall_s": float(wall_s),
    }


# A joint closer to its limit than this fraction of its range counts as a hit
# (MuJoCo's limit constraint engages at the limit itself).
LIMIT_HIT_MARGIN = 1e-3


def _limit_stats(trace: Trace, finite: np.ndarray) -> dict:
    """Smallest joint-limit margin per trial, and the trials that reached a limit."""
    m = np.asarray(trace.limit_margin)[finite].min(-1) if finite.any() else np.zeros(0)
    idx = np.nonzero(finite)[0]
    return {
        "min_margin": float(m.min()) if m.size else None,
        "hit_trials": [int(i) for i in idx[m < LIMIT_HIT_MARGIN]],
    }


def _finite_max(x, finite: np.ndarray) -> float | None:
    x = np.asarray(x)[finite]
    return float(x.max()) if x.size else None


def write_summary_json(path: Path, header: dict, scenarios: dict) -> None:
    """summary.json with the documented schema (NaN is never written)."""
    path.write_text(json.dumps({**header, "scenarios": scenarios}, indent=2, allow_nan=False))


def _fmt(m: dict | None) -> str:
    return "—" if m is None else f"{m['at_25s']['mean']:.4f} (from {m['initial_mean']:.3f})"


def _fmt_limits(j: dict) -> str:
    if j["min_margin"] is None:
        return "—"
    if j["min_margin"] >= 0.5:
        return "no limits"
    return f"{j['min_margin']:.3f} ({len(j['hit_trials'])})"


def summary_markdown(header: dict, scenarios: dict, extra: dict) -> str:
    """summary.md: our 25 s means next to the paper's, and the diagnostic pair."""
    lines = [
        f"# jaxident reproduce — plant `{header['plant']}`",
        "",
        f"{header['trials']} trials per scenario, seed {header['seed']}, "
        f"{header['horizon_s']:g} s at {header['control_hz']:g} Hz. Mean at 25 s "
        "(initial mean in brackets); radians and metres.",
        "",
        "| scenario | θ_t | paper θ_t | θ_k | paper θ_k | ‖p_c − p̂_c‖ | off-axis part | finite "
        "| joint-limit margin (hits) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in scenarios.items():
        paper = PAPER_AT_25S.get(name, {})
        pt = paper.get("theta_t")
        pk = paper.get("theta_k")
        perp = extra.get(name, {}).get("pc_error_perp")
        lines.append(
            f"| {name} | {_fmt(s['theta_t'])} | {pt if pt is not None else '—'} | "
            f"{_fmt(s['theta_k'])} | {pk if pk is not None else '—'} | {_fmt(s['pc_error'])} | "
            f"{'—' if perp is None else f'{perp:.4f}'} | {'yes' if s['all_finite'] else 'NO'} | "
            f"{_fmt_limits(s['joint_limits'])} |"
        )
    if "simultaneous" in scenarios and "simultaneous_true_pc" in scenarios:
        a = scenarios["simultaneous"]["theta_t"]
        b = scenarios["simultaneous_true_pc"]["theta_t"]
        if a and b:
            lines += [
                "",
                "## Simultaneous: estimated versus true joint location",
                "",
                f"θ_t at 25 s is {a['at_25s']['mean']:.4f} rad with the filter's p̂_c and "
                f"{b['at_25s']['mean']:.4f} rad when the true p_c is handed to the controller "
                "(diagnostic only). The gap is the disturbance (19), ṽ = −S(p̃_c) ω_r: "
                "the filter's p̂_c converges only as fast as the constraint forces excite it.",
            ]
    bad = {n: e["nonfinite_trials"] for n, e in extra.items() if e.get("nonfinite_trials")}
    if bad:
        lines += ["", "## Non-finite trials", ""]
        lines += [f"- {n}: trials {', '.join(map(str, idx))}" for n, idx in bad.items()]
    return "\n".join(lines) + "\n"


def plot_scenario(path: Path, scenario: Scenario, trace: Trace, finite: np.ndarray) -> None:
    """Fig. 4–6 style: each trial in gray, the mean in black."""
    import matplotlib.pyplot as plt

    panels = []
    if scenario.translate:
        panels.append(("theta_t", r"$\theta_t$ [rad]"))
    if scenario.rotate:
        panels.append(("theta_k", r"$\theta_k$ [rad]"))
    panels.append(("pc_error", r"$\|p_c - \hat p_c\|$ [m]"))
    t = np.asarray(trace.time)[0]
    fig, axes = plt.subplots(len(panels), 1, figsize=(6, 2.2 * len(panels)), sharex=True)
    axes = np.atleast_1d(axes)
    for ax, (field, label) in zip(axes, panels, strict=True):
        y = np.asarray(getattr(trace, field))[finite]
        ax.plot(t, y.T, color="0.7", lw=0.6)
        if y.shape[0]:
            ax.plot(t, y.mean(0), color="k", lw=1.5)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    title = scenario.name.replace("_", " ")
    axes[0].set_title(f"{title}: {int(finite.sum())} trials (gray), mean (black)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
