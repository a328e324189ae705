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
      freq_hz: frequency of the v_d sinusoid (and of ω_d, see ``w_freq_ratio``).
      oracle_pc: diagnostic only: hand the true joint location to the
        controller instead of the filter's estimate. Never a default.
      null_eps: regularisation ε of the null-space projector's inverse
        (1e-4 = λ by default; the paper's Moore–Penrose projector: 1e-9).
      rotation_force_loop: in a rotation-only run, keep the force loop (15)
        active with v_d = 0, so the force normal to the (known) t is
        regulated instead of left to grow.
      max_force: if set, the feedforward references v_d and ω_d are scaled
        down smoothly as the measured force approaches this value [N]
        (docs/ALGORITHM.md §2.6); None: no limit (the paper).
      limit_width: if set (default 0.1), the ECTS step weights each joint
        by its distance to its nearer limit over this last fraction of its
        range (a weighted damped least squares, docs/ALGORITHM.md §2.5);
        None: the paper's unweighted step.
      w_freq_ratio: in runs that translate and rotate, the frequency of ω_d
        over that of v_d (docs/ALGORITHM.md §2.7). 1: the paper's common
        frequency, with which the rotation's disturbance (19) of the force
        loop correlates with v_d and biases t̂ through (16); 2 (default):
        the two are orthogonal over each v_d period. Ignored in runs that
        only translate or only rotate.
      loop: name of the loop variant these flags came from (see `LOOPS`);
        the defaults are the ``"safe"`` loop.
      limit_stop: if set (a fraction of the range, e.g. 0.05), the feedforward
        references v_d and ω_d are slowed as a joint that they move towards its
        nearer limit comes within that fraction of its range, down to a stop
        at `jaxident.controller.LIMIT_STOP_MARGIN` (docs/STUDIES.md §1.5: the wrist that the
        rotation's sweep drives onto its limit, which the joint weighting
        cannot spare). None (default): off, as in the paper.
      observation: the joint-location filter's observation model (see
        `OBSERVATIONS`): ``"paper"`` (default), all three rows of (12);
        ``"robust"``, only the torque about k̂, which a hinge cannot transmit
        (docs/ALGORITHM.md §2.8). `with_observation` also takes a rule of
        `OBSERVATION_RULES` and stores the model it picks for this scenario.
      tracking_power: if set (the ``"tracking"`` loop: 2), the adaptive laws
        (16), (18) weight their speed v_d (ω_d) by how closely the joint
        executes it, ``max(0, 1 − |1 − s_m/s_d|)**power`` with s_m the measured
        speed along t̂ (about k̂): the laws' premise is a motion executed as
        commanded, which a joint that sticks under friction, or lurches free,
        breaks (docs/ALGORITHM.md §2.10). None (default): the paper's laws.
    """

    name: str
    translate: bool
    rotate: bool
    v_amp: float = 0.01
    w_amp: float = 0.1
    freq_hz: float = 0.1
    oracle_pc: bool = False
    null_eps: float = 1e-4
    rotation_force_loop: bool = False
    max_force: float | None = None
    limit_width: float | None = 0.1
    w_freq_ratio: float = 2.0
    loop: str = "safe"
    observation: str = "paper"
    limit_stop: float | None = None
    tracking_power: float | None = None

    def with_limit_stop(self, width: float | None) -> Scenario:
        """This scenario with the joint-limit slow-down of ``width`` (None: off)."""
        return dataclasses.replace(self, limit_stop=check_limit_stop(width))

    def with_observation(self, observation: str) -> Scenario:
        """This scenario with the joint-location observation model ``observation``:
        a model of `OBSERVATIONS`, or a rule of `OBSERVATION_RULES`, resolved to the
        model it picks for this scenario's motion."""
        if observation == "paper-in-rotation":
            observation = "paper" if self.rotate else "robust"
        if observation not in OBSERVATIONS:
            raise ValueError(
                f"unknown observation model {observation!r}; choose from "
                f"{', '.join(OBSERVATION_CHOICES)}"
            )
        return dataclasses.replace(self, observation=observation)

    def with_loop(self, loop: str, max_force: float | None = None) -> Scenario:
        """This scenario with the flags of loop variant ``loop`` and a force limit."""
        if loop not in LOOPS:
            raise ValueError(f"unknown loop {loop!r}; choose from {', '.join(LOOPS)}")
        if max_force is not None and not max_force > 0:
            raise ValueError(f"max_force must be a positive force in N or None, got {max_force}")
        return dataclasses.replace(self, loop=loop, max_force=max_force, **LOOPS[loop])


# Loop variants (docs/ALGORITHM.md §2.5). "paper": the paper's ECTS step.
# "safe" (default): the same, but the null-space projector is regularised by
# λ (float32 resolves it near a singularity) and the DLS step weighs joints
# down over the last 10 % of their range, so the arms stay off their limits;
# away from limits and singularities it is the paper's step.
# In runs that translate and rotate at once, "safe" and "robust" also run ω_d
# at twice the frequency of v_d (ALGORITHM.md §2.7), so that the disturbance
# (19) does not bias t̂; one-DOF runs are the paper's there. "robust": safe,
# plus the force loop (15) in rotation-only runs (bounded contact force).
# "tracking": robust, plus adaptive laws that read the feedback only while the
# joint moves as commanded (ALGORITHM.md §2.10): a joint that sticks under
# Coulomb friction, or lurches free, tells nothing about its direction.
_ROBUST = dict(
    null_eps=1e-4, rotation_force_loop=True, limit_width=0.1, w_freq_ratio=2.0, tracking_power=None
)
LOOPS = {
    "paper": dict(
        null_eps=1e-9,
        rotation_force_loop=False,
        limit_width=None,
        w_freq_ratio=1.0,
        tracking_power=None,
    ),
    "safe": {**_ROBUST, "rotation_force_loop": False},
    "robust": _ROBUST,
    "tracking": {**_ROBUST, "tracking_power": 2.0},
}
DEFAULT_LOOP = "safe"

