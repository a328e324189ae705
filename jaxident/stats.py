"""Distributions over trials: per-trial reductions of a trace, quantiles, worst trials.

Used by `jaxident reproduce` (whole traces in memory) and by `jaxident study`
(traces streamed in time segments, reduced as they arrive), so both report
the same statistics the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CHI2_3_95 = 7.814727903251178  # 95 % quantile of χ² with 3 degrees of freedom
CHI2_2_95 = 5.991464547107979  # and with 2

# The errors a summary reports, and the fields of a trace the reductions read.
ERRORS = ("theta_t", "theta_k", "pc_error")
# What the controller reports about its own errors (docs/ALGORITHM.md §2.9).
UNCERTAINTY = ("pc_nees", "pc_nees_perp", "pc_radius", "theta_t_bound", "theta_k_bound")
FIELDS = (*ERRORS, "pc_error_perp", "force_peak", "qdot_peak", "limit_margin", *UNCERTAINTY)

# The size of the controller's region for each error (plotted as a band).
BOUND_OF = {"theta_t": "theta_t_bound", "theta_k": "theta_k_bound", "pc_error": "pc_radius"}
SERIES = (*ERRORS, *BOUND_OF.values())

# Calibration of the reported uncertainty: at these times, the fraction of
# trials whose truth lies inside the controller's 95 % region / bound.
COVERAGE_TIMES_S = (5.0, 10.0, 25.0)
COVERAGE_TARGET = 0.95

# Convergence: the estimated angles below this [rad] and ‖p_c − p̂_c‖ below
# CONVERGED_PC [m], from some sample to the end of the run.
CONVERGED_THETA = 0.05
CONVERGED_PC = 0.02

# A joint closer to its limit than this fraction of its range counts as a hit
# (MuJoCo's limit constraint engages at the limit itself).
LIMIT_HIT_MARGIN = 1e-3

QUANTILES = (5, 50, 95, 99)
N_WORST = 10


def estimated(scenario) -> tuple[str, ...]:
    """The errors a scenario estimates: θ_t if it translates, θ_k if it rotates, and p_c."""
    out = ("theta_t",) if scenario.translate else ()
    out += ("theta_k",) if scenario.rotate else ()
    return (*out, "pc_error")


# The fields read at single samples (initial, report, final, coverage) and
# as series; the other three are read only through their extremes.
POINT_FIELDS = tuple(f for f in FIELDS if f not in ("force_peak", "qdot_peak", "limit_margin"))


def coverage_indices(record_hz: float, n_samples: int) -> dict[float, int]:
    """The sample of each `COVERAGE_TIMES_S` within the horizon."""
    out = {at: int(round(at * record_hz)) for at in COVERAGE_TIMES_S}
    return {at: j for at, j in out.items() if j < n_samples}


def summarize_segment(seg: dict, stride: int = 1, xp=np) -> dict:
    """What `TrialReducer.add_summary` takes of one segment: each field's extremes,
    the last sample not converged by each criterion, and the `POINT_FIELDS` at
    every ``stride``-th sample.

    Args:
      seg: the `FIELDS`, each of shape (..., k) for k samples.
      stride: keep samples 0, stride, 2·stride, … of the segment.
      xp: ``numpy`` on the host, ``jax.numpy`` on the device (same arithmetic:
        max, min, comparisons and indices, so both give the same bits).
    """
    below = {"pc_error": CONVERGED_PC, "theta_t": CONVERGED_THETA, "theta_k": CONVERGED_THETA}
    k = seg["pc_error"].shape[-1]
    # NaN compares False: not converged. −1: converged throughout the segment.
    last = lambda ok: xp.max(xp.where(ok, -1, xp.arange(k)), -1)
    return {
        "points": {f: seg[f][..., ::stride] for f in POINT_FIELDS},
        # max and min propagate NaN: a non-finite trial's peak reads NaN.
        "peak_force": xp.max(seg["force_peak"], -1),
        "peak_qdot": xp.max(seg["qdot_peak"], -1),
        "min_margin": xp.min(seg["limit_margin"], -1),
        "last_bad": {q: last(seg[q] < b) for q, b in below.items()},
    }


def point_stride(n_samples: int, record_hz: float, report_index: int, segment: int,
                 store_every: int) -> int:  # fmt: skip
    """The stride a segment's points may be kept at (`summarize_segment`): ``store_every``
    if every sample the reductions read (report, final, coverage, series) and every
    segment's first sample lie on it, else 1 (every sample)."""
    if store_every <= 1:
        return 1
    need = [segment, report_index, n_samples - 1, *coverage_indices(record_hz, n_samples).values()]
    return store_every if all(j % store_every == 0 for j in need) else 1


