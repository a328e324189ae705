"""Adaptive estimation of the DOF t and k with force/torque PI loops, Sec. IV-C.

Everything here is in the surface end-effector frame {h_e2}, where the DOF
are constant.
"""

from __future__ import annotations

import jax

from jaxident.geometry import reject, unit

Array = jax.Array


def pi_feedback(error: Array, integral: Array, kp: Array, ki: Array) -> Array:
    """PI term  kp e + ki ∫ P̄ e dτ  of eqs. (15) and (17)."""
    return kp * error + ki * integral


def reference(axis_hat: Array, speed: Array, feedback: Array) -> Array:
    """Reference  â s − P̄(â) feedback, eqs. (14) and (17)."""
    return axis_hat * speed - reject(axis_hat, feedback)


def adapt(axis_hat: Array, speed: Array, feedback: Array, gain: Array, dt) -> Array:
    """One Euler step of â̇ = −γ s P̄(â) feedback, eqs. (16) and (18), renormalised."""
    return unit(axis_hat - dt * gain * speed * reject(axis_hat, feedback))


def integrate(integral: Array, axis_hat: Array, error: Array, dt) -> Array:
    """∫ P̄(â) e dτ advanced by one step, eqs. (15) and (17)."""
    return integral + dt * reject(axis_hat, error)
