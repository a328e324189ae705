"""What a rollout needs from a plant: the `Plant` protocol.

`jaxident.rollout.rollout` drives any object with these members. The state is
the plant's own pytree (`AnalyticState`, `mjx.PlantState`): the controller
never sees it, only the `Measurement` that `measure` makes of it, and only
the plants and `jaxident.metrics` read the ground truth (`truth`).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from jaxident.types import Measurement, TrialParams, Truth


@runtime_checkable
class Plant(Protocol):
    """A simulated robot holding the articulated object (docs/ALGORITHM.md §3, §4).

    Attributes:
      dt: control period [s]; one `step` advances the plant by ``dt``.
      n_joints: length of the joint-velocity command q̇ (12 for the analytic
        plant's two 6-DOF twists, 14 for two 7-DOF arms).
      n_sensors: wrist force/torque sensors measured: 1 (surface arm, as in
        the paper) or 2 (both arms); the rows of ``Measurement.f``.
    """

    dt: float
    n_joints: int
    n_sensors: int

    def reset(self, trial: TrialParams) -> Any:
        """The plant state at t = 0 of one trial (object, grasps, sensor bias)."""
        ...

    def step(self, state: Any, qdot: Any) -> Any:
        """The state one control period ``dt`` after commanding joint velocities ``qdot``."""
        ...

    def measure(self, state: Any) -> Measurement:
        """What the robot measures in ``state``: poses, twists, Jacobian, limits, wrenches
        (with the trial's sensor bias and noise), eqs. (12)–(13)'s inputs."""
        ...

    def truth(self, state: Any) -> Truth:
        """The true p_c, t and k in the world frame (for the metrics only)."""
        ...

    def check_trials(self, trials: TrialParams) -> None:
        """Refuse trials this plant cannot run (a no-op where every trial can).

        Raises:
          ValueError: naming the trials and the fix (e.g. unreachable grasps).
        """
        ...

    def reachable(self, trials: TrialParams) -> Any:
        """Per trial (a NumPy bool array): can this plant run it? All True where
        every valid trial can; on the MJX plant, whether the reset IK reaches the
        grasps. `jaxident.trials.reachable_trials` replaces the others."""
        ...
