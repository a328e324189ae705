"""Plants by name, with the trial ranges each is comfortable with."""

from __future__ import annotations

from jaxident.physics import get_physics
from jaxident.plants.base import Plant
from jaxident.trials import TrialRanges

PLANTS = ("analytic", "mjx")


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
