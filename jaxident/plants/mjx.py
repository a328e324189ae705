"""MJX plant: two simulated servoed arms holding the articulated object.

Same interface as `jaxident.plants.analytic.AnalyticPlant` (``reset``,
``measure``, ``step``, ``truth``, ``dt``, ``n_joints``, ``n_sensors``), but
the robot is any dual-arm MJCF assembled by `jaxident.plants.scene.build`
(default: the packaged PR2-like robot; `MJXPlant.from_robot` for yours), with
n1 + n2 arm joints (6 or more per arm): joint servos track the commanded
joint velocities, the object's slide and hinge are real joints, and the
wrist wrenches come from MuJoCo's force/torque sensors. Every method is pure
and jit-free; the caller jits and vmaps.

Servos: each arm joint has a position actuator on the set point q_ref (the
robot's own, with its gains, or one the scene builder adds), which the plant
integrates from the commanded joint velocity (as the PR2's own controllers
do), and a velocity actuator (if the robot has one) whose control is
``velocity_feedforward`` × the commanded velocity. The default 0 makes the
latter the servo's derivative term on the *measured* velocity only
(derivative on measurement). Feeding the command forward through it (1.0)
turns a commanded joint velocity into an instantaneous wrench against the
rigid object, and the paper's torque PI gain (α_τ = 0.5, eq. (17)) then
closes a sampled loop whose gain α_τ·D (D: the servos' damping seen at the
wrist) exceeds 1 in some grasps: 4 of the paper's 40 rotational trials
diverge (docs/ALGORITHM.md §4, which also states how the servo gains bound
the force loop).

Timing: one control period ``dt`` runs ``substeps`` MJX physics steps of
``dt / substeps`` with the servo set points held (zero-order hold). The
solver runs one Newton iteration (``opt.iterations = 1``): with contacts
disabled the only constraints are the weld that closes the chain (and the
joint limits, inactive away from them), whose soft-constraint problem is
quadratic, so one Newton step solves it; it also keeps MJX free of the
``while_loop`` that reverse mode cannot differentiate.

Wrist wrench (the ``f``, ``tau`` of a `Measurement`): MuJoCo's force and
torque sensors at the wrist site ``*_ft`` report the wrench that the wrist
(the hand's parent) exerts on the hand and everything the hand carries, in
the site frame, torque about the site. The plant rotates it to the world
frame, moves the torque to the end-effector point p_e (eq. (9) and (12) use
torques about p_e), and removes the static gravity load of the payload
rigidly fixed to the sensor — the hand, and for the surface arm the surface
link — computed from the current pose, as a robot's payload compensation
does. What is left is the wrench the end-effector exerts *on* the
articulated part of the object (pushing into a constraint gives a force
along the push). The weight of the moving links (slider, rod) is not
removed: it is carried through the joint, as on the real object. The
payload's inertial forces are not removed either (small at the paper's
speeds).

Per-trial physics (``trial.physics``, `jaxident.physics`): the Coulomb and
viscous friction of the object's slide (along t) and hinge (about k), and the
sensor noise σ_f, σ_τ. The viscous friction is the joints' ``dof_damping``, a
per-trial model field like the geometry (`models.TrialFields`); the Coulomb
friction F tanh(v/ε) is added to it as a velocity-dependent damping before
every physics step. The other fields (the analytic plant's constraint
stiffness and damping, line offset, backlash) have no counterpart here — the
object's joints are exact, and the weld is the rod's grasp, not the joint —
so `check_trials` refuses trials that set them (docs/ALGORITHM.md §3.1).
"""

from __future__ import annotations

import copy
import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxident import models, physics
from jaxident.physics import PhysicsParams, PhysicsRanges
from jaxident.plants import scene
from jaxident.trials import TrialRanges
from jaxident.types import Measurement, TrialParams, Truth

REACH_TOL = 1e-3  # largest IK residual of a reachable trial (pose errors' 2-norm, m and rad)
_BATCH_IK: dict = {}  # plant → jit(vmap(solve_ik)), one compilation per plant

Array = jax.Array


