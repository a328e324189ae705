"""Scene assembly from a robot MJCF: what the builder adds, its index table, its errors."""

import pathlib
import re
import time

import jax
import mujoco
import numpy as np
import pytest

from jaxident.plants import grasp, scene
from jaxident.plants.mjx import MJXPlant
from jaxident.trials import sample_trials

ROBOT = pathlib.Path(__file__).parent / "robots" / "six_dof_pair.xml"
SITES = dict(rod_site="a_tcp", surface_site="b_tcp")
SENSORS = dict(rod_ft_site="a_flange", surface_ft_site="b_flange")

_IK_TOL = 1e-4  # reset IK residual [m, rad], as tests/test_mjx_plant.py
_WELD_TOL = 1e-4  # [m]
_BUILD_S = 30.0  # scene assembly + nominal search on 2 cores (issue target)
_GAIN_RTOL = 1e-9


@pytest.fixture(scope="module")
def second():
    t0 = time.perf_counter()
    sc = scene.build(ROBOT, **SITES, **SENSORS)
    return sc, time.perf_counter() - t0


def _robot_without_actuators(tmp_path) -> pathlib.Path:
    spec = mujoco.MjSpec.from_file(str(ROBOT))
    for a in list(spec.actuators):
        spec.delete(a)
    path = tmp_path / "bare.xml"
    path.write_text(spec.to_xml())
    return path


# ------------------------------------------------------------ what it builds


def test_second_robot_scene(second):
    sc, seconds = second
    m, ids = sc.model, sc.ids
    assert seconds < _BUILD_S, seconds
    assert ids.n_arm == (6, 6)
    assert [m.joint(j).name for j in ids.arm_jnt] == [
        f"{p}_{j}" for p in "ab" for j in ("pan", "lift", "elbow", "wrist1", "wrist2", "wrist3")
    ]
    # The robot's own servos, by name, on the right joints.
    assert [m.actuator(a).name for a in ids.pos_act[:2]] == ["a_pan_servo", "a_lift_servo"]
    assert [m.actuator(a).name for a in ids.vel_act[-1:]] == ["b_wrist3_damper"]
    assert all(m.actuator_trnid[a, 0] == j for a, j in zip(ids.pos_act, ids.arm_jnt, strict=True))
    # Object, weld, sensors, options.
    assert m.body_parentid[ids.surface_body] == m.site_bodyid[ids.ee_site[1]]
    assert m.jnt_type[ids.slide_jnt] == mujoco.mjtJoint.mjJNT_SLIDE
    assert m.jnt_type[ids.hinge_jnt] == mujoco.mjtJoint.mjJNT_HINGE
    assert m.eq_type[ids.weld] == mujoco.mjtEq.mjEQ_WELD
    assert {int(m.eq_obj1id[ids.weld]), int(m.eq_obj2id[ids.weld])} == {
        ids.rod_grasp_site,
        ids.ee_site[0],
    }
    assert m.nsensor == 4 and ids.sens_adr[0] is not None
    assert m.opt.iterations == 1 and m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # Payload of each sensor: the tool body (and the surface link on arm b).
    names = lambda bodies: sorted(m.body(b).name for b in bodies)
    assert names(ids.payload[0]) == ["a_tool"]
    assert names(ids.payload[1]) == ["b_tool", scene.SURFACE_BODY]
    # The table is rebuilt from names on any copy of the model.
    again = scene.scene_ids(m)
    assert np.array_equal(again.qpos_arm, ids.qpos_arm) and again.ee_site == ids.ee_site


def test_nominal_grasp_is_reached_with_margin(second):
    sc, _ = second
    r = mujoco.MjModel.from_xml_path(str(ROBOT))
    arms = grasp._Arms(r, ("a_tcp", "b_tcp"), (sc.info["rod_joints"], sc.info["surface_joints"]))
    q, res = grasp.solve_ik(arms, sc.ids.nominal, sc.ids.ik_seed)
    assert res < _IK_TOL
    assert np.abs(q - sc.ids.ik_seed).max() < 1e-3  # the seed is the nominal solution
    assert grasp._margin(arms, q) >= 0.05 and grasp._manipulability(arms, q) >= 0.05


def test_one_sensor_scene(tmp_path):
    sc = scene.build(ROBOT, **SITES, **SENSORS, n_sensors=1)
    assert sc.model.nsensor == 2 and sc.ids.sens_adr[0] is None
    with pytest.raises(ValueError, match="n_sensors=2 needs sensors at both wrists"):
        MJXPlant.create(sc.model, n_sensors=2)


def test_default_servos_are_added(tmp_path, second):
    path = _robot_without_actuators(tmp_path)
    sc = scene.build(path, **SITES, nominal=second[0].ids.nominal)
    m, ids = sc.model, sc.ids
    assert sc.info["added_servos"] == {"rod": True, "surface": True}
    assert m.nu == 24 and (ids.vel_act >= 0).all()
    r = mujoco.MjModel.from_xml_path(str(path))
    kp, kv = scene.default_servo_gains(r, sc.info["rod_joints"], np.zeros(6))
    # kp = M_ii ω², kv = 2 ζ M_ii ω (scene.default_servo_gains) on the MJCF's inertia.
    d = mujoco.MjData(r)
    mujoco.mj_forward(r, d)
    M = np.zeros((r.nv, r.nv))
    mujoco.mj_fullM(r, d, M)
    Mii = np.diag(M)[:6]
    assert np.allclose(kp, Mii * scene.SERVO_OMEGA**2, rtol=_GAIN_RTOL)
    assert np.allclose(kv, 2 * scene.SERVO_ZETA * Mii * scene.SERVO_OMEGA, rtol=_GAIN_RTOL)
    got = m.actuator_gainprm[ids.pos_act[:6], 0]
    assert np.all(got > 0) and np.allclose(-m.actuator_biasprm[ids.pos_act[:6], 1], got)


