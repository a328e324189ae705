"""The nominal grasp a scene is built around (shared by `scene` and `grasp`)."""

from __future__ import annotations

from typing import NamedTuple


class Nominal(NamedTuple):
    """A nominal grasp of the nominal object (world frame, SI).

    ``p_e2``, ``R_e2``: the surface end-effector pose; ``R_e1``: the rod
    end-effector orientation; ``r1_e1``, ``r2_e2``: the virtual sticks of
    eq. (1) in each end-effector frame. The rod end-effector sits at
    ``p_c − R_e1 r1_e1`` with ``p_c = p_e2 + R_e2 r2_e2``.
    """

    p_e2: tuple
    R_e2: tuple
    R_e1: tuple
    r1_e1: tuple
    r2_e2: tuple