# Observation models of the joint-location filter (docs/ALGORITHM.md §2.8).
OBSERVATIONS = {
    "paper": "all three rows of (12): the joint transmits no torque",
    "robust": "only the torque about k̂, which a hinge cannot transmit (line contacts)",
}
# Rules that pick one of `OBSERVATIONS` per scenario (`Scenario.with_observation`).
# "paper-in-rotation": the paper's (12) in runs that rotate, "robust" in runs that
# only translate. With one sensor and the force regulated along the contact
# normal, "robust" cannot see the joint's offset along that normal, and in
# rotation that offset costs the tracking loop's t̂ (docs/STUDIES.md §1.5); in
# translation the hinge's torque, read as a lever arm by (12), walks p̂_c away
# (§1.8).
OBSERVATION_RULES = {
    "paper-in-rotation": "'paper' in runs that rotate, 'robust' in runs that only translate",
}
OBSERVATION_CHOICES = (*OBSERVATIONS, *OBSERVATION_RULES)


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
    null_eps: jax.Array
    rotation_force_loop: jax.Array  # bool
    max_force: jax.Array  # inf: no limit
    limit_width: jax.Array  # 0: no joint weighting
    w_freq_ratio: jax.Array
    # width of the joint-limit slow-down, 0 where off; None where no trial uses it
    limit_stop: jax.Array | None
    # bool: observation "robust"; None where no trial uses it, so that a batch of
    # the paper's model compiles exactly the paper's filter (no leaves: vmap skips it).
    axis_observation: jax.Array | None
    # the adaptive laws' tracking weight's power, 0 where off; None where no trial uses it
    tracking_power: jax.Array | None = None

    @staticmethod
    def stack(
        scenarios: Sequence[Scenario], counts: Sequence[int], dtype=np.float32
    ) -> ScenarioData:
        """Scenario i repeated counts[i] times, in order (leading axis: trials).

        ``dtype``: of the float fields (float64 to run a float64 rollout with
        the scenarios' exact amplitudes).
        """
        rep = lambda values, dt=dtype: jnp.asarray(np.repeat(values, counts).astype(dt))
        field = lambda f, dt=dtype: rep([getattr(sc, f) for sc in scenarios], dt)
        return ScenarioData(
            translate=field("translate", bool),
            rotate=field("rotate", bool),
            v_amp=field("v_amp"),
            w_amp=field("w_amp"),
            freq_hz=field("freq_hz"),
            oracle_pc=field("oracle_pc", bool),
            null_eps=field("null_eps"),
            rotation_force_loop=field("rotation_force_loop", bool),
            max_force=rep([np.inf if sc.max_force is None else sc.max_force for sc in scenarios]),
            limit_width=rep([sc.limit_width or 0.0 for sc in scenarios]),
            w_freq_ratio=field("w_freq_ratio"),
            limit_stop=_widths_or_none(
                np.repeat([sc.limit_stop or 0.0 for sc in scenarios], counts), dtype
            ),
            axis_observation=_flags_or_none(
                np.repeat([sc.observation == "robust" for sc in scenarios], counts)
            ),
            tracking_power=_widths_or_none(
                np.repeat([sc.tracking_power or 0.0 for sc in scenarios], counts), dtype
            ),
        )


def check_limit_stop(width: float | None) -> float | None:
    """``width`` if it is a valid `Scenario.limit_stop` (None, or in (0, 0.5)).

    Raises:
      ValueError: naming the valid range.
    """
    if width is not None and not 0 < width < 0.5:
        raise ValueError(
            f"limit_stop must be a fraction of the joint range in (0, 0.5), e.g. 0.05, "
            f"or None (off), got {width}"
        )
    return width


def _widths_or_none(widths: np.ndarray, dtype=np.float32):
    """The per-trial widths as an array, or None if all are 0 (off)."""
    return jnp.asarray(widths.astype(dtype)) if widths.any() else None


def _flags_or_none(flags: np.ndarray):
    """The per-trial flags as an array, or None if none is set."""
    return jnp.asarray(flags) if flags.any() else None


def select(flag, on_true, on_false):
    """``on_true`` where ``flag``: a Python branch for a static flag, `jnp.where` for data.

    The static branch keeps single-scenario runs exactly as they were (the
    unused branch is not even traced); with data both are computed.
    """
    if isinstance(flag, (bool, np.bool_)):
        return on_true() if flag else on_false()
    a, b = on_true(), on_false()
    return jax.tree_util.tree_map(lambda x, y: jnp.where(flag, x, y), a, b)


def axis_observation(scenario):
    """Whether the filter observes only the torque about k̂ (a bool, or a per-trial array)."""
    if isinstance(scenario, ScenarioData):
        flags = scenario.axis_observation
        return False if flags is None else flags
    return scenario.observation == "robust"


def both_dof(scenario):
    """Whether the run translates and rotates at once (a bool, or a per-trial array)."""
    if isinstance(scenario.translate, (bool, np.bool_)) and isinstance(
        scenario.rotate, (bool, np.bool_)
    ):
        return bool(scenario.translate and scenario.rotate)
    return jnp.logical_and(scenario.translate, scenario.rotate)
