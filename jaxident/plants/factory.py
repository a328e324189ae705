"""Plants by name, with the trial ranges each is comfortable with."""

from __future__ import annotations

from jaxident.physics import get_physics
from jaxident.plants.base import Plant
from jaxident.scenarios import DEFAULT_LOOP, Scenario, get_scenario
from jaxident.trials import TrialRanges

PLANTS = ("analytic", "mjx")
# The joint-location filter's observation model that matches each plant's joint
# (``--observation``'s default; docs/ALGORITHM.md §2.8). The analytic plant's
# joint is the paper's point contact, which transmits no torque: all three rows
# of (12) hold. The MJX plant's joint is a real hinge (and slide), which
# transmits every torque normal to k, as any robot's object does: only the
# torque about k is free of it ("robust"). With the paper's model on MJX, that
# torque is read as a lever arm, and in translation p̂_c ends farther from p_c
# than it started in a third of the trials (docs/STUDIES.md §1.8).
JOINT_OBSERVATION = {"analytic": "paper", "mjx": "robust"}
# Where a loop runs better with another model than its plant's joint's: the
# `tracking` loop (the shipped preset's) on MJX reads all of (12) in runs that
# rotate. There `robust` leaves the joint's offset along the contact normal
# where its prior put it, the rotation's velocity at that wrong p̂_c reads as
# sliding, and the tracking weight throttles t̂'s law in exactly those grasps:
# simultaneous θ_t p99/mean 3.90-3.96 over 8 192 MJX trials at each of two
# seeds, against 2.39-2.42 with (12), every trial finite, below its start and
# off its limits (docs/STUDIES.md §1.5).
LOOP_OBSERVATION = {("mjx", "tracking"): "paper-in-rotation"}
# The joint-limit slow-down each plant's `safe` and `robust` loops run
# (``--limit-stop``'s default; docs/ALGORITHM.md §2.6). The analytic plant has
# no joint limits. On MJX, rotation drives the rod arm's wrist flex onto its
# limit in 0.7 % of the grasps, which the joint weighting cannot prevent; the
# slow-down keeps each of them 1.5 % of the range off it (docs/STUDIES.md §1.5).
# The paper's loop stays the paper's: off.
PLANT_LIMIT_STOP = {"analytic": None, "mjx": 0.05}


def _known(plant: str) -> str:
    """``plant`` if it names one of `PLANTS`; else a ValueError naming them."""
    if plant not in PLANTS:
        raise ValueError(f"unknown plant {plant!r}; choose one of {', '.join(PLANTS)}")
    return plant


def default_observation(plant: str, loop: str = DEFAULT_LOOP) -> str:
    """The observation model (or rule, `jaxident.scenarios.OBSERVATION_RULES`) that
    plant ``plant`` runs with loop ``loop``: `LOOP_OBSERVATION`'s if it names the
    pair, else the model of the plant's joint (`JOINT_OBSERVATION`).

    Raises:
      ValueError: for an unknown plant.
    """
    return LOOP_OBSERVATION.get((plant, loop), JOINT_OBSERVATION[_known(plant)])


def default_limit_stop(plant: str, loop: str) -> float | None:
    """The joint-limit slow-down width plant ``plant`` runs with loop ``loop``
    (`PLANT_LIMIT_STOP`; None, off, for the paper's loop).

    Raises:
      ValueError: for an unknown plant.
    """
    return None if loop == "paper" else PLANT_LIMIT_STOP[_known(plant)]


def plant_scenario(
    plant: str, name: str, loop: str = DEFAULT_LOOP, max_force: float | None = None
) -> Scenario:
    """Scenario ``name`` as the commands run it on plant ``plant``: loop variant
    ``loop`` with force limit ``max_force``, the plant's observation model for that
    loop (`default_observation`) and its joint-limit slow-down for that loop
    (`default_limit_stop`). `get_scenario` alone gives the paper's observation
    and no slow-down, the analytic plant's defaults.

    Raises:
      ValueError: for an unknown plant, scenario or loop, or a non-positive force.
    """
    sc = get_scenario(name).with_loop(loop, max_force)
    sc = sc.with_observation(default_observation(plant, loop))
    return sc.with_limit_stop(default_limit_stop(plant, loop))


def make_plant(
    name: str,
    control_hz: float | None = None,
    sensors: int = 1,
    robot=None,
    rod_site: str | None = None,
    surface_site: str | None = None,
    physics: str = "default",
):
    """The plant called ``name`` and its `TrialRanges`.

    Args:
      name: ``"analytic"`` (the paper's kinetostatic model) or ``"mjx"``.
      control_hz: control rate (default: 1000 Hz on the analytic plant, the
        MJX plant's own default on mjx).
      sensors: wrist force/torque sensors, 1 or 2.
      robot, rod_site, surface_site: a robot MJCF and its end-effector sites
        (mjx only; `MJXPlant.from_robot`); None: the packaged robot.
      physics: a preset of `jaxident.physics.PHYSICS` (``--physics``), resolved
        against the plant's defaults: ``"default"`` or ``"wide"``.

    Returns:
      ``(plant, ranges)``.

    Raises:
      ValueError: for an unknown plant or physics preset.
    """
    preset = get_physics(physics)
    if name != "mjx" and (robot, rod_site, surface_site) != (None, None, None):
        raise ValueError("--robot, --rod-site and --surface-site need --plant mjx")
    if name == "analytic":
        from jaxident.plants.analytic import AnalyticPlant

        dt = 1.0 / (control_hz or 1000.0)
        plant: Plant = AnalyticPlant(dt=dt, n_sensors=sensors)
        return plant, preset.apply(TrialRanges(), plant)
    if name == "mjx":
        from jaxident.plants.mjx import MJXPlant

        kw = {} if control_hz is None else {"dt": 1.0 / control_hz}
        if (robot, rod_site, surface_site) == (None, None, None):
            plant = MJXPlant.create(n_sensors=sensors, **kw)
        else:
            plant = MJXPlant.from_robot(robot, rod_site, surface_site, n_sensors=sensors, **kw)
        return plant, preset.apply(plant.trial_ranges(), plant)
    raise ValueError(f"unknown plant {name!r}; choose one of {', '.join(PLANTS)}")