class PlantState(NamedTuple):
    """State of the MJX plant for one trial (ground truth inside)."""

    data: mjx.Data  # MJX state; kinematics refreshed to the current qpos
    fields: models.TrialFields  # this trial's model fields
    q_ref: Array  # shape=(n,), servo set points
    wrench: Array  # shape=(2, 6), noise-free [f; τ] of (surface, rod), world, about p_e
    step: Array  # shape=(), int32 control-step count (noise stream)
    sensor_bias: Array  # shape=(2, 6)
    key: Array  # shape=(2,)
    ik_error: Array  # shape=(), IK residual at reset [m and rad, 2-norm of both arms]
    physics: PhysicsParams  # this trial's friction and sensor noise (and unused fields)


def _rot_error(R_target: Array, R: Array) -> Array:
    """Rotation vector (small-angle form 2·vec(q)) taking R to R_target, world frame."""
    q = models.mat_to_quat(R_target @ R.T)
    return 2.0 * q[1:]


# The fields of `PhysicsParams` this plant models, and its defaults for those
# that are not the scene's (the viscous friction is the scene's dof_damping,
# scene.SLIDE_DAMPING and HINGE_DAMPING unless `MJXPlant.create` sets it).
MODELLED = ("friction_t", "viscous_t", "friction_r", "viscous_r", "sigma_f", "sigma_tau")
DEFAULT_PHYSICS = {"friction_t": 1.0, "friction_r": 0.0, "sigma_f": 0.3, "sigma_tau": 0.02}


def _tanhc(x: Array) -> Array:
    """tanh(x)/x, finite and smooth at 0."""
    small = jnp.abs(x) < 1e-3
    xs = jnp.where(small, 1.0, x)
    return jnp.where(small, 1.0 - x * x / 3.0, jnp.tanh(xs) / xs)


