"""Scene assembly: any dual-arm robot MJCF + the 2-DOF articulated object.

`build` loads a robot with `mujoco.MjSpec` (no XML templating), attaches the
articulated object of the paper between two end-effector sites, adds the
force/torque sensors, the solver options MJX reverse mode needs and, where
the robot has none, joint servos, and compiles. The result carries one
index table, `SceneIds`, built from element names; `scene_ids` rebuilds it
from any compiled scene (the builder records its choices in the model's
custom text element ``jaxident_scene``), so a copy of the model (a trial's
model, a pickled model) needs nothing else.

What the builder adds (docs/ALGORITHM.md §4; the paper's Notation for the
indices: 1 = rod, 2 = surface):

- body ``surface`` rigidly fixed at the surface end-effector site (its frame
  is {h_e2}); body ``slider`` at the joint point r2_e2 (eq. (1)) with the
  slide joint ``object_slide`` along t_e2; body ``rod`` at the same point
  with the hinge ``object_hinge`` about k_e2 (eq. (8)); site ``rod_grasp`` on
  the rod, closed onto the rod end-effector site by the site weld
  ``rod_grasp_weld``. The geometry is the nominal object; each trial
  rewrites it (`jaxident.models.trial_fields`).
- force and torque sensors at the sensor sites (default: the end-effector
  sites; the packaged robot uses its wrist flange sites ``r_ft``, ``l_ft``),
  surface arm first (a `Measurement`'s row 0).
- position servos (and velocity actuators, their derivative term on the
  measured velocity) on the arm joints, if the robot has no position
  actuators there (`default_servo_gains`).
- options: contacts off (``<flag contact="disable"/>``: the object touches
  nothing and the arms do not collide with it or each other), solver Newton
  with ``opt.iterations = 1`` and ``ls_iterations = 4``, integrator
  ``implicitfast``. With contacts off the only constraints are the weld and
  joint limits (inactive away from them); their soft-constraint problem is
  quadratic, so one Newton step solves it, and a fixed iteration count keeps
  MJX free of the data-dependent ``while_loop`` that reverse-mode
  differentiation cannot go through. ``implicitfast`` treats the servos'
  and the object's velocity-dependent damping implicitly (the smooth
  Coulomb friction of the plant is written as a damping).

Arm joints: the hinge joints on the kinematic path from the world to each
end-effector site, world side first (override with ``rod_joints`` /
``surface_joints``). Each arm needs at least 6; the arms may hang from a
shared (jointless) torso or separate bases, but must not share a joint.
"""

from __future__ import annotations

import json
import math
import pathlib
from typing import NamedTuple

import mujoco
import numpy as np

from jaxident.plants.nominal import Nominal

# The packaged robot and its sites.
ROBOT_FILE = "pr2_like.xml"
DEFAULT_ROD_SITE = "r_ee"
DEFAULT_SURFACE_SITE = "l_ee"
DEFAULT_FT_SITES = {"rod_ft_site": "r_ft", "surface_ft_site": "l_ft"}

# Elements the builder adds.
SURFACE_BODY, SLIDER_BODY, ROD_BODY = "surface", "slider", "rod"
SLIDE_JOINT, HINGE_JOINT = "object_slide", "object_hinge"
ROD_GRASP_SITE, JOINT_POINT_SITE = "rod_grasp", "joint_point"
WELD = "rod_grasp_weld"
SURFACE_STEM_GEOM, SURFACE_PLATE_GEOM, ROD_GEOM = "surface_stem", "surface_plate", "rod_geom"
SURFACE_FORCE, SURFACE_TORQUE = "surface_ft_force", "surface_ft_torque"
ROD_FORCE, ROD_TORQUE = "rod_ft_force", "rod_ft_torque"
SCENE_TEXT = "jaxident_scene"
HOME_KEY = "home"

