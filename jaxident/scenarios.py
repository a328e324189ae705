"""The paper's three experiments (Sec. V) as static configuration, or as per-trial data."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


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


class ScenarioData(NamedTuple):
    """The fields of a `Scenario` as per-trial arrays, to run several scenarios in one batch.

    Duck-types `Scenario` for `jaxident.controller.step` and
    `jaxident.rollout.rollout` (vmap it with the trials); the flags select
    with `jnp.where` instead of Python branches.
    """

    translate: jax.Array  # bool
    rotate: jax.Array  # bool
    v_amp: jax.Array
    w_amp: jax.Array
    freq_hz: jax.Array
    oracle_pc: jax.Array  # bool

    @staticmethod
    def stack(scenarios: Sequence[Scenario], counts: Sequence[int]) -> ScenarioData:
        """Scenario i repeated counts[i] times, in order (leading axis: trials)."""
        rep = lambda f, dtype: jnp.asarray(
            np.repeat([getattr(sc, f) for sc in scenarios], counts).astype(dtype)
        )
        return ScenarioData(
            translate=rep("translate", bool),
            rotate=rep("rotate", bool),
            v_amp=rep("v_amp", np.float32),
            w_amp=rep("w_amp", np.float32),
            freq_hz=rep("freq_hz", np.float32),
            oracle_pc=rep("oracle_pc", bool),
        )


def select(flag, on_true, on_false):
    """``on_true`` where ``flag``: a Python branch for a static flag, `jnp.where` for data.

    The static branch keeps single-scenario runs exactly as they were (the
    unused branch is not even traced); with data both are computed.
    """
    if isinstance(flag, (bool, np.bool_)):
        return on_true() if flag else on_false()
    a, b = on_true(), on_false()
    return jax.tree_util.tree_map(lambda x, y: jnp.where(flag, x, y), a, b)