@dataclasses.dataclass(frozen=True, eq=False)
class MJXPlant:
    """Static configuration of the MJX plant.

    Build it with `MJXPlant.create` (a compiled scene, default the packaged
    robot) or `MJXPlant.from_robot` (a robot MJCF), which also fix the
    physics timestep. The scene's index table is ``plant.ids``
    (`scene.SceneIds`).

    Attributes:
      mx: the shared `mjx.Model` (nominal object; each trial overrides its
        `models.TrialFields`).
      mj_model: the MuJoCo C scene it was made from (timestep already set).
      dt: control period [s].
      substeps: physics steps per control period.
      n_sensors: 1 (surface arm, as in the paper) or 2 (both wrists).
      velocity_feedforward: fraction of the commanded joint velocity sent to
        the velocity actuators (0: pure damping on the measured velocity;
        see the module docstring for why 1 is unstable with the paper's α_τ);
        > 0 needs a velocity actuator on every arm joint.
      friction_v_eps, friction_w_eps: the smoothing speeds ε [m/s, rad/s] of
        the Coulomb friction F tanh(v/ε) of the object's joints (F per trial:
        ``trial.physics.friction_t``, ``friction_r``; as in the analytic plant).
      settle_steps: control steps simulated in `reset` with the set points
        held, so the servos take up the weight of hands and object before
        t = 0 (the transient is not part of the trial).
      ik_iters: damped-least-squares iterations of the reset IK.
      ik_damping: λ of the IK's damped least squares.
    """

    mx: mjx.Model
    mj_model: mujoco.MjModel
    dt: float = 1e-3
    substeps: int = 2
    n_sensors: int = 1
    velocity_feedforward: float = 0.0
    friction_v_eps: float = 1e-3
    friction_w_eps: float = 1e-2
    settle_steps: int = 200
    ik_iters: int = 40
    ik_damping: float = 1e-4

    physics_modelled = MODELLED

    def physics_defaults(self) -> dict[str, float]:
        """The value of every `PhysicsParams` field in this plant's default trials.

        Friction and noise are this plant's (`DEFAULT_PHYSICS`; the viscous
        friction is the scene's joint damping); the fields it does not model
        keep `jaxident.physics.DEFAULTS`, which `check_trials` requires.
        """
        m, ids = self.mj_model, self._ids
        return {
            **physics.DEFAULTS,
            **DEFAULT_PHYSICS,
            "viscous_t": float(m.dof_damping[ids.dof_slide]),
            "viscous_r": float(m.dof_damping[ids.dof_hinge]),
        }

    @property
    def ids(self) -> scene.SceneIds:
        """The scene's one index table."""
        return self._ids

    @property
    def n_joints(self) -> int:
        """n1 + n2, the length of q = [q1; q2] (eq. (11))."""
        return int(sum(self._ids.n_arm))

    @property
    def nominal(self) -> scene.Nominal:
        """The scene's nominal grasp (found by the builder or given to it)."""
        return self._ids.nominal

    def trial_ranges(self, **overrides) -> TrialRanges:
        """`TrialRanges` around this scene's nominal grasp (reachable by both arms), with
        this plant's default physics (`physics_defaults`); ``overrides`` replace fields."""
        n = self.nominal
        nominal = dict(
            p_e2=tuple(map(float, n.p_e2)),
            R_e2=tuple(tuple(map(float, row)) for row in n.R_e2),
            R_e1=tuple(tuple(map(float, row)) for row in n.R_e1),
            r1_e1=tuple(map(float, n.r1_e1)),
            r2_e2=tuple(map(float, n.r2_e2)),
            physics=PhysicsRanges.fixed(**self.physics_defaults()),
        )
        return TrialRanges(**{**nominal, **overrides})

    @classmethod
    def from_robot(
        cls,
        robot=None,
        rod_site: str | None = None,
        surface_site: str | None = None,
        *,
        scene_options: dict | None = None,
        **create_options,
    ) -> MJXPlant:
        """Assemble the scene of a robot MJCF and make its plant.

        The CLI's ``--robot PATH --rod-site NAME --surface-site NAME`` map to
        ``robot``, ``rod_site``, ``surface_site``; ``--sensors`` to
        ``n_sensors`` (a `create` option). ``robot=None`` is the packaged
        robot with its own sites (``r_ee``, ``l_ee``, sensors at ``r_ft``,
        ``l_ft``).

        Args:
          robot: path of the robot MJCF.
          rod_site, surface_site: end-effector sites of the rod arm (index 1)
            and the surface arm (index 2).
          scene_options: further `scene.build` options (``rod_ft_site``,
            ``surface_ft_site``, ``rod_joints``, ``surface_joints``,
            ``nominal``, ``search``).
          **create_options: `create` options (dt, substeps, n_sensors, …).
        """
        sc = scene.build(robot, rod_site, surface_site, **(scene_options or {}))
        return cls.create(sc.model, **create_options)

    @classmethod
    def create(
        cls,
        m: mujoco.MjModel | None = None,
        *,
        dt: float = 1e-3,
        substeps: int = 2,
        slide_damping: float | None = None,
        hinge_damping: float | None = None,
        **config,
    ) -> MJXPlant:
        """Make a plant from a compiled scene (default: the packaged robot's).

        Args:
          m: a scene assembled by `scene.build`; copied, never modified.
          dt: control period [s].
          substeps: physics steps per control period (timestep = dt/substeps).
          slide_damping, hinge_damping: the default viscous friction of the
            object's joints [N s/m, N m s/rad] (`physics_defaults`; each trial
            sets its own); ``None`` keeps the scene's values (1.0, 0.05).
          **config: the other dataclass fields (n_sensors, settle_steps, …).
        """
        m = scene.build().model if m is None else m
        ids = scene.scene_ids(m)
        if not dt > 0 or substeps < 1 or int(substeps) != substeps:
            raise ValueError(f"need dt > 0 and a whole substeps >= 1, got {dt}, {substeps}")
        m = copy.deepcopy(m)
        m.opt.timestep = dt / substeps
        m.opt.iterations = 1
        if slide_damping is not None:
            m.dof_damping[ids.dof_slide] = slide_damping
        if hinge_damping is not None:
            m.dof_damping[ids.dof_hinge] = hinge_damping
        return cls(mx=mjx.put_model(m), mj_model=m, dt=dt, substeps=int(substeps), **config)

    def __post_init__(self):
        if self.n_sensors not in (1, 2):
            raise ValueError(f"n_sensors must be 1 or 2, got {self.n_sensors}")
        if abs(self.mj_model.opt.timestep * self.substeps - self.dt) > 1e-9 * self.dt:
            raise ValueError(
                f"dt = {self.dt} must equal substeps × timestep = "
                f"{self.substeps} × {self.mj_model.opt.timestep}; build with MJXPlant.create"
            )
        for name in ("velocity_feedforward", "friction_v_eps", "friction_w_eps"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        ids = scene.scene_ids(self.mj_model)
        object.__setattr__(self, "_ids", ids)
        if self.n_sensors == 2 and ids.sens_adr[0] is None:
            raise ValueError(
                "n_sensors=2 needs sensors at both wrists: build the scene with n_sensors=2"
            )
        if self.velocity_feedforward > 0 and (ids.vel_act < 0).any():
            raise ValueError(
                "velocity_feedforward > 0 needs a velocity actuator on every arm joint; "
                "add them to the robot or leave velocity_feedforward at 0"
            )

    # ---------------------------------------------------------------- internals

    @property
    def home_q(self) -> np.ndarray:
        """IK seed and null-space target: the home posture, or the nominal grasp's
        IK solution when home does not hold the nominal object (`grasp.seed_for`)."""
        return np.asarray(self._ids.ik_seed)

    def _arm(self, arm: int) -> slice:
        n1, n2 = self._ids.n_arm
        return slice(0, n1) if arm == 0 else slice(n1, n1 + n2)

    def _limits(self, dtype) -> tuple[Array, Array]:
        m, ids = self.mj_model, self._ids
        jnt = ids.arm_jnt
        lim = m.jnt_limited[jnt].astype(bool)
        lo = np.where(lim, m.jnt_range[jnt, 0], -np.inf)
        hi = np.where(lim, m.jnt_range[jnt, 1], np.inf)
        return jnp.asarray(lo, dtype), jnp.asarray(hi, dtype)

    def model(self, state_or_fields) -> mjx.Model:
        """The `mjx.Model` of one trial (from a `PlantState` or `TrialFields`)."""
        fields = getattr(state_or_fields, "fields", state_or_fields)
        return models.apply_trial_fields(self.mx, fields)

    def _qpos(self, d: mjx.Data, q_arm: Array) -> Array:
        return d.qpos.at[self._ids.qpos_arm].set(q_arm)

    def _kinematics(self, m: mjx.Model, d: mjx.Data) -> mjx.Data:
        """Poses, joint axes and com-frame dofs for the current qpos (for jac)."""
        return mjx.com_pos(m, mjx.kinematics(m, d))

    def _site_jac(self, m: mjx.Model, d: mjx.Data, arm: int) -> Array:
        """6×n_arm Jacobian [linear; angular] of end-effector ``arm`` (0 rod, 1 surface)."""
        site = self._ids.ee_site[arm]
        jacp, jacr = mjx.jac(m, d, d.site_xpos[site], m.site_bodyid[site])
        cols = self._ids.dof_arm[self._arm(arm)]
        return jnp.concatenate([jacp[cols].T, jacr[cols].T], axis=0)

    def _wrench(self, m: mjx.Model, d: mjx.Data) -> Array:
        """Noise-free wrist wrenches (rows: surface, rod), world frame, about p_e.

        Uses the poses stored with the sensor data (the state the sensors
        were evaluated at), so frame, reference point and payload match.
        """
        ids = self._ids
        g = m.opt.gravity
        rows = []
        for arm in (1, 0):  # surface first: row 0 of a Measurement
            if ids.sens_adr[arm] is None:  # no rod sensor in the scene
                rows.append(jnp.zeros(6, d.sensordata.dtype))
                continue
            fa, ta = ids.sens_adr[arm]
            ft, ee = ids.ft_site[arm], ids.ee_site[arm]
            R = d.site_xmat[ft]
            f = R @ d.sensordata[fa : fa + 3]
            tau_ft = R @ d.sensordata[ta : ta + 3]
            p_ee = d.site_xpos[ee]
            tau = tau_ft + jnp.cross(d.site_xpos[ft] - p_ee, f)
            bodies = ids.payload[arm]
            mass = m.body_mass[bodies]
            f_pay = -mass[:, None] * g[None, :]  # what holds the payload still
            tau_pay = jnp.cross(d.xipos[bodies] - p_ee, f_pay).sum(0)
            rows.append(jnp.concatenate([f - f_pay.sum(0), tau - tau_pay]))
        return jnp.stack(rows)

    def _friction_damping(self, m: mjx.Model, d: mjx.Data, ph: PhysicsParams) -> mjx.Model:
        """Model whose damping carries the smooth Coulomb friction of the object.

        F tanh(v/ε) is written as a velocity-dependent damping c(v) v with
        c(v) = (F/ε) tanh(v/ε)/(v/ε) evaluated at the current velocity, so the
        implicitfast integrator treats it implicitly (stable for any ε). F is
        the trial's (``ph.friction_t``, ``friction_r``); F = 0 adds exactly 0.
        """
        ids = self._ids
        damp = m.dof_damping
        for dof, F, eps in (
            (ids.dof_slide, ph.friction_t, self.friction_v_eps),
            (ids.dof_hinge, ph.friction_r, self.friction_w_eps),
        ):
            c = F.astype(damp.dtype) * (1.0 / eps)  # 1/ε in double, as F/ε was
            damp = damp.at[dof].add(c * _tanhc(d.qvel[dof] / eps))
        return m.replace(dof_damping=damp)

    def _physics(self, m: mjx.Model, d: mjx.Data, ph: PhysicsParams) -> mjx.Data:
        """``substeps`` MJX steps with the current ctrl."""

        def sub(d, _):
            return mjx.step(self._friction_damping(m, d, ph), d), None

        d, _ = jax.lax.scan(sub, d, None, length=self.substeps)
        return d

    def _ctrl(self, d, q_ref, u):
        """Servo controls: set points on the position actuators, ``u`` on the velocity ones."""
        ids = self._ids
        ctrl = d.ctrl.at[ids.pos_act].set(q_ref.astype(d.ctrl.dtype))
        has = ids.vel_act >= 0
        if has.any():
            ctrl = ctrl.at[ids.vel_act[has]].set(u[has].astype(d.ctrl.dtype))
        return ctrl

    def _advance(self, m, d, q_ref, qdot, ph):
        ctrl = self._ctrl(d, q_ref, self.velocity_feedforward * qdot)
        d = self._physics(m, d.replace(ctrl=ctrl), ph)
        wrench = self._wrench(m, d)
        return self._kinematics(m, d), wrench

    # --------------------------------------------------------------- reset / IK

    def solve_ik(self, trial: TrialParams) -> tuple[Array, Array]:
        """Arm joints that close the chain at t = 0, and the residual.

        Targets: surface end-effector at (p_e2, R_e2); rod end-effector at
        orientation R_e1 and position p_c − R_e1 r1_e1 with p_c = p_e2 +
        R_e2 r2_e2 (eq. (1)). Damped least squares from the ``home`` posture,
        with a null-space pull towards it for arms of more than 6 joints,
        clipped to the joint limits.

        Returns:
          q: shape (n,), ``[q1; q2]``.
          residual: shape (), 2-norm of the 12 pose errors [m, rad].
        """
        fields = models.trial_fields(self.mx, self._ids, trial)
        m = models.apply_trial_fields(self.mx, fields)
        dtype = m.body_pos.dtype
        f = lambda x: jnp.asarray(x, dtype)
        p2, R2, R1 = f(trial.p_e2), f(trial.R_e2), f(trial.R_e1)
        p_c = p2 + R2 @ f(trial.obj.r2_e2)
        p1 = p_c - R1 @ f(trial.obj.r1_e1)
        targets = ((p1, R1), (p2, R2))
        lo, hi = self._limits(dtype)
        q_home = f(self.home_q)
        d0 = mjx.make_data(m)

        def errors(d):
            e = []
            for arm, (pt, Rt) in enumerate(targets):
                site = self._ids.ee_site[arm]
                e.append(
                    jnp.concatenate([pt - d.site_xpos[site], _rot_error(Rt, d.site_xmat[site])])
                )
            return e

        def body(_, q):
            d = self._kinematics(m, d0.replace(qpos=self._qpos(d0, q)))
            dq = []
            for arm, e in enumerate(errors(d)):
                J = self._site_jac(m, d, arm)
                JJt = J @ J.T + self.ik_damping * jnp.eye(6, dtype=dtype)
                Jp = J.T @ jnp.linalg.solve(JJt, jnp.eye(6, dtype=dtype))
                sl = self._arm(arm)
                n_arm = sl.stop - sl.start
                if n_arm > 6:  # redundant: pull towards home in the null space
                    null = jnp.eye(n_arm, dtype=dtype) - Jp @ J
                    dq.append(Jp @ e + null @ (0.2 * (q_home[sl] - q[sl])))
                else:  # no null space (the damped I − J⁺J would bias the solution)
                    dq.append(Jp @ e)
            return jnp.clip(q + jnp.concatenate(dq), lo, hi).astype(q.dtype)

        q = jax.lax.fori_loop(0, self.ik_iters, body, q_home)
        d = self._kinematics(m, d0.replace(qpos=self._qpos(d0, q)))
        residual = jnp.linalg.norm(jnp.concatenate(errors(d)))
        return q, residual

    def reset(self, trial: TrialParams) -> PlantState:
        """Grasp the trial's object: IK, closed chain, servos settled.

        The arms are placed by `solve_ik` with the object's joints at zero,
        so the weld starts satisfied; then ``settle_steps`` control periods
        with the set points held let the servos take up the static load.
        ``ik_error`` records the IK residual (see `check_reachable`).
        """
        fields = models.trial_fields(self.mx, self._ids, trial)
        m = models.apply_trial_fields(self.mx, fields)
        q, residual = self.solve_ik(trial)
        d = mjx.make_data(m)
        d = d.replace(qpos=self._qpos(d, q))
        zeros = jnp.zeros(self.n_joints, q.dtype)
        d = d.replace(ctrl=jnp.zeros_like(d.ctrl))
        d = mjx.forward(m, d.replace(ctrl=self._ctrl(d, q, zeros)))
        d = self._kinematics(m, d)
        wrench = self._wrench(m, d)
        ph = jax.tree_util.tree_map(lambda x: jnp.asarray(x, q.dtype), trial.physics)

        def settle(carry, _):
            d, _ = carry
            return self._advance(m, d, q, zeros, ph), None

        if self.settle_steps > 0:
            (d, wrench), _ = jax.lax.scan(settle, (d, wrench), None, length=self.settle_steps)
        return PlantState(
            data=d.replace(time=jnp.zeros_like(d.time)),
            fields=fields,
            q_ref=q,
            wrench=wrench,
            step=jnp.zeros((), jnp.int32),
            sensor_bias=jnp.asarray(trial.sensor_bias, q.dtype),
            key=trial.key,
            ik_error=residual,
            physics=ph,
        )

    # ------------------------------------------------------------ the interface

    def step(self, state: PlantState, qdot: Array) -> PlantState:
        """Integrate the set points q_ref += dt q̇ and simulate one control period."""
        m = self.model(state)
        q_ref = state.q_ref + self.dt * qdot
        d, wrench = self._advance(m, state.data, q_ref, qdot, state.physics)
        return state._replace(data=d, q_ref=q_ref, wrench=wrench, step=state.step + 1)

    def measure(self, state: PlantState) -> Measurement:
        """Poses, twists [linear; angular], J = diag{J1, J2} (eq. (11)), q, wrench."""
        m = self.model(state)
        d = state.data
        ids = self._ids
        dtype = d.qpos.dtype
        J1, J2 = self._site_jac(m, d, 0), self._site_jac(m, d, 1)
        qd = d.qvel[ids.dof_arm]
        n1, n2 = ids.n_arm
        J = jnp.block([[J1, jnp.zeros((6, n2), dtype)], [jnp.zeros((6, n1), dtype), J2]])
        lo, hi = self._limits(dtype)
        S = self.n_sensors
        noise = jax.random.normal(jax.random.fold_in(state.key, state.step), (S, 6), dtype)
        w = state.wrench[:S] + state.sensor_bias[:S]
        f = w[:, :3] + state.physics.sigma_f * noise[:, :3]
        tau = w[:, 3:] + state.physics.sigma_tau * noise[:, 3:]
        e1, e2 = ids.ee_site
        return Measurement(
            p1=d.site_xpos[e1],
            R1=d.site_xmat[e1],
            v1=J1 @ qd[:n1],
            p2=d.site_xpos[e2],
            R2=d.site_xmat[e2],
            v2=J2 @ qd[n1:],
            J=J,
            q=d.qpos[ids.qpos_arm],
            q_lo=lo,
            q_hi=hi,
            f=f,
            tau=tau,
        )

    def truth(self, state: PlantState) -> Truth:
        """Joint point p_c (hinge anchor, rod side) and the world axes t, k."""
        d, ids = state.data, self._ids
        return Truth(
            p_c=d.xanchor[ids.hinge_jnt], t=d.xaxis[ids.slide_jnt], k=d.xaxis[ids.hinge_jnt]
        )

    def check_trials(self, trials: TrialParams) -> None:
        """Refuse trials with physics this plant does not model (`check_physics`) or
        grasps the arms cannot reach (`check_reachable`)."""
        check_physics(self, trials)
        check_reachable(self, trials)

    def reachable(self, trials: TrialParams, tol: float = REACH_TOL) -> np.ndarray:
        """Per trial: does the reset IK close the chain (residual ≤ ``tol``, m and rad).

        Raises:
          ValueError: for physics this plant does not model (`check_physics`),
            which no redraw of the grasp can fix.
        """
        check_physics(self, trials)
        if self not in _BATCH_IK:
            _BATCH_IK[self] = jax.jit(jax.vmap(self.solve_ik))
        return np.asarray(_BATCH_IK[self](trials)[1]) <= tol

    def weld_error(self, state: PlantState) -> Array:
        """Distance [m] between the rod's grasp site and the rod end-effector."""
        d = state.data
        return jnp.linalg.norm(
            d.site_xpos[self._ids.rod_grasp_site] - d.site_xpos[self._ids.ee_site[0]]
        )


def check_physics(plant: MJXPlant, trials: TrialParams) -> None:
    """Raise if trials set physics the MJX plant does not model.

    The analytic plant's constraint stiffness and damping, line offset and
    backlash have no counterpart here (the object's joints are exact); a
    trial whose value differs from `jaxident.physics.DEFAULTS` would ask for
    an effect this plant cannot produce.

    Raises:
      ValueError: naming the field, the trials and the fix.
    """
    for name in physics.FIELDS:
        if name in plant.physics_modelled:
            continue
        v = np.asarray(getattr(trials.physics, name))
        bad = v != np.asarray(physics.DEFAULTS[name], v.dtype)
        if np.any(bad):
            idx = np.flatnonzero(bad)
            raise ValueError(
                f"the MJX plant does not model physics.{name} (its object joints are exact): "
                f"trials {idx[:10].tolist()} set it to {v.ravel()[idx[0]]:g}; leave its range at "
                f"the default {physics.DEFAULTS[name]:g} (plant.trial_ranges() and --physics do) "
                f"or use the analytic plant"
            )


def check_reachable(plant: MJXPlant, trials: TrialParams, tol: float = REACH_TOL) -> None:
    """Raise if the reset IK cannot close the chain for some trials.

    Args:
      plant: the MJX plant.
      trials: a batch of trials (leading axis).
      tol: largest accepted IK residual (2-norm of the pose errors, m and rad).

    Raises:
      ValueError: naming the indices of the unreachable trials and their residuals.
    """
    _, res = jax.vmap(plant.solve_ik)(trials)
    res = np.asarray(res)
    bad = np.nonzero(~(res <= tol))[0]
    if bad.size:
        shown = ", ".join(f"{i} ({res[i]:.2g})" for i in bad[:20])
        raise ValueError(
            f"{bad.size} of {res.size} trials are not reachable by both arms (IK residual "
            f"> {tol}): trial (residual) {shown}{' …' if bad.size > 20 else ''}"
        )


__all__ = ["MJXPlant", "PlantState", "check_physics", "check_reachable"]
