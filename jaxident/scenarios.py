"""The paper's three experiments (Sec. V) as static configuration."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Scenario:
    """What the controller commands and estimates in one experiment.

    Attributes:
      name: identifier used in results.
      translate: command the sliding velocity v_s = R_e2 v_ref, eq. (14),
        and estimate t with (16).
      rotate: command ω_r = R_e2 ω_ref, eq. (17), and estimate k with (18).
      v_amp: amplitude of the v_d sinusoid [m/s].
      w_amp: amplitude of the ω_d sinusoid [rad/s].
      freq_hz: frequency of both sinusoids.
      oracle_pc: diagnostic only: hand the true joint location to the
        controller instead of the filter's estimate. Never a default.
    """

    name: str
    translate: bool
    rotate: bool
    v_amp: float = 0.01
    w_amp: float = 0.1
    freq_hz: float = 0.1
    oracle_pc: bool = False


TRANSLATIONAL = Scenario("translational", translate=True, rotate=False)
ROTATIONAL = Scenario("rotational", translate=False, rotate=True)
SIMULTANEOUS = Scenario("simultaneous", translate=True, rotate=True, w_amp=0.05)
SIMULTANEOUS_TRUE_PC = dataclasses.replace(
    SIMULTANEOUS, name="simultaneous_true_pc", oracle_pc=True
)

SCENARIOS = {s.name: s for s in (TRANSLATIONAL, ROTATIONAL, SIMULTANEOUS, SIMULTANEOUS_TRUE_PC)}


def get_scenario(name: str) -> Scenario:
    """Look a scenario up by name; the error lists the valid names."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; choose from {', '.join(SCENARIOS)}") from None
