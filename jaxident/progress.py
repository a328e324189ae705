"""Progress of a long batched run: trials done, controlled steps/s, ETA.

On a terminal a `tqdm` bar is redrawn after every segment of the horizon
(`runner.Segmented`), so it moves during one long device call; without one
(CI, a pipe, a log file) one line is printed per finished chunk instead.
"""

from __future__ import annotations

import sys
import time

_BAR = "{l_bar}{bar}| {n:.0f}/{total_fmt} trials [{elapsed}<{remaining}{postfix}]"


class Progress:
    """Counts trial-periods as they finish and shows them.

    Args:
      total_trials: trials the run will do (all scenarios together).
      n_periods: recording periods per trial (`Horizon.layout`).
      steps_per_period: control steps per recording period.
      desc: label in front of the bar or line.
      stream: where to write (default: stderr).
      tty: force the terminal (True) or line (False) display; default: ask
        ``stream.isatty()``.
      done_trials: trials already done before this run (a resumed study),
        counted as done but not in steps/s.
    """

    def __init__(
        self,
        total_trials: int,
        n_periods: int,
        steps_per_period: int,
        desc: str = "trials",
        stream=None,
        tty: bool | None = None,
        done_trials: int = 0,
    ):
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)()) if tty is None else tty
        self.total, self.n_periods, self.per = total_trials, n_periods, steps_per_period
        self.desc = desc
        self.done = float(done_trials)
        self.steps = 0
        self.t0 = time.perf_counter()
        self.bar = None
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(
                total=total_trials,
                initial=done_trials,
                desc=desc,
                unit="trial",
                file=self.stream,
                dynamic_ncols=True,
                mininterval=0.5,
                bar_format=_BAR,
            )

    def rate(self) -> float:
        """Controlled steps per second of wall time since the start (compilation included)."""
        return self.steps / max(time.perf_counter() - self.t0, 1e-9)

    def advance(self, trials: int, periods: int) -> None:
        """``trials`` trials have run ``periods`` more recording periods."""
        frac = trials * periods / self.n_periods
        self.done += frac
        self.steps += trials * periods * self.per
        if self.bar is not None:
            self.bar.set_postfix_str(f"{self.rate():.3g} steps/s", refresh=False)
            self.bar.update(frac)

    def chunk_done(self, label: str = "") -> None:
        """A chunk is finished: without a terminal, print one line for it."""
        if self.tty:
            return
        elapsed = time.perf_counter() - self.t0
        new = self.steps / (self.n_periods * self.per) if self.n_periods else 0.0
        left = self.total - self.done
        eta = elapsed / new * left if new > 0 else float("nan")
        where = f" {label}" if label else ""
        self.stream.write(
            f"{self.desc}{where}: {round(self.done)}/{self.total} trials, "
            f"{self.rate():.3g} controlled steps/s, {elapsed:.0f} s elapsed, ETA {eta:.0f} s\n"
        )
        self.stream.flush()

    def close(self) -> None:
        """Finish the bar (no-op without a terminal)."""
        if self.bar is not None:
            self.bar.close()
