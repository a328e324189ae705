"""Kinetostatic plant in pure JAX: the paper's assumptions, exactly.

The end-effectors execute the commanded twists exactly; each holds its link
rigidly. The passive joint lets the rod's contact point slide along t on the
surface link and the links turn about k; motion in the constrained
directions (8) meets stiff spring-dampers whose reaction wrench reaches the
wrist sensors through (9). See docs/ALGORITHM.md §3.

The physics (stiffness, damping, friction, sensor noise, line contact,
backlash) is per-trial data, ``trial.physics`` (`jaxident.physics`), carried
in the state; the dataclass holds only the structural configuration.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxident import physics
from jaxident.geometry import reject, safe_norm, so3_exp, unit
from jaxident.physics import PhysicsParams
from jaxident.smallmat import matmul as mm
from jaxident.types import Measurement, ObjectParams, TrialParams, Truth

Array = jax.Array


class AnalyticState(NamedTuple):
    """State of the analytic plant (ground truth inside)."""

    p1: Array  # shape=(3,)
    R1: Array  # shape=(3, 3)
    p2: Array  # shape=(3,)
    R2: Array  # shape=(3, 3)
    v: Array  # shape=(12,), last applied twists [v1; v2]
    R_rel0: Array  # shape=(3, 3), R2ᵀ R1 at t = 0
    step: Array  # shape=(), int32 control-step count (noise stream)
    obj: ObjectParams
    sensor_bias: Array  # shape=(2, 6)
    key: Array  # shape=(2,)
    physics: PhysicsParams  # this trial's stiffness, friction, noise, …


@dataclasses.dataclass(frozen=True)
class AnalyticPlant:
    """Static configuration of the analytic plant.

    The physics of each trial comes from ``trial.physics`` (`PhysicsParams`:
    the spring-dampers normal to t and k, Coulomb and viscous friction along t
    and about k, the backlash β about the axes normal to k, the line-contact
    offset ℓ — the distance along the rod at which the contact force really
    acts, 0 for a point contact as (9) assumes — and the white sensor noise);
    its defaults, `jaxident.physics.DEFAULTS`, are the constants this plant
    had before they became per-trial data.

    Attributes:
      dt: control period [s].
      n_sensors: 1 (surface arm, as in the paper) or 2 (both wrists).
      friction_v_eps, friction_w_eps: tanh smoothing speeds of the Coulomb terms.
      backlash_width: the softness of the backlash edge [rad].
    """

    dt: float = 1e-3
    n_sensors: int = 1
    friction_v_eps: float = 1e-3
    friction_w_eps: float = 1e-2
    backlash_width: float = 2e-3

    n_joints = 12
    physics_modelled = physics.FIELDS  # every field of PhysicsParams

    def physics_defaults(self) -> dict[str, float]:
        """The value of every `PhysicsParams` field in this plant's default trials."""
        return dict(physics.DEFAULTS)

    def __post_init__(self):
        if self.n_sensors not in (1, 2):
            raise ValueError(f"n_sensors must be 1 or 2, got {self.n_sensors}")
        if not self.dt > 0:
            raise ValueError(f"dt must be positive, got {self.dt}")
        for f in dataclasses.fields(self):
            if f.name not in ("dt", "n_sensors") and getattr(self, f.name) < 0:
                raise ValueError(f"{f.name} must be >= 0, got {getattr(self, f.name)}")
        if self.backlash_width <= 0:
            raise ValueError("backlash_width must be positive")

    def reset(self, trial: TrialParams) -> AnalyticState:
        """Place the grasps so that the joint is unstrained at t = 0."""
        obj = trial.obj
        p_c = trial.p_e2 + trial.R_e2 @ obj.r2_e2
        p1 = p_c - trial.R_e1 @ obj.r1_e1
        dtype = trial.p_e2.dtype
        return AnalyticState(
            p1=p1,
            R1=trial.R_e1,
            p2=trial.p_e2,
            R2=trial.R_e2,
            v=jnp.zeros(12, dtype),
            R_rel0=trial.R_e2.T @ trial.R_e1,
            step=jnp.zeros((), jnp.int32),
            obj=obj,
            sensor_bias=trial.sensor_bias,
            key=trial.key,
            physics=trial.physics,
        )

    def step(self, state: AnalyticState, qdot: Array) -> AnalyticState:
        """Execute the commanded twists [v1; v2] = q̇ exactly for dt."""
        dt = self.dt
        return state._replace(
            p1=state.p1 + dt * qdot[0:3],
            R1=mm(so3_exp(dt * qdot[3:6]), state.R1),
            p2=state.p2 + dt * qdot[6:9],
            R2=mm(so3_exp(dt * qdot[9:12]), state.R2),
            v=qdot,
            step=state.step + 1,
        )

    def truth(self, state: AnalyticState) -> Truth:
        """World-frame joint location and DOF."""
        return Truth(
            p_c=state.p1 + mm(state.R1, state.obj.r1_e1),
            t=mm(state.R2, state.obj.t_e2),
            k=mm(state.R2, state.obj.k_e2),
        )

    def check_trials(self, trials: TrialParams) -> None:
        """Every valid trial can run on the analytic plant: nothing to refuse."""

    def reachable(self, trials: TrialParams) -> np.ndarray:
        """Every valid trial can run on the analytic plant: all True."""
        return np.ones(jax.tree_util.tree_leaves(trials)[0].shape[0], bool)

    def wrench(self, state: AnalyticState) -> tuple[Array, Array]:
        """Noise-free wrist wrenches (rows: surface, rod), world frame."""
        obj, ph = state.obj, state.physics
        v1, v2 = state.v[:6], state.v[6:]
        x1 = state.p1 + mm(state.R1, obj.r1_e1)
        R2T = state.R2.T
        x = mm(R2T, x1 - state.p2)
        xdot = mm(
            R2T,
            v1[:3] + jnp.cross(v1[3:], x1 - state.p1) - v2[:3] - jnp.cross(v2[3:], x1 - state.p2),
        )
        w_rel = mm(R2T, v1[3:] - v2[3:])
        t, k = obj.t_e2, obj.k_e2

        # Translational constraint and friction along t.
        delta_t = reject(t, x - obj.r2_e2)
        s_dot = jnp.sum(t * xdot)
        f_e2 = (
            -ph.stiffness_t * delta_t
            - ph.damping_t * reject(t, xdot)
            - (ph.friction_t * jnp.tanh(s_dot / self.friction_v_eps) + ph.viscous_t * s_dot) * t
        )

        # Rotational constraint: E k must stay k; backlash is a soft dead zone.
        E = mm(mm(R2T, state.R1), state.R_rel0.T)
        delta_r = jnp.cross(k, mm(E, k))
        mag, w, beta = safe_norm(delta_r), self.backlash_width, ph.backlash
        # Shifted so that it is zero, and continuous, at δ = 0; β = 0: no backlash
        # (a select on the data, not a branch, so β may differ between trials).
        edge = jax.nn.softplus((mag - beta) / w) - jax.nn.softplus(-beta / w)
        delta_r = jnp.where(beta > 0, unit(delta_r) * w * edge, delta_r)
        phi_dot = jnp.sum(k * w_rel)
        tau_c = (
            -ph.stiffness_r * delta_r
            - ph.damping_r * reject(k, w_rel)
            - (ph.friction_r * jnp.tanh(phi_dot / self.friction_w_eps) + ph.viscous_r * phi_dot) * k
        )

        f2 = mm(state.R2, f_e2)
        tau_c_w = mm(state.R2, tau_c)
        # Line contact: f acts ℓ along the rod from the joint; the hinge is free
        # about k, so only the couple's part normal to k is transmitted (§3).
        couple = reject(mm(state.R2, k), jnp.cross(ph.line_offset * unit(state.p1 - x1), f2))
        tau2 = jnp.cross(x1 - state.p2, f2) + tau_c_w + couple
        tau1 = jnp.cross(x1 - state.p1, -f2) - tau_c_w - couple
        return jnp.stack([f2, -f2]), jnp.stack([tau2, tau1])

    def measure(self, state: AnalyticState) -> Measurement:
        """What the robot measures: poses, twists, J = I₁₂ and noisy wrenches."""
        f, tau = self.wrench(state)
        S = self.n_sensors
        dtype = state.p1.dtype
        noise = jax.random.normal(jax.random.fold_in(state.key, state.step), (S, 6), dtype)
        ph = state.physics
        f = f[:S] + state.sensor_bias[:S, :3] + ph.sigma_f * noise[:, :3]
        tau = tau[:S] + state.sensor_bias[:S, 3:] + ph.sigma_tau * noise[:, 3:]
        inf = jnp.full(12, jnp.inf, dtype)
        return Measurement(
            p1=state.p1,
            R1=state.R1,
            v1=state.v[:6],
            p2=state.p2,
            R2=state.R2,
            v2=state.v[6:],
            J=jnp.eye(12, dtype=dtype),
            q=jnp.zeros(12, dtype),
            q_lo=-inf,
            q_hi=inf,
            f=f,
            tau=tau,
        )


__all__ = ["AnalyticPlant", "AnalyticState"]
