"""The MJX plant on the MuJoCo C engine (float64), driven by the NumPy controller.

What a user without jaxident would write, and the independent reference the
tests compare the JAX MJX rollout with (`benchmarks.mujoco_c` times it). The
plant is `jaxident.plants.mjx.MJXPlant` written out for MuJoCo C: the same
per-trial model (`models.trial_mj_model`), the same initial joints (the JAX
plant's reset IK, solved once up front), the same settle steps, servo set
points q_ref += dt q̇ with ctrl = [q_ref; ff·q̇], the same object friction (each
trial's, ``trials.physics``: viscous as the per-trial ``dof_damping``, Coulomb
as velocity-dependent damping updated before every physics substep), the same
per-trial sensor noise levels, and the same
wrench processing (sensor frame to world, torque moved to p_e, payload gravity
removed). The controller is `jaxident.testing.numpy_ref.controller_step`.

Two plants, both following `jaxident.plants.base.Plant` on the host: their
state is the MuJoCo data they hold (``reset`` and ``step`` return it, and
``measure`` / ``truth`` read it), their measurements NumPy dicts.

- `BatchPlant`: all trials in one `mujoco.batch.Batch` (MuJoCo 4's
  thread-pool stepping of many simulations; each trial's fields are
  per-simulation values via ``Batch.expand``), the controller vectorised over
  the trials in NumPy, one Python loop over control steps. Per control step
  the batch is called five times: ``step()`` once per physics substep (the
  friction damping depends on the velocity before each substep, which rules
  out ``step(nstep=2)`` and ``Batch.rollout``), then, after the wrench is
  read from the sensor-time fields, ``forward(stage=mjSTAGE_POS)`` for the
  poses at the new state and ``jac`` for each end-effector site.
- `LoopPlant`: the trials one after another (as in the paper's experiments),
  each with its own ``MjModel``/``MjData``, ``mujoco.mj_step`` and the NumPy
  controller on that trial alone.
"""

from __future__ import annotations

import copy
import time

import jax
import mujoco
import numpy as np
from mujoco import batch as mj_batch

from jaxident import models
from jaxident.testing import numpy_ref as nr

__all__ = [
    "BatchPlant",
    "LoopPlant",
    "closed_loop",
    "gains_dict",
    "run_batch",
    "run_loop",
    "scenario_dict",
    "solve_ik",
    "trial_mj_models",
]

_REC_KEYS = nr.RECORD_KEYS


# ----------------------------------------------------------------------------
# Inputs as NumPy dicts
# ----------------------------------------------------------------------------


def gains_dict(gains) -> dict:
    """A `jaxident.types.Gains` as the float64 dict numpy_ref expects."""
    return {k: np.asarray(v, np.float64) for k, v in gains._asdict().items()}


def scenario_dict(sc) -> dict:
    """A `jaxident.scenarios.Scenario` as numpy_ref's scenario dict."""
    if sc.oracle_pc:
        raise ValueError("the MuJoCo-C baselines do not implement oracle_pc scenarios")
    return {
        "translate": sc.translate,
        "rotate": sc.rotate,
        "v_amp": sc.v_amp,
        "w_amp": sc.w_amp,
        "freq_hz": sc.freq_hz,
        "null_eps": sc.null_eps,
        "limit_width": sc.limit_width,
        "rotation_force_loop": sc.rotation_force_loop,
        "max_force": sc.max_force,
        "w_freq_ratio": sc.w_freq_ratio,
    }


def solve_ik(plant, trials):
    """The JAX plant's reset IK for a batch of trials: (q (n, 14), residual (n,)) in NumPy."""
    q, res = jax.jit(jax.vmap(plant.solve_ik))(trials)
    return np.asarray(q, np.float64), np.asarray(res, np.float64)


def trial_mj_models(m: mujoco.MjModel, trials) -> list[mujoco.MjModel]:
    """`models.trial_mj_model` for a batch of trials, its fields computed in one jitted vmap.

    Eager, `models.trial_mj_model` runs op by op in JAX (seconds per trial,
    benchmarks/README.md); this computes the same `models.trial_fields` (as MJX does inside the
    rollout, under jit and vmap) and writes them into copies of ``m``.
    """
    ids = models.model_ids(m)
    fields = jax.jit(jax.vmap(lambda tr: models.trial_fields(m, ids, tr)))(trials)
    fields = {k: np.asarray(v, np.float64) for k, v in fields._asdict().items()}
    out = []
    for i in range(int(np.shape(fields["body_pos"])[0])):
        mi = copy.deepcopy(m)
        for name, value in fields.items():
            getattr(mi, name)[:] = value[i]
        out.append(mi)
    return out


