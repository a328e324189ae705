"""Replay one trial of a study alone, at the full control rate: the way to look at a failure.

The trial is drawn again from (seed, index) and run as a batch of one with
one recorded sample per control step. Its batch shape and recording layout
differ from the study's chunk, so XLA compiles another program: the replay
equals the study's trial to float32 rounding, not bit for bit
(tests/test_study.py checks it at ``REPLAY_ATOL``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from jaxident import runner, stats, study
from jaxident.rollout import Horizon


def replay(
    out,
    plant: Any,
    ranges,
    scenario: str | None,
    index: int,
    seed: int | None = None,
    record_hz: float | None = None,
) -> dict:
    """Rerun trial ``index`` of a study in ``out`` and write its NPZ trace and figure.

    Args:
      out: the study's directory (its settings give the plant, gains, horizon).
      plant, ranges: the plant the study ran on and its trial ranges.
      scenario: scenario name; may be None if the study ran only one.
      index: the trial's index in its seed's draw.
      seed: another seed than the study's (e.g. from a worst-trials table).
      record_hz: recording rate (default: the control rate, every step).

    Returns:
      ``{"trace": {field: array}, "finite", "npz", "png", "study", "stride"}``:
      ``study`` holds the study's stored per-trial results for this trial
      (None for another seed), ``stride`` the replay samples per study
      sample (None if the rates are not multiples), so that replay sample
      ``j * stride`` is the state of the study's sample ``j``.
    """
    out = Path(out)
    st = study.load_settings(out)
    names = st["scenarios"]
    if scenario is None:
        if len(names) > 1:
            raise ValueError(f"the study ran {', '.join(names)}: pass --scenario NAME")
        scenario = names[0]
    if scenario not in names:
        raise ValueError(f"the study ran {', '.join(names)}, not {scenario!r}")
    seed = st["seed"] if seed is None else int(seed)
    if not 0 <= index < (st["trials"] if seed == st["seed"] else 2**31):
        raise ValueError(f"--trial must be in [0, {st['trials']}), got {index}")
    sc = study.scenario_of(st, scenario)
    rate = round(1.0 / plant.dt, 6) if record_hz is None else record_hz
    horizon = Horizon(seconds=st["horizon_s"], record_hz=rate)
    trials = study.sampler(plant, ranges, {**st, "seed": seed}, sc)(index, 1)
    trace, finite, _ = runner.run(plant, study.gains_of(st), trials, sc, horizon, chunk=1)
    arrays = {f: np.asarray(getattr(trace, f))[0] for f in trace._fields}
    rdir = out / "replay"
    rdir.mkdir(exist_ok=True)
    stem = f"{scenario}_seed{seed}_trial{index}"
    npz = rdir / f"{stem}.npz"
    np.savez(npz, all_finite=finite[0], seed=seed, index=index, **arrays)
    png = rdir / f"{stem}.png"
    plot_trial(png, sc, arrays, title=f"{scenario}, seed {seed}, trial {index}")
    row = study_row(out, st, scenario, index) if seed == st["seed"] else None
    ratio = rate / st["record_hz"]
    stride = round(ratio) if abs(ratio - round(ratio)) < 1e-9 else None
    return {
        "trace": arrays,
        "finite": bool(finite[0]),
        "npz": npz,
        "png": png,
        "study": row,
        "stride": stride,
    }


def study_row(out: Path, st: dict, scenario: str, index: int) -> dict | None:
    """The study's stored results for one trial (from its chunk only), None if not run yet."""
    import json

    d = out / "chunks" / scenario
    start = index // st["chunk"] * st["chunk"]
    try:
        name = json.loads((d / "index.json").read_text())["chunks"][str(start)]
        with np.load(d / name) as z:
            i = int(np.nonzero(z["trial_index"] == index)[0][0])
            return {k: z[k][i] for k in z.files if k != "wall_s"}
    except (OSError, KeyError, IndexError):
        return None


def plot_trial(path: Path, scenario, tr: dict, title: str = "") -> None:
    """Estimates, errors, measured wrench, joint speeds and joint-limit margin of one trial."""
    import matplotlib.pyplot as plt

    t = tr["time"]
    fig, ax = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    for i, c in enumerate("xyz"):
        ax[0, 0].plot(t, tr["t_hat"][:, i], label=f"t̂_{c}", color=f"C{i}")
        ax[0, 0].plot(t, tr["k_hat"][:, i], label=f"k̂_{c}", color=f"C{i}", ls="--")
        ax[0, 1].plot(t, tr["p_hat"][:, i], label=f"p̂_c,{c}", color=f"C{i}")
        if "pc_cov" in tr:  # the controller's 95 % interval per axis (§2.9)
            half = 1.96 * np.sqrt(np.maximum(tr["pc_cov"][:, i, i], 0.0))
            lo, hi = tr["p_hat"][:, i] - half, tr["p_hat"][:, i] + half
            ax[0, 1].fill_between(t, lo, hi, color=f"C{i}", alpha=0.15, lw=0)
    ax[0, 0].set_ylabel("t̂ (—), k̂ (--), world")
    ax[0, 1].set_ylabel("p̂_c [m], 95 % per axis")
    errors = (("theta_t", "θ_t [rad]"), ("theta_k", "θ_k [rad]"), ("pc_error", "‖p̃_c‖ [m]"))
    for i, (q, label) in enumerate(errors):
        ax[1, 0].semilogy(t, np.maximum(tr[q], 1e-9), label=label, color=f"C{i}")
        b = stats.BOUND_OF[q]
        if b in tr:  # the controller's own 95 % bound, dotted
            ax[1, 0].semilogy(t, np.maximum(tr[b], 1e-9), color=f"C{i}", ls=":", lw=0.9)
    ax[1, 0].set_ylabel("errors; 95 % bounds dotted")
    f, tau = tr["f"], tr["tau"]
    for s in range(f.shape[1]):
        ax[1, 1].plot(t, np.linalg.norm(f[:, s], axis=-1), label=f"‖f‖ sensor {s}")
        ax[1, 1].plot(t, np.linalg.norm(tau[:, s], axis=-1), ls="--", label=f"‖τ‖ sensor {s}")
    ax[1, 1].set_ylabel("wrench [N, N m]")
    ax[2, 0].semilogy(t, np.maximum(tr["qdot_peak"], 1e-9))
    ax[2, 0].set_ylabel("max |q̇| [rad/s]")
    ax[2, 1].plot(t, tr["limit_margin"])
    ax[2, 1].axhline(0, color="r", lw=0.8)
    ax[2, 1].set_ylabel("joint-limit margin (fraction of range)")
    for a in ax.flat:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7)
    for a in ax[-1]:
        a.set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