@pytest.mark.slow  # a second MJX compilation (~1 min): CI runs it with the slow set
def test_second_robot_plant_resets_closed(second):
    plant = MJXPlant.create(second[0].model, settle_steps=0)
    assert plant.n_joints == 12
    trials = sample_trials(3, 4, plant.trial_ranges().with_physics(sigma_f=0.0, sigma_tau=0.0))
    s = jax.jit(jax.vmap(plant.reset))(trials)
    assert np.all(np.asarray(s.ik_error) < _IK_TOL), s.ik_error
    assert np.all(np.asarray(jax.vmap(plant.weld_error)(s)) < _WELD_TOL)
    meas = jax.vmap(plant.measure)(s)
    assert meas.J.shape == (4, 12, 12) and meas.q.shape == (4, 12)
    assert np.abs(np.asarray(meas.p2 - trials.p_e2)).max() < 2e-4


# ------------------------------------------------------------------ errors


def test_missing_file():
    with pytest.raises(ValueError, match=r"nope\.xml' does not exist: pass the path"):
        scene.build("nope.xml", **SITES)


def test_unloadable_file_keeps_mujoco_message(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><geom type='sphere'/></worldbody></mujoco>")
    with pytest.raises(ValueError, match=r"cannot load robot MJCF .*bad\.xml.*(XML|Error)"):
        scene.build(bad, **SITES)


def test_missing_mesh_names_the_mesh_directory(tmp_path):
    xml = ROBOT.read_text().replace(
        '<compiler angle="radian" autolimits="true"/>',
        '<compiler angle="radian" autolimits="true" meshdir="meshes"/>'
        '<asset><mesh name="hand" file="hand.stl"/></asset>',
    )
    path = tmp_path / "robot.xml"
    path.write_text(xml)
    mesh_dir = re.escape(str((tmp_path / "meshes").resolve()))
    with pytest.raises(ValueError, match=rf"hand\.stl.*looked up in '{mesh_dir}'"):
        scene.build(path, **SITES)


def test_unknown_site_lists_the_sites():
    with pytest.raises(ValueError, match=r"site 'a_hand' not found.*'a_flange', 'a_tcp'"):
        scene.build(ROBOT, rod_site="a_hand", surface_site="b_tcp")


def test_both_sites_on_one_arm():
    with pytest.raises(ValueError, match=r"'a_tcp' and 'a_flange' are on the same arm"):
        scene.build(ROBOT, rod_site="a_tcp", surface_site="a_flange")


def test_arms_sharing_a_joint(tmp_path):
    # Hang both pedestals from one turning torso.
    path = tmp_path / "torso.xml"
    xml = ROBOT.read_text()
    xml = xml.replace(
        '<geom name="floor" type="plane" size="2 2 0.05"/>',
        '<geom name="floor" type="plane" size="2 2 0.05"/><body name="torso">'
        '<joint name="torso_yaw" axis="0 0 1"/><geom type="sphere" size="0.05"/>',
    ).replace("\n  </worldbody>", "\n    </body>\n  </worldbody>")
    path.write_text(xml)
    with pytest.raises(ValueError, match=r"the two arms share joint\(s\) \['torso_yaw'\]"):
        scene.build(path, **SITES)


def test_too_few_joints(tmp_path):
    with pytest.raises(ValueError, match=r"surface arm has 5 hinge joint\(s\).*at least 6"):
        scene.build(
            ROBOT, **SITES, surface_joints=["b_pan", "b_lift", "b_elbow", "b_wrist1", "b_wrist2"]
        )


@pytest.mark.parametrize(
    ("search", "failed"),
    [
        (dict(r1_e1=(3.0, 0.0, 0.0)), r"failed reach"),
        (dict(margin_min=0.6), r"\d+ joint limits \(best margin"),
        (dict(manip_min=50.0), r"\d+ manipulability \(best"),
    ],
)
def test_no_reachable_pose_names_the_constraint(search, failed):
    with pytest.raises(ValueError, match=r"no reachable nominal object pose.*" + failed):
        scene.build(ROBOT, **SITES, search=dict(n_candidates=8, **search))


@pytest.mark.slow  # compiles the vmapped IK on its own (~40 s on 2 cores)
def test_unreachable_trials_are_replaced_and_counted(second):
    from jaxident.trials import reachable_trials

    plant = MJXPlant.create(second[0].model, settle_steps=0)
    ranges = plant.trial_ranges()

    def sample(start, count):
        tr = sample_trials(5, count, ranges, start=start)
        far = (np.arange(start, start + count) == 1)[:, None] * np.asarray([1.5, 0.0, 0.0])
        return tr._replace(p_e2=tr.p_e2 + far.astype(np.float32))  # trial 1 out of reach

    trials, rejected = reachable_trials(plant, sample, 4)
    assert rejected == [1]
    expect = sample_trials(5, 8, ranges)
    for got, want in zip((0, 1, 2, 3), (0, 2, 3, 4), strict=True):
        assert np.array_equal(np.asarray(trials.p_e2[got]), np.asarray(expect.p_e2[want]))
    with pytest.raises(ValueError, match=r"only 0 of 4 wanted trials are reachable"):
        reachable_trials(
            plant,
            lambda s, c: sample_trials(5, c, ranges, start=s)._replace(
                p_e2=sample_trials(5, c, ranges, start=s).p_e2 + 2.0
            ),
            4,
            max_rounds=1,
        )