# Object defaults (the nominal object of the packaged scene).
SLIDE_DAMPING = 1.0  # [N s/m]
HINGE_DAMPING = 0.05  # [N m s/rad]
SURFACE_MASS, SLIDER_MASS, ROD_MASS = 0.2, 0.05, 0.1  # [kg]

# Default servos (`default_servo_gains`): natural frequency and damping ratio
# of each joint's servo on the joint's own inertia at the home posture.
SERVO_OMEGA = 2 * math.pi * 6.0  # [rad/s]
SERVO_ZETA = 0.6

_WEAK_JOINTS = 6  # fewest arm joints per arm (a 6-D grasp pose)


def _rz(a: float) -> tuple:
    return ((math.cos(a), -math.sin(a), 0.0), (math.sin(a), math.cos(a), 0.0), (0.0, 0.0, 1.0))


# The packaged robot's nominal grasp (kept from the hand-placed PR2-like
# scene so `reproduce --plant mjx` keeps its trials): the surface gripper
# points forward and 0.4 rad to the right, the rod gripper points left (+y),
# at the joint 0.2 m ahead of it along its own x axis.
PACKAGED_NOMINAL = Nominal(
    p_e2=(0.65, 0.2, 0.9),
    R_e2=_rz(-0.4),
    R_e1=((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    r1_e1=(0.2, 0.0, 0.0),
    r2_e2=(0.0, -0.15, 0.0),
)


class SceneIds(NamedTuple):
    """The one index table of a scene (NumPy / Python ints), see `scene_ids`.

    Arm order is that of q = [q1; q2] (eq. (11)): rod arm, then surface arm;
    pairs are (rod, surface).
    """

    n_arm: tuple  # (n1, n2) joints per arm
    arm_jnt: np.ndarray  # (n,) joint ids of q
    qpos_arm: np.ndarray  # (n,) qpos addresses of q
    dof_arm: np.ndarray  # (n,) dof addresses of q
    pos_act: np.ndarray  # (n,) position servo per arm joint
    vel_act: np.ndarray  # (n,) velocity actuator per arm joint, -1 if none
    surface_body: int
    slider_body: int
    rod_body: int
    slide_jnt: int
    hinge_jnt: int
    qpos_slide: int
    qpos_hinge: int
    dof_slide: int
    dof_hinge: int
    rod_grasp_site: int
    joint_point_site: int
    stem_geom: int
    plate_geom: int
    rod_geom: int
    weld: int
    ee_site: tuple  # (rod, surface)
    ft_site: tuple  # (rod, surface); -1 without a sensor
    sens_adr: tuple  # ((f, τ) rod or None, (f, τ) surface)
    payload: tuple  # (rod bodies, surface bodies) rigidly fixed to each sensor
    home_key: int  # -1 if the model has no "home" keyframe
    ik_seed: np.ndarray  # (n,) IK start and null-space target (see `build`)
    nominal: Nominal


class Scene(NamedTuple):
    """What `build` returns."""

    model: mujoco.MjModel
    ids: SceneIds
    info: dict  # the record stored in the model (sites, joints, servos, nominal)


def robot_path(name: str = ROBOT_FILE) -> pathlib.Path:
    """Path of a model file of ``models/`` (default: the packaged robot, ``pr2_like.xml``).

    There is one copy of each file, in ``models/`` at the repository root.
    The wheel ships that directory as the data package ``jaxident.mjcf``
    (``package-dir`` in pyproject.toml), so an installed package finds it
    there; a checkout (which has no ``jaxident/mjcf``) finds it at the root.
    """
    pkg = pathlib.Path(__file__).resolve().parents[1]
    for path in (pkg / "mjcf" / name, pkg.parent / "models" / name):
        if path.is_file():
            return path
    raise FileNotFoundError(
        f"{name} found neither in the repository's models/ nor in the installed jaxident.mjcf"
    )


# ------------------------------------------------------------------ loading


def _load_spec(path) -> mujoco.MjSpec:
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(
            f"robot MJCF {str(path)!r} does not exist: pass the path of a MuJoCo XML file"
        )
    try:
        spec = mujoco.MjSpec.from_file(str(path))
        spec.compile()
    except ValueError as e:
        msg = str(e)
        hint = ""
        if "mesh" in msg.lower() or "resource not found" in msg.lower() or ".stl" in msg.lower():
            try:
                meshdir = mujoco.MjSpec.from_file(str(path)).meshdir
            except ValueError:
                meshdir = ""
            where = (path.parent / meshdir).resolve()
            hint = (
                f"; meshes are looked up in {str(where)!r} (compiler meshdir={meshdir!r}, "
                f"relative to the MJCF's directory): put the mesh files there or fix meshdir"
            )
        raise ValueError(f"cannot load robot MJCF {str(path)!r}: {msg}{hint}") from None
    return spec


def _name(m, obj, i) -> str:
    return mujoco.mj_id2name(m, obj, i) or ""


def _site_id(r: mujoco.MjModel, name: str, role: str) -> int:
    sid = mujoco.mj_name2id(r, mujoco.mjtObj.mjOBJ_SITE, name)
    if sid < 0:
        have = [_name(r, mujoco.mjtObj.mjOBJ_SITE, i) for i in range(r.nsite)]
        raise ValueError(
            f"{role} site {name!r} not found in the robot; its sites are {have}: "
            f"pass one of them (or add a <site> to the end-effector body)"
        )
    return sid


def arm_joints(r: mujoco.MjModel, site: str) -> list[str]:
    """Hinge joints from the world to ``site``, world side first.

    Raises:
      ValueError: a free, ball or slide joint on the path (the plant commands
        hinge joints of a fixed-base robot only).
    """
    b = int(r.site_bodyid[_site_id(r, site, "end-effector")])
    names = []
    while b != 0:
        for j in range(r.body_jntadr[b], r.body_jntadr[b] + r.body_jntnum[b]):
            typ = mujoco.mjtJoint(r.jnt_type[j])
            if typ != mujoco.mjtJoint.mjJNT_HINGE:
                raise ValueError(
                    f"joint {_name(r, mujoco.mjtObj.mjOBJ_JOINT, j)!r} ({typ.name}) lies between "
                    f"the world and site {site!r}: the plant drives hinge joints of a fixed-base "
                    f"robot only; weld that joint (remove it) or mount the arm on a fixed body"
                )
        names[:0] = [
            _name(r, mujoco.mjtObj.mjOBJ_JOINT, j)
            for j in range(r.body_jntadr[b], r.body_jntadr[b] + r.body_jntnum[b])
        ]
        b = int(r.body_parentid[b])
    return names


def _rigid_group(r: mujoco.MjModel, body: int) -> list[int]:
    """``body`` and its descendants reached without crossing a joint."""
    out = [body]
    for c in range(r.nbody):
        if c != body and r.body_parentid[c] in out and r.body_jntnum[c] == 0:
            out.append(c)
    return out


def _servos(r: mujoco.MjModel, joints: list[str]):
    """Position and velocity actuators of the robot on ``joints`` (ids or -1)."""
    pos, vel = [-1] * len(joints), [-1] * len(joints)
    jid = [r.joint(n).id for n in joints]
    for a in range(r.nu):
        if r.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            continue
        j = int(r.actuator_trnid[a, 0])
        if j not in jid:
            continue
        i = jid.index(j)
        affine = r.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
        if affine and r.actuator_biasprm[a, 1] < 0 and pos[i] < 0:
            pos[i] = a
        elif (
            affine and r.actuator_biasprm[a, 1] == 0 and r.actuator_biasprm[a, 2] < 0 and vel[i] < 0
        ):
            vel[i] = a
    return pos, vel


def default_servo_gains(
    r: mujoco.MjModel, joints: list[str], q: np.ndarray, omega=SERVO_OMEGA, zeta=SERVO_ZETA
):
    """Default servo gains: each joint a 2nd-order system on its own inertia.

    ``kp = M_ii ω²`` and ``kv = 2 ζ M_ii ω`` with M_ii the joint-space inertia
    (armature included) at the posture ``q`` of the robot alone, ω =
    `SERVO_OMEGA` (6 Hz), ζ = `SERVO_ZETA`. These bound the force loop as
    docs/ALGORITHM.md §4 describes (stiffer servos, a stiffer grasp).

    Returns:
      (kp, kv), arrays over ``joints``.
    """
    d = mujoco.MjData(r)
    qa = [int(r.jnt_qposadr[r.joint(n).id]) for n in joints]
    d.qpos[qa] = q
    mujoco.mj_forward(r, d)
    M = np.zeros((r.nv, r.nv))
    mujoco.mj_fullM(r, d, M)
    dof = [int(r.jnt_dofadr[r.joint(n).id]) for n in joints]
    Mii = np.diag(M)[dof]
    return Mii * omega**2, 2 * zeta * Mii * omega


# ------------------------------------------------------------------ build


def build(
    robot: str | pathlib.Path | None = None,
    rod_site: str | None = None,
    surface_site: str | None = None,
    *,
    rod_ft_site: str | None = None,
    surface_ft_site: str | None = None,
    rod_joints: list[str] | None = None,
    surface_joints: list[str] | None = None,
    n_sensors: int = 2,
    nominal: Nominal | None = None,
    search: dict | None = None,
) -> Scene:
    """Assemble and compile the scene of ``robot`` holding the articulated object.

    Args:
      robot: the robot MJCF (default: the packaged PR2-like robot, with its
        sites and wrist sensor sites as defaults).
      rod_site, surface_site: end-effector sites of the rod arm (index 1)
        and the surface arm (index 2).
      rod_ft_site, surface_ft_site: sites of the force/torque sensors
        (default: the end-effector sites). A sensor measures what its body's
        subtree exchanges with the parent: it must sit on the end-effector's
        body or a rigidly attached ancestor.
      rod_joints, surface_joints: arm joints, overriding the hinge joints on
        the path from the world to each site.
      n_sensors: 2 (both wrists) or 1 (surface arm only, as in the paper).
      nominal: the nominal grasp; ``None`` searches one
        (`jaxident.plants.grasp.find_nominal`, options ``search``).
      search: keyword options of `find_nominal`.

    Returns:
      `Scene` (the compiled model, its `SceneIds`, the stored record).

    Raises:
      ValueError: naming the fix (file, site, joints, reachability).
    """
    packaged = robot is None
    path = robot_path() if packaged else pathlib.Path(robot)
    if packaged:
        rod_site = rod_site or DEFAULT_ROD_SITE
        surface_site = surface_site or DEFAULT_SURFACE_SITE
        rod_ft_site = rod_ft_site or DEFAULT_FT_SITES["rod_ft_site"]
        surface_ft_site = surface_ft_site or DEFAULT_FT_SITES["surface_ft_site"]
    if packaged and nominal is None:
        nominal = PACKAGED_NOMINAL
    if not rod_site or not surface_site:
        raise ValueError("name the end-effector sites: rod_site=... and surface_site=...")
    if n_sensors not in (1, 2):
        raise ValueError(f"n_sensors must be 1 or 2, got {n_sensors}")
    spec = _load_spec(path)
    r = spec.compile()

    sites = {"rod": rod_site, "surface": surface_site}
    for role, s in sites.items():
        _site_id(r, s, f"{role} end-effector")
    if rod_site == surface_site:
        raise ValueError(
            f"rod_site and surface_site are both {rod_site!r}: name one end-effector site per arm"
        )
    joints = {
        "rod": list(rod_joints) if rod_joints is not None else arm_joints(r, rod_site),
        "surface": list(surface_joints)
        if surface_joints is not None
        else arm_joints(r, surface_site),
    }
    all_j = [_name(r, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(r.njnt)]
    for role, js in joints.items():
        bad = [n for n in js if n not in all_j]
        if bad:
            raise ValueError(f"{role} joints {bad} not in the robot; its joints are {all_j}")
        if len(js) < _WEAK_JOINTS:
            raise ValueError(
                f"the {role} arm has {len(js)} hinge joint(s) between the world and site "
                f"{sites[role]!r} ({js}); it needs at least {_WEAK_JOINTS} to place its "
                f"end-effector in 6-D: pick the site of a 6- or 7-joint arm"
            )
    shared = [n for n in joints["rod"] if n in joints["surface"]]
    if shared:
        same = set(joints["rod"]) == set(joints["surface"])
        raise ValueError(
            (
                f"sites {rod_site!r} and {surface_site!r} are on the same arm"
                if same
                else "the two arms share joint(s)"
            )
            + f" {shared}: name one end-effector site on each arm, and pass explicit "
            f"rod_joints/surface_joints if a shared torso joint must be left out"
        )
    ft = {
        "rod": rod_ft_site or rod_site,
        "surface": surface_ft_site or surface_site,
    }
    for role in ("rod", "surface"):
        fid = _site_id(r, ft[role], f"{role} sensor")
        eeb = int(r.site_bodyid[r.site(sites[role]).id])
        if eeb not in _rigid_group(r, int(r.site_bodyid[fid])):
            raise ValueError(
                f"sensor site {ft[role]!r} is not rigidly above end-effector site "
                f"{sites[role]!r}: put it on the end-effector's body or its wrist flange"
            )

    # Home posture (IK seed) and servos.
    key = mujoco.mj_name2id(r, mujoco.mjtObj.mjOBJ_KEY, HOME_KEY)
    qpos_home = r.key_qpos[key] if key >= 0 else r.qpos0
    q_home = {
        role: np.asarray([qpos_home[r.jnt_qposadr[r.joint(n).id]] for n in js])
        for role, js in joints.items()
    }
    pos_act, vel_act, added = {}, {}, {}
    for role, js in joints.items():
        p, v = _servos(r, js)
        if all(a >= 0 for a in p):
            pos_act[role], vel_act[role] = p, v
            added[role] = False
        elif any(a >= 0 for a in p):
            missing = [n for n, a in zip(js, p, strict=True) if a < 0]
            raise ValueError(
                f"the {role} arm has position actuators on some joints but not on {missing}: "
                f"add them, or remove all to let the builder add default servos"
            )
        else:
            added[role] = True
    for role, js in joints.items():
        if not added[role]:
            continue
        kp, kv = default_servo_gains(r, js, q_home[role])
        for n, kpi, kvi in zip(js, kp, kv, strict=True):
            a = spec.add_actuator(name=f"{n}_servo_pos", target=n)
            a.trntype = mujoco.mjtTrn.mjTRN_JOINT
            a.set_to_position(kp=float(kpi))
            b = spec.add_actuator(name=f"{n}_servo_vel", target=n)
            b.trntype = mujoco.mjtTrn.mjTRN_JOINT
            b.set_to_velocity(kv=float(kvi))

    # Nominal grasp.
    if nominal is None:
        from jaxident.plants.grasp import find_nominal

        found = find_nominal(
            r, (rod_site, surface_site), (joints["rod"], joints["surface"]), **(search or {})
        )
        nominal, ik_seed = found.nominal, found.q
    else:
        nominal = Nominal(*(np.asarray(x, float).tolist() for x in nominal))
        from jaxident.plants.grasp import seed_for

        ik_seed = seed_for(
            r,
            (rod_site, surface_site),
            (joints["rod"], joints["surface"]),
            nominal,
            np.concatenate([q_home["rod"], q_home["surface"]]),
        )

    _add_object(spec, r, rod_site, surface_site, nominal)
    _add_sensors(spec, ft, n_sensors)
    _set_options(spec)

    info = {
        "rod_site": rod_site,
        "surface_site": surface_site,
        "rod_ft_site": ft["rod"],
        "surface_ft_site": ft["surface"],
        "rod_joints": joints["rod"],
        "surface_joints": joints["surface"],
        "n_sensors": n_sensors,
        "added_servos": added,
        "ik_seed": [float(x) for x in ik_seed],
        "nominal": {k: np.asarray(v).tolist() for k, v in nominal._asdict().items()},
    }
    spec.add_text(name=SCENE_TEXT, data=json.dumps(info))
    # Keyframes are re-filled by name after compiling (the object's joints
    # and any added servos change the qpos and ctrl layouts).
    keys = []
    for k in range(r.nkey):
        keys.append((r.key_qpos[k].copy(), r.key_qvel[k].copy(), r.key_ctrl[k].copy()))
        sk = spec.keys[k]
        sk.qpos, sk.qvel, sk.ctrl = [], [], []
    try:
        m = spec.compile()
    except ValueError as e:
        raise ValueError(
            f"the scene of {str(path)!r} does not compile: {e} (a robot element may carry a "
            f"name the builder uses: {SURFACE_BODY}, {SLIDER_BODY}, {ROD_BODY}, {SLIDE_JOINT}, "
            f"{HINGE_JOINT}, {ROD_GRASP_SITE}, {JOINT_POINT_SITE}, {WELD}; rename it)"
        ) from None
    _fill_keys(r, m, keys, info)
    return Scene(m, scene_ids(m), info)


def _fill_keys(r, m, keys, info):
    for k, (qpos, qvel, ctrl) in enumerate(keys):
        m.key_qpos[k] = m.qpos0
        m.key_qvel[k] = 0.0
        m.key_ctrl[k] = 0.0
        for j in range(r.njnt):
            n = _name(r, mujoco.mjtObj.mjOBJ_JOINT, j)
            jm = m.joint(n).id
            nq = {0: 7, 1: 4}.get(int(r.jnt_type[j]), 1)
            nv = {0: 6, 1: 3}.get(int(r.jnt_type[j]), 1)
            a, b = r.jnt_qposadr[j], m.jnt_qposadr[jm]
            m.key_qpos[k, b : b + nq] = qpos[a : a + nq]
            a, b = r.jnt_dofadr[j], m.jnt_dofadr[jm]
            m.key_qvel[k, b : b + nv] = qvel[a : a + nv]
        for a in range(r.nu):
            m.key_ctrl[k, m.actuator(_name(r, mujoco.mjtObj.mjOBJ_ACTUATOR, a)).id] = ctrl[a]
        for role in ("rod", "surface"):
            if info["added_servos"][role]:
                for n in info[f"{role}_joints"]:
                    m.key_ctrl[k, m.actuator(f"{n}_servo_pos").id] = m.key_qpos[
                        k, m.jnt_qposadr[m.joint(n).id]
                    ]


def _quat(R) -> list[float]:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, float).reshape(9))
    return q.tolist()


def _add_object(spec, r, rod_site, surface_site, nominal: Nominal):
    """The articulated object at the surface end-effector, closed onto the rod one."""
    s2 = spec.site(surface_site)
    hand = s2.parent
    r1 = np.asarray(nominal.r1_e1, float)
    r2 = np.asarray(nominal.r2_e2, float)
    R_rel = np.asarray(nominal.R_e2, float).T @ np.asarray(nominal.R_e1, float)
    grasp = -R_rel @ r1
    site_q = r.site_quat[r.site(surface_site).id]
    surface = hand.add_body(
        name=SURFACE_BODY, pos=r.site_pos[r.site(surface_site).id].tolist(), quat=site_q.tolist()
    )
    surface.explicitinertial = True
    surface.mass, surface.ipos, surface.inertia = (
        SURFACE_MASS,
        (0.5 * r2).tolist(),
        [6e-4, 1e-4, 6e-4],
    )
    surface.gravcomp = 0.0
    geom = dict(contype=0, conaffinity=0, group=0, density=0.0, mass=0.0)
    wood, blue, green = [0.8, 0.6, 0.3, 1], [0.3, 0.3, 0.8, 1], [0.2, 0.7, 0.3, 1]
    surface.add_geom(
        name=SURFACE_STEM_GEOM,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0, 0, 0, *r2.tolist()],
        size=[0.008, 0, 0],
        rgba=wood,
        **geom,
    )
    surface.add_geom(
        name=SURFACE_PLATE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=r2.tolist(),
        size=[0.04, 0.1, 0.004],
        rgba=wood,
        **geom,
    )
    slider = surface.add_body(name=SLIDER_BODY, pos=r2.tolist())
    slider.explicitinertial = True
    slider.mass, slider.ipos, slider.inertia = SLIDER_MASS, [0, 0, 0], [1e-5, 1e-5, 1e-5]
    slider.gravcomp = 0.0
    joint = dict(
        armature=0.0, frictionloss=0.0, stiffness=0.0, limited=mujoco.mjtLimited.mjLIMITED_FALSE
    )
    slider.add_joint(
        name=SLIDE_JOINT,
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[0, 1, 0],
        damping=SLIDE_DAMPING,
        **joint,
    )
    slider.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.015, 0.015, 0.012],
        rgba=blue,
        name="slider_geom",
        **geom,
    )
    rod = slider.add_body(name=ROD_BODY, pos=[0, 0, 0])
    rod.explicitinertial = True
    rod.mass, rod.ipos, rod.inertia = ROD_MASS, (0.5 * grasp).tolist(), [3e-4, 3e-4, 3e-4]
    rod.gravcomp = 0.0
    rod.add_joint(
        name=HINGE_JOINT,
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0, 0, 1],
        damping=HINGE_DAMPING,
        **joint,
    )
    rod.add_geom(
        name=ROD_GEOM,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0, 0, 0, *grasp.tolist()],
        size=[0.01, 0, 0],
        rgba=green,
        **geom,
    )
    marker = dict(
        type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.012, 0, 0], rgba=[0, 0.8, 0.8, 0.8], group=2
    )
    rod.add_site(name=JOINT_POINT_SITE, **marker)
    rod.add_site(name=ROD_GRASP_SITE, pos=grasp.tolist(), quat=_quat(R_rel), **marker)
    spec.add_equality(
        name=WELD,
        type=mujoco.mjtEq.mjEQ_WELD,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        name1=ROD_GRASP_SITE,
        name2=rod_site,
        solref=[0.005, 1.0],
        solimp=[0.95, 0.99, 0.001, 0.5, 2.0],
    )