def _np_tree(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


# ----------------------------------------------------------------------------
# What both plants share: static indices, limits, friction, wrench processing
# ----------------------------------------------------------------------------


class _Common:
    """Constants of an `MJXPlant` and the trials' physics in NumPy (float64).

    Per trial (leading axis n): ``base_damping`` (n, nv), the trial models'
    ``dof_damping`` (viscous friction included); the Coulomb friction F of
    ``friction`` (n,); the noise levels ``sigma_f``, ``sigma_tau`` (n,).
    """

    n_joints = 14

    def __init__(self, plant, trials, noise_seed: int | None = None, q_ik=None):
        m = plant.mj_model
        self.jax_plant = plant
        self.base = m
        self.ids = plant._ids
        self.mids = self.ids  # the scene index table (scene.SceneIds)
        self.dt = float(plant.dt)
        self.substeps = int(plant.substeps)
        self.ff = float(plant.velocity_feedforward)
        self.n_sensors = int(plant.n_sensors)
        self.gravity = np.asarray(m.opt.gravity, np.float64).copy()
        self.body_mass = np.asarray(m.body_mass, np.float64).copy()
        jnt = [int(np.nonzero(m.jnt_qposadr == a)[0][0]) for a in self.ids.qpos_arm]
        lim = m.jnt_limited[jnt].astype(bool)
        self.q_lo = np.where(lim, m.jnt_range[jnt, 0], -np.inf)
        self.q_hi = np.where(lim, m.jnt_range[jnt, 1], np.inf)
        self.trials = _np_tree(trials)
        self.n = int(self.trials.p_e2.shape[0])
        # Setup, not timed: the JAX plant's reset IK, so both start from the same q.
        if q_ik is None:
            q_ik, _ = solve_ik(plant, trials)
        self.q_ik = np.asarray(q_ik, np.float64).reshape(self.n, 14)
        self.models = trial_mj_models(m, trials)
        self.base_damping = np.stack([np.asarray(mi.dof_damping, np.float64) for mi in self.models])
        ph = self.trials.physics
        f64 = lambda x: np.asarray(x, np.float64).reshape(self.n)
        self.friction = [
            (self.ids.dof_slide, f64(ph.friction_t), float(plant.friction_v_eps)),
            (self.ids.dof_hinge, f64(ph.friction_r), float(plant.friction_w_eps)),
        ]
        self.sigma_f, self.sigma_tau = f64(ph.sigma_f), f64(ph.sigma_tau)
        self.rng = None if noise_seed is None else np.random.default_rng(noise_seed)
        self.ee_body = tuple(int(m.site_bodyid[s]) for s in self.ids.ee_site)

    def check_trials(self, trials) -> None:
        """Refuse trials the JAX plant refuses (unreachable grasps)."""
        self.jax_plant.check_trials(trials)

    def reachable(self, trials):
        """The JAX plant's per-trial reachability (its reset IK)."""
        return self.jax_plant.reachable(trials)

    def damping(self, qvel: np.ndarray, trial=slice(None)) -> np.ndarray:
        """dof_damping with F tanh(v/ε) as the damping (F/ε) tanh(v/ε)/(v/ε) (MJXPlant).

        Args:
          qvel: (n, nv) for every trial, or (nv,) for trial ``trial`` alone.
          trial: the trial index when ``qvel`` is one trial's.
        """
        qvel = np.asarray(qvel)
        out = self.base_damping[trial].copy()
        for dof, F, eps in self.friction:
            x = qvel[..., dof] / eps
            small = np.abs(x) < 1e-3
            xs = np.where(small, 1.0, x)
            out[..., dof] += F[trial] / eps * np.where(small, 1.0 - x * x / 3.0, np.tanh(xs) / xs)
        return out

    def wrench(self, sensordata, site_xpos, site_xmat, xipos) -> np.ndarray:
        """Noise-free wrist wrenches (..., 2, 6), rows (surface, rod), world, about p_e.

        Reads the fields of the state the sensors were evaluated at (after
        mj_step: the state before its last integration), as MJXPlant._wrench.
        """
        ids = self.ids
        lead = sensordata.shape[:-1]
        rows = []
        for arm in (1, 0):  # surface first: row 0 of a Measurement
            fa, ta = ids.sens_adr[arm]
            ft, ee = ids.ft_site[arm], ids.ee_site[arm]
            R = site_xmat[..., ft, :].reshape(lead + (3, 3))
            f = nr._mv(R, sensordata[..., fa : fa + 3])
            tau_ft = nr._mv(R, sensordata[..., ta : ta + 3])
            p_ee = site_xpos[..., ee, :]
            tau = tau_ft + np.cross(site_xpos[..., ft, :] - p_ee, f)
            bodies = ids.payload[arm]
            f_pay = -self.body_mass[bodies][:, None] * self.gravity[None, :]
            tau_pay = np.cross(xipos[..., bodies, :] - p_ee[..., None, :], f_pay).sum(-2)
            rows.append(np.concatenate([f - f_pay.sum(0), tau - tau_pay], axis=-1))
        return np.stack(rows, axis=-2)

    def measurement(self, site_xpos, site_xmat, qpos, qvel, jac, wrench, bias, sigma) -> dict:
        """The Measurement dict of MJXPlant.measure (leading axes kept).

        ``sigma``: (σ_f, σ_τ), scalars for one trial or (n,) for every trial.
        """
        ids = self.ids
        lead = qpos.shape[:-1]
        e1, e2 = ids.ee_site
        J1, J2 = jac
        qd = qvel[..., ids.dof_arm]
        J = np.zeros(lead + (12, 14))
        J[..., :6, :7] = J1
        J[..., 6:, 7:] = J2
        S = self.n_sensors
        w = wrench[..., :S, :] + bias[..., :S, :]
        f, tau = w[..., :3].copy(), w[..., 3:].copy()
        sigma_f, sigma_tau = (np.asarray(s, np.float64)[..., None, None] for s in sigma)
        if self.rng is not None and (np.any(sigma_f > 0) or np.any(sigma_tau > 0)):
            noise = self.rng.standard_normal(w.shape)
            f += sigma_f * noise[..., :3]
            tau += sigma_tau * noise[..., 3:]
        return {
            "p1": site_xpos[..., e1, :].copy(),
            "R1": site_xmat[..., e1, :].reshape(lead + (3, 3)).copy(),
            "v1": nr._mv(J1, qd[..., :7]),
            "p2": site_xpos[..., e2, :].copy(),
            "R2": site_xmat[..., e2, :].reshape(lead + (3, 3)).copy(),
            "v2": nr._mv(J2, qd[..., 7:]),
            "J": J,
            "q": qpos[..., ids.qpos_arm].copy(),
            "q_lo": np.broadcast_to(self.q_lo, lead + (14,)),
            "q_hi": np.broadcast_to(self.q_hi, lead + (14,)),
            "f": f,
            "tau": tau,
        }


# ----------------------------------------------------------------------------
# Baseline (b): one MjModel / MjData, one trial at a time
# ----------------------------------------------------------------------------


class LoopPlant(_Common):
    """The MJX plant on MuJoCo C, one trial at a time (``reset(i)`` selects it)."""

    def reset(self, i: int) -> mujoco.MjData:
        """Trial i: IK joints, ``mj_forward``, then the settle steps with q_ref held."""
        self.i = i
        self.m = m = self.models[i]
        self.d = d = mujoco.MjData(m)
        ids = self.ids
        q = self.q_ik[i]
        d.qpos[ids.qpos_arm] = q
        d.ctrl[:] = np.concatenate([q, np.zeros(14)])
        m.dof_damping[:] = self.base_damping[i]
        mujoco.mj_forward(m, d)
        self._wrench = self._read_wrench()
        self._refresh()
        self.q_ref = q.copy()
        self.bias = np.asarray(self.trials.sensor_bias[i], np.float64)
        zeros = np.zeros(14)
        n = self.jax_plant.settle_steps
        for k in range(n):  # sensors and kinematics are read after the last one only
            self._advance(q, zeros, refresh=k == n - 1)
        d.time = 0.0
        return d

    def _read_wrench(self):
        d = self.d
        return self.wrench(d.sensordata, d.site_xpos, d.site_xmat, d.xipos)

    def _refresh(self):
        """Kinematics at the current qpos (MJXPlant._kinematics) and the site Jacobians."""
        m, d = self.m, self.d
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        jac = []
        for arm in (0, 1):
            jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            mujoco.mj_jacSite(m, d, jp, jr, self.ids.ee_site[arm])
            cols = self.ids.dof_arm[7 * arm : 7 * arm + 7]
            jac.append(np.concatenate([jp[:, cols], jr[:, cols]], axis=0))
        self._jac = tuple(jac)

    def _advance(self, q_ref, qdot, refresh=True):
        m, d = self.m, self.d
        d.ctrl[:] = np.concatenate([q_ref, self.ff * qdot])
        for _ in range(self.substeps):
            m.dof_damping[:] = self.damping(d.qvel, self.i)
            mujoco.mj_step(m, d)
        if refresh:
            self._wrench = self._read_wrench()
            self._refresh()

    def step(self, state, qdot) -> mujoco.MjData:
        """q_ref += dt q̇, then one control period of ``substeps`` mj_step calls."""
        self.q_ref = self.q_ref + self.dt * np.asarray(qdot, np.float64)
        self._advance(self.q_ref, qdot)
        return self.d

    def measure(self, state=None) -> dict:
        """The Measurement dict of the current trial (``state``: its MjData, as held)."""
        d = self.d
        sigma = (self.sigma_f[self.i], self.sigma_tau[self.i])
        return self.measurement(
            d.site_xpos, d.site_xmat, d.qpos, d.qvel, self._jac, self._wrench, self.bias, sigma
        )

    def truth(self, state=None):
        """(p_c, t, k) of the current trial, world frame."""
        d, mi = self.d, self.mids
        return (
            d.xanchor[mi.hinge_jnt].copy(),
            d.xaxis[mi.slide_jnt].copy(),
            d.xaxis[mi.hinge_jnt].copy(),
        )


# ----------------------------------------------------------------------------
# Baseline (a): every trial in one mujoco.batch.Batch
# ----------------------------------------------------------------------------


class BatchPlant(_Common):
    """The MJX plant for all trials at once on a `mujoco.batch.Batch` thread pool.

    The trials' model fields (`models.TrialFields`, the viscous friction's
    ``dof_damping`` among them) and the friction damping are per-simulation
    values (``Batch.expand``); the derived constants stay those of the nominal
    model, as in `models.trial_mj_model` and MJX.
    """

    def __init__(self, plant, trials, noise_seed=None, nthread: int = 0, q_ik=None):
        super().__init__(plant, trials, noise_seed, q_ik)
        b = self.b = mj_batch.Batch(self.base, self.n, nthread)
        for name in models.TrialFields._fields:
            rows = b.expand(name)
            rows[:] = np.stack([np.asarray(getattr(mi, name)) for mi in self.models])
        self.damp = b.expand("dof_damping")
        self.qpos, self.qvel, self.ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self.sensordata = b.bind("sensordata")
        self.site_xpos, self.site_xmat = b.bind("site_xpos"), b.bind("site_xmat")
        self.xipos = b.bind("xipos")
        self.xanchor, self.xaxis = b.bind("xanchor"), b.bind("xaxis")
        self.bias = np.asarray(self.trials.sensor_bias, np.float64)

    def reset(self, trials=None) -> mj_batch.Batch:
        """Every trial (``trials`` must be None: they were fixed at construction)."""
        if trials is not None:
            raise ValueError("BatchPlant.reset runs the trials it was built with; pass None")
        b, ids = self.b, self.ids
        b.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        self.qpos[:, ids.qpos_arm] = self.q_ik
        self.ctrl[:] = np.concatenate([self.q_ik, np.zeros_like(self.q_ik)], axis=-1)
        self.damp[:] = self.base_damping
        b.forward()
        self._wrench = self._read_wrench()
        self._refresh()
        self.q_ref = self.q_ik.copy()
        zeros = np.zeros_like(self.q_ik)
        n = self.jax_plant.settle_steps
        for k in range(n):  # sensors and kinematics are read after the last one only
            self._advance(self.q_ik, zeros, refresh=k == n - 1)
        b.bind("time")[:] = 0.0
        return b

    def _read_wrench(self):
        return self.wrench(self.sensordata, self.site_xpos, self.site_xmat, self.xipos)

    def _refresh(self):
        """Position stage at the new state (poses, axes), then the site Jacobians."""
        b, ids = self.b, self.ids
        b.forward(stage=mujoco.mjtStage.mjSTAGE_POS)
        jac = []
        for arm in (0, 1):
            jp, jr = b.jac(self.ee_body[arm], self.site_xpos[:, ids.ee_site[arm]])
            cols = ids.dof_arm[7 * arm : 7 * arm + 7]
            jac.append(np.concatenate([jp[..., cols], jr[..., cols]], axis=-2))
        self._jac = tuple(jac)

    def _advance(self, q_ref, qdot, refresh=True):
        self.ctrl[:] = np.concatenate([q_ref, self.ff * qdot], axis=-1)
        for _ in range(self.substeps):
            self.damp[:] = self.damping(self.qvel)
            self.b.step()
        if refresh:
            self._wrench = self._read_wrench()  # before _refresh overwrites the poses
            self._refresh()

    def step(self, state, qdot) -> mj_batch.Batch:
        """q_ref += dt q̇ for every trial, then one control period."""
        self.q_ref = self.q_ref + self.dt * np.asarray(qdot, np.float64)
        self._advance(self.q_ref, qdot)
        return self.b

    def measure(self, state=None) -> dict:
        """The Measurement dict of every trial (leading trial axis)."""
        return self.measurement(
            self.site_xpos,
            self.site_xmat,
            self.qpos,
            self.qvel,
            self._jac,
            self._wrench,
            self.bias,
            (self.sigma_f, self.sigma_tau),
        )

    def truth(self, state=None):
        """(p_c, t, k) of every trial, world frame."""
        mi = self.mids
        return (
            self.xanchor[:, mi.hinge_jnt].copy(),
            self.xaxis[:, mi.slide_jnt].copy(),
            self.xaxis[:, mi.hinge_jnt].copy(),
        )


# ----------------------------------------------------------------------------
# Closed loop (rollout.py order: measure → record → controller → plant step)
# ----------------------------------------------------------------------------


def closed_loop(plant, state, gains: dict, scenario: dict, t_hat0, k_hat0, n_steps: int, per: int):
    """Run an already reset plant (either kind; ``state``: what reset returned) and
    record every ``per`` steps.

    Returns:
      dict of arrays with a leading record axis (the keys of a `Trace` that
      numpy_ref.closed_loop records).
    """
    dt = plant.dt
    meas = plant.measure(state)
    ctrl = nr.controller_init(meas, t_hat0, k_hat0)
    rec = {k: [] for k in _REC_KEYS}
    for i in range(n_steps):
        if i > 0:
            meas = plant.measure(state)
        if i % per == 0:
            p_c, t, k = plant.truth(state)
            R2 = meas["R2"]
            t_hat, k_hat = nr._mv(R2, ctrl["t_hat_e2"]), nr._mv(R2, ctrl["k_hat_e2"])
            err = p_c - ctrl["p_hat"]
            rec["time"].append(np.asarray(ctrl["time"]).copy())
            rec["theta_t"].append(nr.angle(t, t_hat))
            rec["theta_k"].append(nr.angle(k, k_hat))
            rec["pc_error"].append(np.linalg.norm(err, axis=-1))
            rec["pc_error_perp"].append(np.linalg.norm(nr._mv(nr.proj(k), err), axis=-1))
            rec["t_hat"].append(t_hat)
            rec["k_hat"].append(k_hat)
            rec["p_hat"].append(ctrl["p_hat"].copy())
            rec["f"].append(meas["f"])
            rec["tau"].append(meas["tau"])
        ctrl, qdot = nr.controller_step(gains, ctrl, meas, scenario, dt)
        state = plant.step(state, qdot)
    return {k: np.stack(v, axis=0) for k, v in rec.items()}


def _layout(plant, horizon_s: float, record_hz: float):
    from jaxident.rollout import Horizon

    n_rec, per = Horizon(horizon_s, record_hz).layout(plant.dt)
    return n_rec * per, per


def run_batch(plant: BatchPlant, gains, scenario, horizon_s, record_hz=100.0):
    """Baseline (a): reset and run every trial in lockstep.

    Returns:
      (record dict with axes (samples, trials, …) moved to (trials, samples, …),
      settle seconds, loop seconds).
    """
    n_steps, per = _layout(plant, horizon_s, record_hz)
    tr = plant.trials
    t0 = time.perf_counter()
    state = plant.reset()
    t1 = time.perf_counter()
    rec = closed_loop(
        plant, state, gains, scenario, tr.init.t_hat_e2, tr.init.k_hat_e2, n_steps, per
    )
    t2 = time.perf_counter()
    return {k: np.moveaxis(v, 0, 1) for k, v in rec.items()}, t1 - t0, t2 - t1


def run_loop(plant: LoopPlant, gains, scenario, horizon_s, record_hz=100.0, trials=None):
    """Baseline (b): the trials one after another, each reset then run.

    Returns:
      (record dict (trials, samples, …), settle seconds, loop seconds), times
      summed over the trials.
    """
    n_steps, per = _layout(plant, horizon_s, record_hz)
    tr = plant.trials
    idx = range(plant.n) if trials is None else trials
    recs, t_settle, t_loop = [], 0.0, 0.0
    for i in idx:
        t0 = time.perf_counter()
        state = plant.reset(i)
        t1 = time.perf_counter()
        recs.append(
            closed_loop(
                plant,
                state,
                gains,
                scenario,
                tr.init.t_hat_e2[i],
                tr.init.k_hat_e2[i],
                n_steps,
                per,
            )
        )
        t2 = time.perf_counter()
        t_settle, t_loop = t_settle + t1 - t0, t_loop + t2 - t1
    return {k: np.stack([r[k] for r in recs]) for k in _REC_KEYS}, t_settle, t_loop