@dataclass(frozen=True)
class SegmentReduce:
    """`summarize_segment` on the device for one trial's segment trace (a
    `runner.Segmented` ``reduce``): brings back the points and extremes, not
    the whole trace (a tenth of it at the study's ``store_every``). The same
    for every scenario, so that one program serves them all."""

    stride: int = 1

    def __call__(self, trace) -> dict:
        import jax.numpy as jnp

        return summarize_segment({f: getattr(trace, f) for f in FIELDS}, self.stride, jnp)

    def floats(self, k: int) -> int:
        """Numbers brought back per trial for a segment of ``k`` samples."""
        return len(POINT_FIELDS) * -(-k // self.stride) + 6


class TrialReducer:
    """Per-trial reductions of a trace fed in time segments (host side, NumPy).

    Args:
      n: number of trials (leading axis of every segment).
      n_samples: recorded samples per trial over the horizon.
      record_hz: rate of the samples (sample j is at t = j / record_hz).
      report_index: the sample reported as "at the report time".
      angles: the angle errors that must converge (`estimated` without p_c).
      store_every: keep every this-many-th sample of the errors as a series
        (for percentile bands); 0 keeps none.
    """

    def __init__(
        self,
        n: int,
        n_samples: int,
        record_hz: float,
        report_index: int,
        angles: tuple[str, ...],
        store_every: int = 0,
    ):
        self.n, self.n_samples, self.record_hz = n, n_samples, record_hz
        self.report_index, self.angles, self.store_every = report_index, angles, store_every
        self.out: dict[str, np.ndarray] = {
            "finite": np.ones(n, bool),
            "peak_force": np.full(n, -np.inf, np.float32),
            "peak_qdot": np.full(n, -np.inf, np.float32),
            "min_margin": np.full(n, np.inf, np.float32),
        }
        self.last_bad = np.full(n, -1, np.int64)
        # Samples 0, store_every, 2·store_every, … of each series, filled as they arrive.
        n_kept = (n_samples - 1) // store_every + 1 if store_every else 0
        self.series = {q: np.full((n, n_kept), np.nan, np.float32) for q in SERIES}
        self.coverage_at = coverage_indices(record_hz, n_samples)

    def add(self, start: int, seg: dict[str, np.ndarray], finite: np.ndarray | None = None):
        """Take samples ``start … start + k − 1`` (each field of shape (n, k))."""
        seg = {f: np.asarray(seg[f]) for f in FIELDS}
        k = seg["theta_t"].shape[1]
        self.add_summary(start, k, summarize_segment(seg), finite)

    def add_summary(self, start: int, k: int, summary: dict, finite=None, stride: int = 1):
        """Take samples ``start … start + k − 1`` as `summarize_segment` (or `SegmentReduce`)
        gave them, their points kept at ``stride``."""
        o = self.out
        points = {f: np.asarray(v) for f, v in summary["points"].items()}

        def at(q, j):  # field q at sample start + j of this segment
            if j % stride:
                raise ValueError(f"sample {start + j} is not among the points (stride {stride})")
            return points[q][:, j // stride]

        if finite is not None:
            o["finite"] &= np.asarray(finite, bool)
        o["peak_force"] = np.maximum(o["peak_force"], summary["peak_force"])
        o["peak_qdot"] = np.maximum(o["peak_qdot"], summary["peak_qdot"])
        o["min_margin"] = np.minimum(o["min_margin"], summary["min_margin"])
        for q in (*ERRORS, "pc_error_perp"):
            if start == 0:
                o[f"{q}_initial"] = at(q, 0).astype(np.float32)
            if start <= self.report_index < start + k:
                o[f"{q}_at_report"] = at(q, self.report_index - start).astype(np.float32)
            if start + k == self.n_samples:
                o[f"{q}_final"] = at(q, k - 1).astype(np.float32)
        for t, j in self.coverage_at.items():
            if start <= j < start + k:
                o.update(_inside({f: at(f, j - start)[:, None] for f in points}, 0, t))
        lb = summary["last_bad"]  # the last sample where any criterion fails:
        last = np.max([np.asarray(lb[q]) for q in ("pc_error", *self.angles)], 0).astype(np.int64)
        self.last_bad = np.where(last >= 0, start + last, self.last_bad)
        if self.store_every:
            first = (-start) % self.store_every
            if first % stride or self.store_every % stride:
                raise ValueError(f"the series' samples are not among the points (stride {stride})")
            slot = (start + first) // self.store_every
            for q in SERIES:
                x = points[q][:, first // stride :: self.store_every // stride]
                self.series[q][:, slot : slot + x.shape[1]] = x

    def result(self) -> dict[str, np.ndarray]:
        """Per-trial arrays: ``{q}_initial/_at_report/_final``, peaks, margin, convergence.

        ``converge_s`` is the first time from which the run stays converged
        (NaN: not converged at the end); ``series_{q}`` the stored samples.
        """
        o = dict(self.out)
        idx = self.last_bad + 1
        o["converge_s"] = np.where(idx < self.n_samples, idx / self.record_hz, np.nan).astype(
            np.float32
        )
        if self.store_every:
            o.update({f"series_{q}": x for q, x in self.series.items()})
        return o


def _inside(seg: dict, j: int, at: float) -> dict[str, np.ndarray]:
    """Per trial at sample j: whether the truth is inside each reported region, and its size."""
    x = lambda f: np.asarray(seg[f])[:, j]
    tag = f"{at:g}s"
    return {
        f"inside_pc_region_{tag}": x("pc_nees") <= CHI2_3_95,
        f"inside_pc_region_off_axis_{tag}": x("pc_nees_perp") <= CHI2_2_95,
        f"inside_theta_t_{tag}": x("theta_t") <= x("theta_t_bound"),
        f"inside_theta_k_{tag}": x("theta_k") <= x("theta_k_bound"),
        f"size_pc_region_{tag}": x("pc_radius").astype(np.float32),
        f"size_theta_t_{tag}": x("theta_t_bound").astype(np.float32),
        f"size_theta_k_{tag}": x("theta_k_bound").astype(np.float32),
    }


def coverage(res: dict, scenario, finite: np.ndarray) -> dict:
    """The calibration block of a summary: per time, for each reported region of an
    estimated quantity, the fraction of finite trials whose truth lies inside it
    (target `COVERAGE_TARGET`) and the region's median size (m for p_c, rad)."""
    angles = [q for q, on in (("theta_t", scenario.translate), ("theta_k", scenario.rotate)) if on]
    names = [*angles, "pc_region", "pc_region_off_axis"]
    out = {
        "target": COVERAGE_TARGET,
        "regions": {
            "pc_region": "Σ's 95 % ellipsoid about p̂_c (χ²₃), size: its largest semi-axis [m]",
            "pc_region_off_axis": "Σ's 95 % ellipse normal to k̂ (χ²₂): the part the motion uses",
            "theta_t": "θ_t ≤ the controller's 95 % bound [rad]",
            "theta_k": "θ_k ≤ the controller's 95 % bound [rad]",
        },
    }
    for at in COVERAGE_TIMES_S:
        tag = f"{at:g}s"
        if f"inside_pc_region_{tag}" not in res or not finite.any():
            continue
        row = {}
        for name in names:
            inside = np.asarray(res[f"inside_{name}_{tag}"])[finite]
            row[name] = {"fraction": float(np.mean(inside))}
            if f"size_{name}_{tag}" in res:
                size = np.asarray(res[f"size_{name}_{tag}"])[finite]
                row[name]["median_size"] = float(np.median(size))
        out[f"at_{tag}"] = row
    return out


def reduce_trace(trace, finite, report_index: int, record_hz: float, scenario, store_every=0):
    """`TrialReducer` over a whole trace in memory (a `Trace` of trials × samples)."""
    n, n_samples = np.asarray(trace.theta_t).shape
    angles = tuple(q for q in estimated(scenario) if q != "pc_error")
    r = TrialReducer(n, n_samples, record_hz, report_index, angles, store_every)
    r.add(0, {f: np.asarray(getattr(trace, f)) for f in FIELDS}, finite)
    return r.result()


def distribution(x: np.ndarray) -> dict | None:
    """mean, std, p5, p50, p95, p99, max of the finite values (None if there are none).

    Quantiles are NumPy's default (linear interpolation between order statistics).
    """
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return None
    q = np.percentile(x, QUANTILES)
    out = {"n": int(x.size), "mean": float(x.mean()), "std": float(x.std())}
    out.update({f"p{p}": float(v) for p, v in zip(QUANTILES, q, strict=True)})
    out["max"] = float(x.max())
    return out


def worst(values: np.ndarray, index: np.ndarray, seed: int, ok: np.ndarray, n=N_WORST):
    """The ``n`` largest ``values`` among ``ok`` trials: [{seed, index, value}], largest first."""
    v = np.where(ok, np.asarray(values, np.float64), -np.inf)
    order = np.argsort(-v, kind="stable")[: min(n, int(ok.sum()))]
    return [{"seed": int(seed), "index": int(index[i]), "value": float(v[i])} for i in order]


def summarize(res: dict, scenario, seed: int, index: np.ndarray | None = None) -> dict:
    """Distributions of one scenario's per-trial reductions (`TrialReducer.result`).

    Statistics are over the finite trials; non-finite and joint-limit trials
    are listed by index. ``worse_than_start``: the fraction of finite trials
    whose last sample of an error exceeds its t = 0 sample.
    """
    finite = np.asarray(res["finite"], bool)
    n = finite.size
    index = np.arange(n) if index is None else np.asarray(index)
    qs = estimated(scenario)
    errors, worse = {}, {}
    for q in qs:
        at = np.asarray(res[f"{q}_at_report"])
        errors[q] = {
            "initial": distribution(res[f"{q}_initial"][finite]),
            "at_report": distribution(at[finite]),
        }
        fin = res[f"{q}_final"][finite]
        worse[q] = float(np.mean(fin > res[f"{q}_initial"][finite])) if finite.any() else None
    conv = np.asarray(res["converge_s"])[finite]
    margin = np.asarray(res["min_margin"])
    hits = finite & (margin < LIMIT_HIT_MARGIN)
    out = {
        "n_trials": int(n),
        "n_finite": int(finite.sum()),
        "errors": errors,
        "worse_than_start": worse,
        "convergence": {
            "criterion": f"{', '.join(q for q in qs if q != 'pc_error')} < {CONVERGED_THETA} "
            f"rad and pc_error < {CONVERGED_PC} m until the end",
            "fraction_never": float(np.mean(np.isnan(conv))) if conv.size else None,
            "time_s": distribution(conv),
        },
        "nonfinite_trials": [int(i) for i in index[~finite]],
        "joint_limit_trials": [int(i) for i in index[hits]],
        "min_margin": float(margin[finite].min()) if finite.any() else None,
        "peak_force_N": distribution(np.asarray(res["peak_force"])[finite]),
        "peak_qdot_rad_s": distribution(np.asarray(res["peak_qdot"])[finite]),
        "coverage": coverage(res, scenario, finite),
        "worst": {
            **{f"{q}_at_report": worst(res[f"{q}_at_report"], index, seed, finite) for q in qs},
            "peak_force": worst(res["peak_force"], index, seed, finite),
        },
    }
    return out


def tails(res: dict, scenario, index: np.ndarray | None = None) -> dict:
    """The tail block of `reproduce`'s summary.json: p95/p99/max, worse-than-start, peaks."""
    s = summarize(res, scenario, 0, index)
    keys = ("p95", "p99", "max")
    pick = lambda d, ks: None if d is None else {k: d[k] for k in ks}
    return {
        "errors_at_report": {q: pick(s["errors"][q]["at_report"], keys) for q in s["errors"]},
        "worse_than_start": s["worse_than_start"],
        "nonfinite_trials": s["nonfinite_trials"],
        "joint_limit_trials": s["joint_limit_trials"],
        "peak_force_N": pick(s["peak_force_N"], ("p50", "p95", "p99", "max")),
        "coverage": s["coverage"],
    }