def _add_sensors(spec, ft, n_sensors):
    arms = (("surface", SURFACE_FORCE, SURFACE_TORQUE), ("rod", ROD_FORCE, ROD_TORQUE))
    for role, fname, tname in arms[:n_sensors]:
        for name, typ in (
            (fname, mujoco.mjtSensor.mjSENS_FORCE),
            (tname, mujoco.mjtSensor.mjSENS_TORQUE),
        ):
            spec.add_sensor(name=name, type=typ, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=ft[role])


def _set_options(spec):
    o = spec.option
    o.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    o.solver = mujoco.mjtSolver.mjSOL_NEWTON
    o.iterations = 1
    o.ls_iterations = 4
    o.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT


# ------------------------------------------------------------------ index table


def scene_info(m: mujoco.MjModel) -> dict:
    """The record `build` stored in the model (raises if ``m`` is not a scene)."""
    i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TEXT, SCENE_TEXT)
    if i < 0:
        raise ValueError(
            "this model was not assembled by jaxident.plants.scene.build (no custom text "
            f"{SCENE_TEXT!r}): build the scene from the robot MJCF with scene.build(...)"
        )
    a, n = int(m.text_adr[i]), int(m.text_size[i])
    return json.loads(bytes(m.text_data[a : a + n - 1]).decode())


