"""Summaries and figures in the style of the paper's Fig. 4–6."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxident import stats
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


def _moments(v: np.ndarray) -> dict:
    return {
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "std": float(v.std()),
        "max": float(v.max()),
    }


def _stats(values: np.ndarray, at: int, finite: np.ndarray, at_report: int | None) -> dict | None:
    good = np.asarray(values)[finite]
    if good.shape[0] == 0:
        return None
    out = {"initial_mean": float(good[:, 0].mean()), "at_25s": _moments(good[:, at])}
    if at_report is not None:
        out["at_report"] = _moments(good[:, at_report])
    return out


def scenario_summary(
    scenario: Scenario,
    trace: Trace,
    finite: np.ndarray,
    wall_s: float,
    report_at_s: float = REPORT_TIME_S,
) -> dict:
    """The per-scenario entry of summary.json (statistics over finite trials).

    Every error carries its statistics at 25 s (``at_25s``, the paper's
    time; the last sample of a shorter run); with ``report_at_s`` other than
    25 also at that time (``at_report``), where the tail table is then taken.
    """
    at = report_index(trace)
    other = report_at_s != REPORT_TIME_S
    at_r = report_index(trace, report_at_s) if other else None
    return {
        "theta_t": _stats(trace.theta_t, at, finite, at_r) if scenario.translate else None,
        "theta_k": _stats(trace.theta_k, at, finite, at_r) if scenario.rotate else None,
        "pc_error": _stats(trace.pc_error, at, finite, at_r),
        "all_finite": bool(finite.all()),
        "joint_limits": _limit_stats(trace, finite),
        "peak_qdot_max": _finite_max(trace.qdot_peak, finite),
        "peak_force_max": _finite_max(trace.force_peak, finite),
        "wall_s": float(wall_s),
        "tails": stats.tails(
            stats.reduce_trace(trace, finite, at if at_r is None else at_r, _rate(trace), scenario),
            scenario,
        ),
    }


def _rate(trace: Trace) -> float:
    """Recording rate [Hz] of a trace (1 if it holds one sample)."""
    t = np.asarray(trace.time).reshape(-1, np.shape(trace.time)[-1])[0]
    return float(1.0 / (t[1] - t[0])) if t.size > 1 else 1.0


LIMIT_HIT_MARGIN = stats.LIMIT_HIT_MARGIN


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
                "(diagnostic only). What separates them is the disturbance (19), "
                "ṽ = −S(p̃_c) ω_r: with the paper's common frequency of v_d and ω_d "
                "(`--loop paper`) it biases t̂ through (16); the default loop runs ω_d at "
                "twice v_d's frequency so that it averages out (docs/ALGORITHM.md §2.7).",
            ]
    at = header.get("report_at_s", REPORT_TIME_S)
    if at != REPORT_TIME_S:
        lines += ["", f"## Mean at {at:g} s (`--report-at`)", ""]
        lines += ["| scenario | θ_t | θ_k | ‖p_c − p̂_c‖ |", "|---|---|---|---|"]
        for name, s in scenarios.items():
            cells = [
                "—" if s[q] is None else f"{s[q]['at_report']['mean']:.4f}"
                for q in ("theta_t", "theta_k", "pc_error")
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", *tail_table(scenarios, at)]
    coverage = {n: s["tails"].get("coverage", {}) for n, s in scenarios.items()}
    lines += ["", *coverage_table(coverage)]
    bad = {n: e["nonfinite_trials"] for n, e in extra.items() if e.get("nonfinite_trials")}
    if bad:
        lines += ["", "## Non-finite trials", ""]
        lines += [f"- {n}: trials {', '.join(map(str, idx))}" for n, idx in bad.items()]
    return "\n".join(lines) + "\n"


_NAMES = {"theta_t": "θ_t", "theta_k": "θ_k", "pc_error": "‖p_c − p̂_c‖"}


def _g(x) -> str:
    return "—" if x is None else f"{x:.4g}"


def coverage_table(coverage: dict) -> list[str]:
    """Markdown lines: per scenario and reported region, the fraction of trials whose
    truth lies inside it at each coverage time, median size in brackets
    (``coverage``: scenario name → `stats.coverage` block)."""
    times = stats.COVERAGE_TIMES_S
    lines = [
        "## Is the reported uncertainty calibrated?",
        "",
        "Fraction of the finite trials whose truth lies inside the controller's 95 % region "
        "(target 0.95; docs/ALGORITHM.md §2.9), median size in brackets (m, rad).",
        "",
        "| scenario | region | " + " | ".join(f"{t:g} s" for t in times) + " |",
        "|---|---|" + "---|" * len(times),
    ]
    for name, cov in coverage.items():
        for region in cov.get("regions", {}):
            cells = []
            for t in times:
                c = cov.get(f"at_{t:g}s", {}).get(region)
                size = "" if c is None or "median_size" not in c else f" ({c['median_size']:.3g})"
                cells.append("—" if c is None else f"{c['fraction']:.3f}{size}")
            if any(c != "—" for c in cells):
                lines.append(f"| {name} | {region} | " + " | ".join(cells) + " |")
    return lines


def tail_table(scenarios: dict, at_s: float = REPORT_TIME_S) -> list[str]:
    """Markdown lines: p95/p99/max at the report time, worse than start, non-finite,
    limit hits, peak force."""
    lines = [
        "## Tails",
        "",
        f"At {at_s:g} s over the finite trials; 'worse' is the fraction of trials whose "
        "last sample exceeds their t = 0 sample.",
        "",
        "| scenario | error | p95 | p99 | max | worse | non-finite | limit hits "
        "| peak force p99 / max [N] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in scenarios.items():
        t = s["tails"]
        f = t["peak_force_N"] or {}
        for q, d in t["errors_at_report"].items():
            d = d or {}
            w = t["worse_than_start"][q]
            lines.append(
                f"| {name} | {_NAMES[q]} | {_g(d.get('p95'))} | {_g(d.get('p99'))} | "
                f"{_g(d.get('max'))} | {'—' if w is None else f'{w:.3f}'} | "
                f"{len(t['nonfinite_trials'])} | {len(t['joint_limit_trials'])} | "
                f"{_g(f.get('p99'))} / {_g(f.get('max'))} |"
            )
    return lines


# Above this many trials the figures draw percentile bands, not one line per trial.
BAND_ABOVE = 100


# Above this many points a CDF is drawn through this many of its ranks (the
# first and last kept): the same curve at the figure's resolution.
CDF_POINTS = 2048


def percentiles(y: np.ndarray, qs) -> np.ndarray:
    """``np.nanpercentile(y, qs, axis=0)``, by one partition of the whole array when
    ``y`` holds no NaN (the same values; nanpercentile goes column by column)."""
    y = np.asarray(y)
    if np.isnan(y).any():
        return np.nanpercentile(y, qs, axis=0)
    return np.percentile(y, qs, axis=0)


BAND_PERCENTILES = (5, 50, 95)


def plot_bands(ax, t: np.ndarray, y: np.ndarray, pct=None) -> None:
    """The 5–95 % band, the median and the mean of ``y`` (trials × samples) over ``t``
    (``pct``: its `BAND_PERCENTILES`, if computed already)."""
    lo, med, hi = percentiles(y, BAND_PERCENTILES) if pct is None else pct
    ax.fill_between(t, lo, hi, color="0.8", lw=0, label="5–95 %")
    ax.plot(t, med, color="k", lw=1.2, label="median")
    ax.plot(t, np.nanmean(y, 0), color="C3", lw=0.8, ls="--", label="mean")


def plot_bound(ax, t: np.ndarray, bound: np.ndarray, pct=None) -> None:
    """The controller's 95 % bound on an error (§2.9) over the trials: its 5–95 %
    spread as a blue band, its median dotted; an error below it is inside its region."""
    lo, mid, hi = percentiles(bound, BAND_PERCENTILES) if pct is None else pct
    ax.fill_between(t, lo, hi, color="C0", alpha=0.12, lw=0)
    ax.plot(t, mid, color="C0", lw=1.0, ls=":", label="95 % bound (median, 5–95 %)")


def plot_cdf(path: Path, finals: dict[str, dict[str, np.ndarray]], at_s: float) -> None:
    """Empirical CDF of each error at ``at_s`` seconds, one line per scenario.

    Args:
      finals: ``{scenario: {error name: values over finite trials}}``.
    """
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    qs = [q for q in stats.ERRORS if any(q in f for f in finals.values())]
    fig, axes = plt.subplots(1, len(qs), figsize=(4.2 * len(qs), 3.2), squeeze=False)
    for ax, q in zip(axes[0], qs, strict=True):
        for i, (name, f) in enumerate(finals.items()):  # one color per scenario throughout
            if q in f and np.size(f[q]):
                x = np.sort(np.asarray(f[q]))
                y = np.arange(1, x.size + 1) / x.size
                if x.size > CDF_POINTS:
                    keep = np.unique(np.linspace(0, x.size - 1, CDF_POINTS).round().astype(int))
                    x, y = x[keep], y[keep]
                ax.step(x, y, where="post", label=name, color=f"C{i}")
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(f"{_NAMES[q]} at {at_s:g} s")
        ax.grid(alpha=0.3, which="both")
    axes[0][0].set_ylabel("fraction of trials ≤ x")
    for ax in axes[0]:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_scenario(path: Path, scenario: Scenario, trace: Trace, finite: np.ndarray) -> None:
    """Fig. 4–6 style: each trial in gray, the mean in black (bands above 100 trials)."""
    import matplotlib.pyplot as plt

    panels = []
    if scenario.translate:
        panels.append(("theta_t", r"$\theta_t$ [rad]"))
    if scenario.rotate:
        panels.append(("theta_k", r"$\theta_k$ [rad]"))
    panels.append(("pc_error", r"$\|p_c - \hat p_c\|$ [m]"))
    t = np.asarray(trace.time)[0]
    n = int(finite.sum())
    fig, axes = plt.subplots(len(panels), 1, figsize=(6, 2.2 * len(panels)), sharex=True)
    axes = np.atleast_1d(axes)
    for ax, (field, label) in zip(axes, panels, strict=True):
        y = np.asarray(getattr(trace, field))[finite]
        if n > BAND_ABOVE:
            plot_bands(ax, t, y)
        else:
            ax.plot(t, y.T, color="0.7", lw=0.6)
            if y.shape[0]:
                ax.plot(t, y.mean(0), color="k", lw=1.5)
        if y.shape[0]:
            plot_bound(ax, t, np.asarray(getattr(trace, stats.BOUND_OF[field]))[finite])
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    title = scenario.name.replace("_", " ")
    what = "5–95 % band, median (black), mean (red)" if n > BAND_ABOVE else "gray, mean (black)"
    axes[0].set_title(f"{title}: {n} trials ({what})")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
