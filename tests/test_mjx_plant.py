"""The MJX plant: closed chain at reset, agreement with MuJoCo C, wrench signs.

(A float64 batch of 1024 trials: tests/test_mjx_gradients.py, with the import's
scheduler flag.)
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxident import models
from jaxident.plants import scene
from jaxident.plants.mjx import MJXPlant, check_reachable
from jaxident.trials import TrialRanges, sample_trials

_IK_TOL = 1e-4  # IK residual, 2-norm of both arms' pose errors [m, rad]
_WELD_TOL = 1e-4  # rod grasp site to rod end-effector [m]
_POSE_TOL = 2e-4  # measured pose vs the trial's grasp [m, rad]
# MJX (float32) vs MuJoCo C (float64) over 1000 physics steps. The weld's
# reference acceleration in MuJoCo C contains a J̇·v term that MJX omits, so
# constraint forces, and with them the F/T readings, differ by up to ~1–2 %.
_QPOS_TOL = 5e-5  # [rad, m]
_QVEL_TOL = 2e-3  # [rad/s, m/s]
_SENSOR_ATOL = 0.02  # [N, N m]
_SENSOR_RTOL = 0.02  # relative to the C reading
_STATIC_FORCE_TOL = 0.05  # static force balance [N]
_PUSH_MIN_FORCE = 1.0  # force along the push after 2 mm into the constraint [N]
_JAC_TOL = 1e-5

_N_TRIALS = 4
_N_CONTROL = 500  # × 2 substeps = 1000 physics steps


def _ranges() -> TrialRanges:
    return MJXPlant.create(settle_steps=0).trial_ranges()


def _take(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


@pytest.fixture(scope="module")
def plant():
    # settle_steps=0 keeps the physics out of the reset jit (compile time);
    # tests that need a settled robot settle with `step`.
    return MJXPlant.create(n_sensors=2, settle_steps=0)


@pytest.fixture(scope="module")
def trials():
    return sample_trials(11, _N_TRIALS, _ranges().with_physics(sigma_f=0.0, sigma_tau=0.0))


@pytest.fixture(scope="module")
def states(plant, trials):
    return jax.jit(jax.vmap(plant.reset))(trials)


@pytest.fixture(scope="module")
def step(plant):
    return jax.jit(plant.step)


@pytest.fixture(scope="module")
def measure(plant):
    return jax.jit(plant.measure)


def _settle(step, state, n=300):
    zero = jnp.zeros(14, state.q_ref.dtype)
    for _ in range(n):
        state = step(state, zero)
    return state


@pytest.mark.slow  # the vmapped reset's cold compile (~130 s of the quick run)
def test_reset_closes_the_chain(plant, trials, states):
    assert np.all(np.asarray(states.ik_error) < _IK_TOL), states.ik_error
    weld = jax.vmap(plant.weld_error)(states)
    assert np.all(np.asarray(weld) < _WELD_TOL), weld
    meas = jax.vmap(plant.measure)(states)
    truth = jax.vmap(plant.truth)(states)
    assert np.abs(np.asarray(meas.p2 - trials.p_e2)).max() < _POSE_TOL
    assert np.abs(np.asarray(meas.R2 - trials.R_e2)).max() < _POSE_TOL
    assert np.abs(np.asarray(meas.R1 - trials.R_e1)).max() < _POSE_TOL
    p_c = trials.p_e2 + jnp.einsum("bij,bj->bi", trials.R_e2, trials.obj.r2_e2)
    assert np.abs(np.asarray(truth.p_c - p_c)).max() < _POSE_TOL
    p1 = p_c - jnp.einsum("bij,bj->bi", trials.R_e1, trials.obj.r1_e1)
    assert np.abs(np.asarray(meas.p1 - p1)).max() < _POSE_TOL
    t = jnp.einsum("bij,bj->bi", trials.R_e2, trials.obj.t_e2)
    k = jnp.einsum("bij,bj->bi", trials.R_e2, trials.obj.k_e2)
    assert np.abs(np.asarray(truth.t - t)).max() < _POSE_TOL
    assert np.abs(np.asarray(truth.k - k)).max() < _POSE_TOL
    assert meas.J.shape == (_N_TRIALS, 12, 14) and meas.f.shape == (_N_TRIALS, 2, 3)


@pytest.mark.slow  # the vmapped reset's cold compile (~130 s of the quick run)
def test_jacobian_matches_mujoco_c(plant, trials, states, measure):
    s, tr = _take(states, 0), _take(trials, 0)
    meas = measure(s)
    mc = models.trial_mj_model(plant.mj_model, tr)
    dc = mujoco.MjData(mc)
    dc.qpos[:] = np.asarray(s.data.qpos)
    mujoco.mj_forward(mc, dc)
    J = np.zeros((12, 14))
    for arm, (site, cols) in enumerate(
        ((scene.DEFAULT_ROD_SITE, slice(0, 7)), (scene.DEFAULT_SURFACE_SITE, slice(7, 14)))
    ):
        jp, jr = np.zeros((3, mc.nv)), np.zeros((3, mc.nv))
        mujoco.mj_jacSite(mc, dc, jp, jr, mc.site(site).id)
        J[6 * arm : 6 * arm + 3, cols] = jp[:, cols]
        J[6 * arm + 3 : 6 * arm + 6, cols] = jr[:, cols]
    assert np.abs(np.asarray(meas.J) - J).max() < _JAC_TOL
    assert np.allclose(np.asarray(meas.q), dc.qpos[:14], atol=1e-6)
    lo, hi = np.asarray(meas.q_lo), np.asarray(meas.q_hi)
    assert np.isinf(lo[[4, 6, 11, 13]]).all() and np.isfinite(lo[[0, 1, 2, 3, 5]]).all()
    assert np.all(lo < hi)


def _commands(plant, meas, n):
    """Open-loop joint velocities: a rigid motion of both hands plus a push."""
    rng = np.random.default_rng(0)
    v = np.concatenate([rng.normal(size=3) * 0.02, rng.normal(size=3) * 0.1])
    p1, p2 = np.asarray(meas.p1, np.float64), np.asarray(meas.p2, np.float64)

    def rigid(p):
        return np.concatenate([v[:3] + np.cross(v[3:], p - p2), v[3:]])

    push = np.zeros(12)
    push[6:9] = [0.0, 0.0, 0.01]
    qd = np.linalg.pinv(np.asarray(meas.J, np.float64)) @ (
        np.concatenate([rigid(p1), rigid(p2)]) + push
    )
    return np.array([np.sin(2 * np.pi * k * plant.dt / 0.5) * qd for k in range(n)])


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
def test_mjx_matches_mujoco_c(plant, trials, states, step, measure):
    """Same model, initial state and joint-velocity commands, 1000 physics steps."""
    s, tr = _take(states, 0), _take(trials, 0)
    cmds = _commands(plant, measure(s), _N_CONTROL)
    mc = models.trial_mj_model(plant.mj_model, tr)
    dc = mujoco.MjData(mc)
    d = s.data
    dc.qpos[:] = np.asarray(d.qpos)
    dc.qvel[:] = np.asarray(d.qvel)
    dc.qacc_warmstart[:] = np.asarray(d.qacc_warmstart)
    ids = plant._ids
    base_damping = mc.dof_damping.copy()
    q_ref = np.asarray(s.q_ref, np.float64)
    worst = dict(qpos=0.0, qvel=0.0, sensor=0.0)
    for k in range(_N_CONTROL):
        # The plant's step, written out for MuJoCo C.
        q_ref = q_ref + plant.dt * cmds[k]
        dc.ctrl[:] = np.concatenate([q_ref, plant.velocity_feedforward * cmds[k]])
        for _ in range(plant.substeps):
            x = dc.qvel[ids.dof_slide] / plant.friction_v_eps
            mc.dof_damping[:] = base_damping
            mc.dof_damping[ids.dof_slide] += (
                float(tr.physics.friction_t) / plant.friction_v_eps * (np.tanh(x) / x if x else 1.0)
            )
            mujoco.mj_step(mc, dc)
        s = step(s, jnp.asarray(cmds[k], jnp.float32))
        worst["qpos"] = max(worst["qpos"], np.abs(np.asarray(s.data.qpos) - dc.qpos).max())
        worst["qvel"] = max(worst["qvel"], np.abs(np.asarray(s.data.qvel) - dc.qvel).max())
        err = np.abs(np.asarray(s.data.sensordata) - dc.sensordata)
        worst["sensor"] = max(worst["sensor"], (err - _SENSOR_RTOL * np.abs(dc.sensordata)).max())
    assert worst["qpos"] < _QPOS_TOL, worst
    assert worst["qvel"] < _QVEL_TOL, worst
    assert worst["sensor"] < _SENSOR_ATOL, worst
    assert plant.weld_error(s) < _WELD_TOL


def _world_raw(plant, d):
    """Raw sensor forces (rows: surface, rod) rotated to the world frame."""
    ids = plant._ids
    rows = []
    for arm in (1, 0):
        fa, _ = ids.sens_adr[arm]
        R = np.asarray(d.site_xmat[ids.ft_site[arm]])
        rows.append(R @ np.asarray(d.sensordata[fa : fa + 3]))
    return np.stack(rows)


@pytest.mark.slow  # moved out of the quick suite (the MJX step's cold compile)
def test_static_load(plant, states, step, measure):
    """Holding still: the sensors carry hands and object; compensated, the moving links."""
    s = _settle(step, _take(states, 1))
    m = plant.mj_model
    g = 9.81
    mass = lambda *names: sum(m.body(n).mass[0] for n in names)
    raw = _world_raw(plant, s.data).sum(0)
    hanging = mass(
        "r_hand",
        "l_hand",
        scene.SURFACE_BODY,
        scene.SLIDER_BODY,
        scene.ROD_BODY,
    )
    assert np.abs(raw - [0.0, 0.0, hanging * g]).max() < _STATIC_FORCE_TOL, raw
    f = np.asarray(measure(s).f).sum(0)  # both wrenches the hands exert on the object
    moving = mass(scene.SLIDER_BODY, scene.ROD_BODY)
    assert np.abs(f - [0.0, 0.0, moving * g]).max() < _STATIC_FORCE_TOL, f


@pytest.mark.slow  # moved out of the quick suite (the MJX step's cold compile)
def test_push_into_constraint_gives_force_along_push(plant, states, step, measure):
    s = _settle(step, _take(states, 2), 100)
    before = measure(s)
    t = np.asarray(plant.truth(s).t, np.float64)
    u = np.cross(t, [0.0, 0.0, 1.0]) + np.cross(t, [1.0, 0.0, 0.0])
    u -= (u @ t) * t
    u /= np.linalg.norm(u)
    twist = np.zeros(12)
    twist[6:9] = 0.02 * u  # left (surface) hand only, along a constrained direction
    qd = np.linalg.pinv(np.asarray(before.J, np.float64)) @ twist
    for _ in range(100):  # 2 mm
        s = step(s, jnp.asarray(qd, jnp.float32))
    s = _settle(step, s, 20)
    df = np.asarray(measure(s).f - before.f)
    assert df[0] @ u > _PUSH_MIN_FORCE, df  # surface hand pushes the object along u
    assert df[1] @ u < -_PUSH_MIN_FORCE, df  # the rod hand holds against it


@pytest.mark.slow  # the vmapped reset's cold compile (~130 s of the quick run)
def test_noise_and_bias(plant, states):
    bias = jnp.asarray([[1.0, -2.0, 0.5, 0.1, 0.0, -0.1], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    s = _take(states, 0)
    loud = s.physics._replace(sigma_f=jnp.float32(0.5), sigma_tau=jnp.float32(0.05))
    s = s._replace(sensor_bias=bias, physics=loud)
    n = 400
    meas = jax.jit(jax.vmap(lambda k: plant.measure(s._replace(step=k))))(jnp.arange(n))
    clean = np.asarray(s.wrench)
    err_f = np.asarray(meas.f) - clean[None, :, :3]
    err_t = np.asarray(meas.tau) - clean[None, :, 3:]
    assert np.abs(err_f.mean(0) - np.asarray(bias[:, :3])).max() < 4 * 0.5 / np.sqrt(n)
    assert np.abs(err_t.mean(0) - np.asarray(bias[:, 3:])).max() < 4 * 0.05 / np.sqrt(n)
    assert abs(err_f.std(0).mean() - 0.5) < 0.05
    one = MJXPlant.create(plant.mj_model, n_sensors=1, settle_steps=0)
    assert one.measure(s).f.shape == (1, 3)


@pytest.mark.slow  # compiles the vmapped IK on its own (~40 s on 2 cores)
def test_check_reachable_names_bad_trials(plant, trials):
    far = trials._replace(p_e2=trials.p_e2.at[2].add(jnp.asarray([1.0, 0.0, 0.0])))
    with pytest.raises(ValueError, match=r"trial \(residual\) 2 \("):
        check_reachable(plant, far)


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="n_sensors"):
        MJXPlant.create(n_sensors=3)


@pytest.mark.slow
def test_sampled_trials_are_reachable():
    plant = MJXPlant.create()
    check_reachable(plant, sample_trials(0, 256, _ranges()), tol=1e-3)


@pytest.mark.slow
def test_default_reset_settles():
    plant = MJXPlant.create(n_sensors=2)
    quiet = _ranges().with_physics(sigma_f=0.0, sigma_tau=0.0)
    s = jax.jit(plant.reset)(_take(sample_trials(4, 1, quiet), 0))
    assert float(plant.weld_error(s)) < _WELD_TOL
    assert np.abs(np.asarray(s.data.qvel)).max() < 1e-2
    f = np.asarray(plant.measure(s).f).sum(0)
    moving = sum(plant.mj_model.body(n).mass[0] for n in (scene.SLIDER_BODY, scene.ROD_BODY))
    assert np.abs(f - [0.0, 0.0, moving * 9.81]).max() < 0.1