def scene_ids(m: mujoco.MjModel) -> SceneIds:
    """The index table of a compiled scene, built from element names."""
    info = scene_info(m)
    joints = info["rod_joints"] + info["surface_joints"]
    jid = np.asarray([m.joint(n).id for n in joints])
    acts = {}
    for role in ("rod", "surface"):
        if info["added_servos"][role]:
            acts[role] = (
                [m.actuator(f"{n}_servo_pos").id for n in info[f"{role}_joints"]],
                [m.actuator(f"{n}_servo_vel").id for n in info[f"{role}_joints"]],
            )
        else:
            acts[role] = _servos(m, info[f"{role}_joints"])
    sens = {}
    for role, fname, tname in (
        ("rod", ROD_FORCE, ROD_TORQUE),
        ("surface", SURFACE_FORCE, SURFACE_TORQUE),
    ):
        f = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, fname)
        t = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, tname)
        sens[role] = None if f < 0 else (int(m.sensor_adr[f]), int(m.sensor_adr[t]))
    ft = {role: m.site(info[f"{role}_ft_site"]).id for role in ("rod", "surface")}
    payload = tuple(
        np.asarray(_rigid_group(m, int(m.site_bodyid[ft[r]]))) for r in ("rod", "surface")
    )
    sl, hi = m.joint(SLIDE_JOINT).id, m.joint(HINGE_JOINT).id
    return SceneIds(
        n_arm=(len(info["rod_joints"]), len(info["surface_joints"])),
        arm_jnt=jid,
        qpos_arm=np.asarray(m.jnt_qposadr[jid]),
        dof_arm=np.asarray(m.jnt_dofadr[jid]),
        pos_act=np.asarray(acts["rod"][0] + acts["surface"][0]),
        vel_act=np.asarray(acts["rod"][1] + acts["surface"][1]),
        surface_body=m.body(SURFACE_BODY).id,
        slider_body=m.body(SLIDER_BODY).id,
        rod_body=m.body(ROD_BODY).id,
        slide_jnt=sl,
        hinge_jnt=hi,
        qpos_slide=int(m.jnt_qposadr[sl]),
        qpos_hinge=int(m.jnt_qposadr[hi]),
        dof_slide=int(m.jnt_dofadr[sl]),
        dof_hinge=int(m.jnt_dofadr[hi]),
        rod_grasp_site=m.site(ROD_GRASP_SITE).id,
        joint_point_site=m.site(JOINT_POINT_SITE).id,
        stem_geom=m.geom(SURFACE_STEM_GEOM).id,
        plate_geom=m.geom(SURFACE_PLATE_GEOM).id,
        rod_geom=m.geom(ROD_GEOM).id,
        weld=m.equality(WELD).id,
        ee_site=(m.site(info["rod_site"]).id, m.site(info["surface_site"]).id),
        ft_site=(ft["rod"] if sens["rod"] else -1, ft["surface"]),
        sens_adr=(sens["rod"], sens["surface"]),
        payload=payload,
        home_key=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, HOME_KEY),
        ik_seed=np.asarray(info["ik_seed"]),
        nominal=Nominal(**{k: _tuple(v) for k, v in info["nominal"].items()}),
    )


def _tuple(v):
    return tuple(_tuple(x) for x in v) if isinstance(v, list) else float(v)


__all__ = [
    "Nominal",
    "PACKAGED_NOMINAL",
    "Scene",
    "SceneIds",
    "arm_joints",
    "build",
    "default_servo_gains",
    "robot_path",
    "scene_ids",
    "scene_info",
]
