"""Kinetostatic plant in pure JAX: the paper's assumptions, exactly.

The end-effectors execute the commanded twists exactly; each holds its link
rigidly. The passive joint lets the rod's contact point slide along t on the
surface link and the links turn about k; motion in the constrained
directions (8) meets stiff spring-dampers whose reaction wrench reaches the
wrist sensors through (9). See docs/ALGORITHM.md §3.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxident.geometry import reject, safe_norm, so3_exp, unit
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


@dataclasses.dataclass(frozen=True)
class AnalyticPlant:
    """Static configuration of the analytic plant.

    Attributes:
      dt: control period [s].
      n_sensors: 1 (surface arm, as in the paper) or 2 (both wrists).
      stiffness_t, damping_t: spring-damper normal to t [N/m, N s/m].
      stiffness_r, damping_r: spring-damper normal to k [N m/rad, N m s/rad].
      friction_t, viscous_t: Coulomb [N] and viscous [N s/m] friction along t.
      friction_r, viscous_r: Coulomb [N m] and viscous [N m s] friction about k.
      friction_v_eps, friction_w_eps: tanh smoothing speeds of the Coulomb terms.
      backlash, backlash_width: free play [rad] about the axes normal to k
        and the softness of its edge.
      line_offset: distance [m] along the rod at which the contact force
        really acts (0: a point contact, as (9) assumes).
      sigma_f, sigma_tau: white sensor noise [N, N m].
    """

    dt: float = 1e-3
    n_sensors: int = 1
    stiffness_t: float = 5000.0
    damping_t: float = 20.0
    stiffness_r: float = 200.0
    damping_r: float = 0.5
    friction_t: float = 3.0
    viscous_t: float = 0.0
    friction_r: float = 0.0
    viscous_r: float = 0.0
    friction_v_eps: float = 1e-3
    friction_w_eps: float = 1e-2
    backlash: float = 0.0
    backlash_width: float = 2e-3
    line_offset: float = 0.0
    sigma_f: float = 0.3
    sigma_tau: float = 0.02

    n_joints = 12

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
        obj = state.obj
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
            -self.stiffness_t * delta_t
            - self.damping_t * reject(t, xdot)
            - (self.friction_t * jnp.tanh(s_dot / self.friction_v_eps) + self.viscous_t * s_dot) * t
        )

        # Rotational constraint: E k must stay k; backlash is a soft dead zone.
        E = mm(mm(R2T, state.R1), state.R_rel0.T)
        delta_r = jnp.cross(k, mm(E, k))
        if self.backlash > 0:
            mag = safe_norm(delta_r)
            w = self.backlash_width
            # Shifted so that it is zero, and continuous, at δ = 0.
            edge = jax.nn.softplus((mag - self.backlash) / w) - jax.nn.softplus(-self.backlash / w)
            delta_r = unit(delta_r) * w * edge
        phi_dot = jnp.sum(k * w_rel)
        tau_c = (
            -self.stiffness_r * delta_r
            - self.damping_r * reject(k, w_rel)
            - (self.friction_r * jnp.tanh(phi_dot / self.friction_w_eps) + self.viscous_r * phi_dot)
            * k
        )

        f2 = mm(state.R2, f_e2)
        tau_c_w = mm(state.R2, tau_c)
        lever = self.line_offset * unit(state.p1 - x1)
        tau2 = jnp.cross(x1 - state.p2 + lever, f2) + tau_c_w
        tau1 = jnp.cross(x1 - state.p1 + lever, -f2) - tau_c_w
        return jnp.stack([f2, -f2]), jnp.stack([tau2, tau1])

    def measure(self, state: AnalyticState) -> Measurement:
        """What the robot measures: poses, twists, J = I₁₂ and noisy wrenches."""
        f, tau = self.wrench(state)
        S = self.n_sensors
        dtype = state.p1.dtype
        noise = jax.random.normal(jax.random.fold_in(state.key, state.step), (S, 6), dtype)
        f = f[:S] + state.sensor_bias[:S, :3] + self.sigma_f * noise[:, :3]
        tau = tau[:S] + state.sensor_bias[:S, 3:] + self.sigma_tau * noise[:, 3:]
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
