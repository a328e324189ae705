"""Per-trial physics: friction, constraint compliance, sensor noise, line contact, backlash.

These are data of each trial, not constants of a plant: `PhysicsParams` is a
leaf of `jaxident.types.TrialParams`, drawn (uniformly, one key per trial)
from the `PhysicsRanges` of the trial configuration
(`jaxident.trials.TrialRanges.physics`), so one compilation serves a batch
of objects with different friction, stiffness and sensors. A range with
``low == high`` gives exactly that constant.

Each plant says which fields it models and what their defaults are
(``plant.physics_defaults()``, ``plant.physics_modelled``): the analytic
plant models all of them (`DEFAULTS` are its values); the MJX plant models
the friction of the object's joints and the sensor noise, with its own
defaults. A named preset (`PHYSICS`, `get_physics`; ``--physics NAME`` on
the command line) is resolved against those: ``"default"`` keeps every
default, ``"wide"`` draws each modelled field from a wide range, absolute
for friction, line offset and backlash, relative to the plant's default for
stiffness, damping and noise (docs/ALGORITHM.md §3.1, which tabulates them).
The constant sensor biases stay where they were (`TrialParams.sensor_bias`,
standard deviations ``TrialRanges.bias_f``, ``bias_tau``); a preset may
widen them too.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array


class PhysicsParams(NamedTuple):
    """The physics of one trial (scalars in the trial's dtype; plants read what they model)."""

    friction_t: Array  # shape=(), Coulomb friction along t [N]
    viscous_t: Array  # shape=(), viscous friction along t [N s/m]
    friction_r: Array  # shape=(), Coulomb friction about k [N m]
    viscous_r: Array  # shape=(), viscous friction about k [N m s/rad]
    stiffness_t: Array  # shape=(), constraint spring normal to t [N/m]
    damping_t: Array  # shape=(), constraint damper normal to t [N s/m]
    stiffness_r: Array  # shape=(), constraint spring normal to k [N m/rad]
    damping_r: Array  # shape=(), constraint damper normal to k [N m s/rad]
    sigma_f: Array  # shape=(), white force-sensor noise [N]
    sigma_tau: Array  # shape=(), white torque-sensor noise [N m]
    line_offset: Array  # shape=(), where along the rod the contact force acts [m]
    backlash: Array  # shape=(), free play about the axes normal to k [rad]


FIELDS = PhysicsParams._fields

# The analytic plant's values (the defaults of `PhysicsRanges`).
DEFAULTS: dict[str, float] = {
    "friction_t": 3.0,
    "viscous_t": 0.0,
    "friction_r": 0.0,
    "viscous_r": 0.0,
    "stiffness_t": 5000.0,
    "damping_t": 20.0,
    "stiffness_r": 200.0,
    "damping_r": 0.5,
    "sigma_f": 0.3,
    "sigma_tau": 0.02,
    "line_offset": 0.0,
    "backlash": 0.0,
}

# What each field is, for the messages; stiffnesses must be > 0, the rest >= 0.
_WHAT = {
    "friction_t": "Coulomb friction along t [N]",
    "viscous_t": "viscous friction along t [N s/m]",
    "friction_r": "Coulomb friction about k [N m]",
    "viscous_r": "viscous friction about k [N m s/rad]",
    "stiffness_t": "constraint stiffness normal to t [N/m]",
    "damping_t": "constraint damping normal to t [N s/m]",
    "stiffness_r": "constraint stiffness normal to k [N m/rad]",
    "damping_r": "constraint damping normal to k [N m s/rad]",
    "sigma_f": "force-sensor noise [N]",
    "sigma_tau": "torque-sensor noise [N m]",
    "line_offset": "line-contact offset [m]",
    "backlash": "backlash [rad]",
}
POSITIVE = ("stiffness_t", "stiffness_r")


def _pair(name: str, value) -> tuple[float, float]:
    """``value`` as a checked ``(low, high)`` pair of floats."""
    try:
        low, high = value
        low, high = float(low), float(high)
    except (TypeError, ValueError):
        raise ValueError(
            f"physics.{name} must be a (low, high) pair of numbers, got {value!r}; for a "
            f"constant give ({value!r}, {value!r}) or PhysicsRanges.fixed({name}=VALUE)"
        ) from None
    if not (math.isfinite(low) and math.isfinite(high)):
        raise ValueError(f"physics.{name} = ({low:g}, {high:g}) must be finite; give numbers")
    if low > high:
        raise ValueError(
            f"physics.{name} = ({low:g}, {high:g}) has low > high; give (low, high) with "
            f"low <= high: ({high:g}, {low:g})"
        )
    what = _WHAT[name]
    if name in POSITIVE and not low > 0:
        raise ValueError(
            f"physics.{name} = ({low:g}, {high:g}) must be > 0: a {what} of zero leaves that "
            f"direction unconstrained; give a positive range, e.g. "
            f"({0.3 * DEFAULTS[name]:g}, {3 * DEFAULTS[name]:g})"
        )
    if low < 0:
        raise ValueError(
            f"physics.{name} = ({low:g}, {high:g}): a {what} cannot be negative; give a range "
            f"within [0, inf), e.g. (0, {max(high, 0.0):g})"
        )
    return low, high


@dataclasses.dataclass(frozen=True)
class PhysicsRanges:
    """Where each trial's `PhysicsParams` are drawn from: a ``(low, high)`` pair per field.

    Each field is drawn uniformly from its pair; ``low == high`` is that
    constant exactly. The defaults are the analytic plant's constants
    (`DEFAULTS`); the MJX plant's are in ``MJXPlant.trial_ranges()``.
    Units and meaning: those of `PhysicsParams`.

    Raises:
      ValueError: for a value that is not a pair of finite numbers, low > high,
        a negative friction, damping, noise, offset or backlash, or a
        stiffness <= 0 (the message names the field and the fix).
    """

    friction_t: tuple[float, float] = (DEFAULTS["friction_t"],) * 2
    viscous_t: tuple[float, float] = (DEFAULTS["viscous_t"],) * 2
    friction_r: tuple[float, float] = (DEFAULTS["friction_r"],) * 2
    viscous_r: tuple[float, float] = (DEFAULTS["viscous_r"],) * 2
    stiffness_t: tuple[float, float] = (DEFAULTS["stiffness_t"],) * 2
    damping_t: tuple[float, float] = (DEFAULTS["damping_t"],) * 2
    stiffness_r: tuple[float, float] = (DEFAULTS["stiffness_r"],) * 2
    damping_r: tuple[float, float] = (DEFAULTS["damping_r"],) * 2
    sigma_f: tuple[float, float] = (DEFAULTS["sigma_f"],) * 2
    sigma_tau: tuple[float, float] = (DEFAULTS["sigma_tau"],) * 2
    line_offset: tuple[float, float] = (DEFAULTS["line_offset"],) * 2
    backlash: tuple[float, float] = (DEFAULTS["backlash"],) * 2

    def __post_init__(self):
        for name in FIELDS:
            object.__setattr__(self, name, _pair(name, getattr(self, name)))

    @classmethod
    def fixed(cls, **values: float) -> PhysicsRanges:
        """Constant ranges: ``values`` (single numbers) and `DEFAULTS` for the other fields."""
        _check_names(values)
        return cls(**{k: (float(v), float(v)) for k, v in {**DEFAULTS, **values}.items()})

    def replace(self, **values) -> PhysicsRanges:
        """A copy with some fields changed: each a ``(low, high)`` pair or a constant."""
        _check_names(values)
        pairs = {k: v if isinstance(v, tuple | list) else (v, v) for k, v in values.items()}
        return dataclasses.replace(self, **pairs)

    def low(self) -> tuple[float, ...]:
        """The lower ends, in `FIELDS` order."""
        return tuple(getattr(self, k)[0] for k in FIELDS)

    def high(self) -> tuple[float, ...]:
        """The upper ends, in `FIELDS` order."""
        return tuple(getattr(self, k)[1] for k in FIELDS)


def _check_names(values: Mapping) -> None:
    unknown = sorted(set(values) - set(FIELDS))
    if unknown:
        raise ValueError(
            f"unknown physics field(s) {', '.join(unknown)}; choose from {', '.join(FIELDS)}"
        )


def sample(key: Array, ranges: PhysicsRanges | tuple, dtype=jnp.float32) -> PhysicsParams:
    """One trial's physics, each field uniform in its range (vmappable over keys).

    Args:
      key: the trial's physics key.
      ranges: the `PhysicsRanges`, or its bounds ``(low, high)`` as arrays of
        shape (len(FIELDS),) (data, so one compilation serves any ranges).
      dtype: floating dtype of the result.
    """
    low, high = (ranges.low(), ranges.high()) if isinstance(ranges, PhysicsRanges) else ranges
    low, high = jnp.asarray(low, dtype), jnp.asarray(high, dtype)
    u = jax.random.uniform(key, (len(FIELDS),), dtype)
    x = low + (high - low) * u  # low == high: exactly low
    return PhysicsParams(*(x[i] for i in range(len(FIELDS))))


def constant(dtype=jnp.float32, **values: float) -> PhysicsParams:
    """One trial's physics from values (`DEFAULTS` for the others), e.g. for a hand-made trial."""
    _check_names(values)
    v = {**DEFAULTS, **values}
    return PhysicsParams(**{k: jnp.asarray(v[k], dtype) for k in FIELDS})


@dataclasses.dataclass(frozen=True)
class PhysicsPreset:
    """A named choice of physics ranges, resolved against a plant's defaults.

    Attributes:
      description: one line for ``--help`` and the docs.
      absolute: ``(field, (low, high))`` pairs, in the field's units.
      relative: ``(field, (low, high))`` pairs, multiples of the plant's default.
      bias_f, bias_tau: standard deviations of the constant sensor biases
        (``TrialRanges.bias_f``, ``bias_tau``) [N, N m]; None keeps the
        trial configuration's.
    """

    description: str
    absolute: tuple = ()
    relative: tuple = ()
    bias_f: float | None = None
    bias_tau: float | None = None

    def ranges(
        self, defaults: Mapping[str, float] = DEFAULTS, modelled: Iterable[str] = FIELDS
    ) -> PhysicsRanges:
        """The ranges for a plant: its ``defaults``, widened where it models the field.

        Args:
          defaults: the plant's value of every field (``plant.physics_defaults()``).
          modelled: the fields the plant uses (``plant.physics_modelled``); the
            others stay at their defaults, which that plant ignores.
        """
        modelled = set(modelled)
        out = {k: (float(defaults[k]),) * 2 for k in FIELDS}
        for k, (lo, hi) in self.absolute:
            if k in modelled:
                out[k] = (lo, hi)
        for k, (lo, hi) in self.relative:
            if k in modelled:
                out[k] = (lo * out[k][0], hi * out[k][0])
        return PhysicsRanges(**out)

    def apply(self, trial_ranges, plant=None):
        """``trial_ranges`` (a `jaxident.trials.TrialRanges`) with this preset's physics
        and biases for ``plant`` (None: the analytic plant's defaults)."""
        defaults = plant.physics_defaults() if plant is not None else DEFAULTS
        modelled = getattr(plant, "physics_modelled", FIELDS)
        changes = {"physics": self.ranges(defaults, modelled)}
        if self.bias_f is not None:
            changes["bias_f"] = self.bias_f
        if self.bias_tau is not None:
            changes["bias_tau"] = self.bias_tau
        return dataclasses.replace(trial_ranges, **changes)


PHYSICS: dict[str, PhysicsPreset] = {
    "default": PhysicsPreset("every value at the plant's default (one object, as in the paper)"),
    "wide": PhysicsPreset(
        "friction, compliance, noise, biases, line contact and backlash drawn per trial "
        "from wide ranges (docs/ALGORITHM.md §3.1)",
        absolute=(
            ("friction_t", (0.0, 6.0)),
            ("viscous_t", (0.0, 5.0)),
            ("friction_r", (0.0, 0.3)),
            ("viscous_r", (0.0, 0.2)),
            ("line_offset", (0.0, 0.02)),
            ("backlash", (0.0, 0.01)),
        ),
        relative=(
            ("stiffness_t", (0.3, 3.0)),
            ("stiffness_r", (0.3, 3.0)),
            # Softer only: a stiffer damper feeds the command through to the wrench
            # past the PI loops' bound (docs/ALGORITHM.md §3.1).
            ("damping_t", (0.5, 1.0)),
            ("damping_r", (0.5, 1.0)),
            ("sigma_f", (0.5, 3.0)),
            ("sigma_tau", (0.5, 3.0)),
        ),
        bias_f=0.3,
        bias_tau=0.02,
    ),
}


def get_physics(name: str) -> PhysicsPreset:
    """The preset called ``name``.

    Raises:
      ValueError: for an unknown name, listing the valid ones.
    """
    if name not in PHYSICS:
        raise ValueError(f"unknown physics preset {name!r}; choose one of {', '.join(PHYSICS)}")
    return PHYSICS[name]


__all__ = [
    "DEFAULTS",
    "FIELDS",
    "POSITIVE",
    "PHYSICS",
    "PhysicsParams",
    "PhysicsPreset",
    "PhysicsRanges",
    "constant",
    "get_physics",
    "sample",
]
