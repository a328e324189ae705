"""The dual-arm MJCF: loading, checking, and the model fields that change per trial.

The robot (``models/dual_arm.xml``) has two PR2-like 7-DOF arms and holds the
2-DOF articulated object: the surface link (index 2) is rigidly attached to
the LEFT hand, a slide joint along t and a hinge about k at the joint point
p_c carry the rod link (index 1), and a weld closes the rod onto the RIGHT
hand. The indices follow the paper (index 1: rod, 2: surface; docs/ALGORITHM.md).

One model serves every trial: `trial_fields` maps a `TrialParams` to the few
`mjx.Model` arrays that encode the object's geometry (eq. (1): the virtual
sticks r1_e1, r2_e2; eq. (8): the axes t_e2, k_e2) and the rod's grasp, and
`trial_in_axes` gives the ``in_axes`` pytree that batches only those arrays
under `jax.vmap`.
"""

from __future__ import annotations

import copy
import pathlib
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxident.types import TrialParams

Array = jax.Array

MODEL_FILE = "dual_arm.xml"

# Arm joints in the order of q = [q1; q2] (eq. (11)): rod arm (right, index 1)
# first, then the surface arm (left, index 2).
_ARM_JOINT_SUFFIXES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "upper_arm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
)
ROD_ARM_JOINTS = tuple(f"r_{s}" for s in _ARM_JOINT_SUFFIXES)
SURFACE_ARM_JOINTS = tuple(f"l_{s}" for s in _ARM_JOINT_SUFFIXES)
ARM_JOINTS = ROD_ARM_JOINTS + SURFACE_ARM_JOINTS
SLIDE_JOINT = "object_slide"
HINGE_JOINT = "object_hinge"
JOINTS = ARM_JOINTS + (SLIDE_JOINT, HINGE_JOINT)

# Sites: end-effector frames {h_e1} (right), {h_e2} (left); the wrist sensor
# frames; the rod's grasp frame (closed onto r_ee by the weld); the joint point.
ROD_EE_SITE = "r_ee"
SURFACE_EE_SITE = "l_ee"
ROD_FT_SITE = "r_ft"
SURFACE_FT_SITE = "l_ft"
ROD_GRASP_SITE = "rod_grasp"
JOINT_POINT_SITE = "joint_point"
SITES = (
    ROD_EE_SITE,
    SURFACE_EE_SITE,
    ROD_FT_SITE,
    SURFACE_FT_SITE,
    ROD_GRASP_SITE,
    JOINT_POINT_SITE,
)

# Wrist force/torque sensors; row 0 of a Measurement is the surface arm.
SURFACE_FORCE, SURFACE_TORQUE = "l_ft_force", "l_ft_torque"
ROD_FORCE, ROD_TORQUE = "r_ft_force", "r_ft_torque"
SENSORS = (SURFACE_FORCE, SURFACE_TORQUE, ROD_FORCE, ROD_TORQUE)

ROD_HAND, SURFACE_HAND = "r_hand", "l_hand"
SURFACE_BODY, SLIDER_BODY, ROD_BODY = "surface", "slider", "rod"
BODIES = ("torso", ROD_HAND, SURFACE_HAND, SURFACE_BODY, SLIDER_BODY, ROD_BODY)

WELD = "rod_grasp_weld"
EQUALITIES = (WELD,)

# Visual geoms of the object, re-posed per trial (they carry no mass and,
# with contacts disabled, no dynamics).
SURFACE_STEM_GEOM, SURFACE_PLATE_GEOM, ROD_GEOM = "surface_stem", "surface_plate", "rod_geom"
GEOMS = (SURFACE_STEM_GEOM, SURFACE_PLATE_GEOM, ROD_GEOM)

HOME_KEY = "home"


def model_path(name: str = MODEL_FILE) -> pathlib.Path:
    """Path of a model file of the repository's ``models/`` directory.

    There is one copy of each file, in ``models/`` at the repository root.
    The wheel ships that directory as the data package ``jaxident.mjcf``
    (``package-dir`` in pyproject.toml), so an installed package finds it
    next to this module; a checkout (which has no ``jaxident/mjcf``) finds it
    at the root.
    """
    here = pathlib.Path(__file__).resolve().parent
    for path in (here / "mjcf" / name, here.parent / "models" / name):
        if path.is_file():
            return path
    raise FileNotFoundError(
        f"{name} found neither in the repository's models/ nor in the installed jaxident.mjcf"
    )


def load_model(path: str | pathlib.Path | None = None) -> mujoco.MjModel:
    """Load and check the dual-arm MJCF (default: the packaged model).

    Args:
      path: an MJCF file; ``None`` loads `model_path()`.

    Returns:
      The compiled model, after `check_model`.
    """
    m = mujoco.MjModel.from_xml_path(str(model_path() if path is None else path))
    check_model(m)
    return m


def _names(m: mujoco.MjModel, obj: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(m, obj, i) or "" for i in range(count)]


def check_model(m: mujoco.MjModel) -> None:
    """Check that ``m`` has every element the plant needs.

    Raises:
      ValueError: naming, per kind of element, what is missing and what exists.
    """
    kinds = (
        ("joint", mujoco.mjtObj.mjOBJ_JOINT, m.njnt, JOINTS),
        ("site", mujoco.mjtObj.mjOBJ_SITE, m.nsite, SITES),
        ("sensor", mujoco.mjtObj.mjOBJ_SENSOR, m.nsensor, SENSORS),
        ("body", mujoco.mjtObj.mjOBJ_BODY, m.nbody, BODIES),
        ("equality", mujoco.mjtObj.mjOBJ_EQUALITY, m.neq, EQUALITIES),
        ("geom", mujoco.mjtObj.mjOBJ_GEOM, m.ngeom, GEOMS),
    )
    problems = []
    for kind, obj, count, required in kinds:
        have = _names(m, obj, count)
        missing = [n for n in required if n not in have]
        if missing:
            problems.append(
                f"missing {kind}(s) {missing}; the model has {kind}s {[n for n in have if n]}"
            )
    if problems:
        raise ValueError("dual-arm model is incomplete: " + "; ".join(problems))

    def jid(name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

    wrong = [
        n for n in ARM_JOINTS + (HINGE_JOINT,) if m.jnt_type[jid(n)] != mujoco.mjtJoint.mjJNT_HINGE
    ]
    if m.jnt_type[jid(SLIDE_JOINT)] != mujoco.mjtJoint.mjJNT_SLIDE:
        wrong.append(SLIDE_JOINT)
    if wrong:
        raise ValueError(
            f"joints of the wrong type (arm joints and {HINGE_JOINT} must be "
            f"hinges, {SLIDE_JOINT} a slide): {wrong}"
        )
    order = [m.jnt_dofadr[jid(n)] for n in JOINTS]
    if order != list(range(len(JOINTS))):
        raise ValueError(
            f"joints must occupy dofs 0..{len(JOINTS) - 1} in the order {JOINTS}; "
            f"their dof addresses are {order}"
        )
    weld = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, WELD)
    sid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n)
    if (
        m.eq_type[weld] != mujoco.mjtEq.mjEQ_WELD
        or m.eq_objtype[weld] != mujoco.mjtObj.mjOBJ_SITE
        or {int(m.eq_obj1id[weld]), int(m.eq_obj2id[weld])}
        != {sid(ROD_GRASP_SITE), sid(ROD_EE_SITE)}
    ):
        raise ValueError(
            f"equality {WELD!r} must be a site weld between {ROD_GRASP_SITE!r} and {ROD_EE_SITE!r}"
        )
    bid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)
    chain = [(SURFACE_BODY, SURFACE_HAND), (SLIDER_BODY, SURFACE_BODY), (ROD_BODY, SLIDER_BODY)]
    bad = [c for c, p in chain if m.body_parentid[bid(c)] != bid(p)]
    if bad or m.site_bodyid[sid(ROD_GRASP_SITE)] != bid(ROD_BODY):
        raise ValueError(
            f"object bodies must form the chain {SURFACE_HAND} > {SURFACE_BODY} > "
            f"{SLIDER_BODY} > {ROD_BODY} (with site {ROD_GRASP_SITE!r} on "
            f"{ROD_BODY}); wrong parent for {bad}"
        )


class ModelIds(NamedTuple):
    """Static indices into the model (Python ints), see `model_ids`."""

    surface_body: int
    slider_body: int
    rod_body: int
    slide_jnt: int
    hinge_jnt: int
    rod_grasp_site: int
    stem_geom: int
    plate_geom: int
    rod_geom: int


def model_ids(m: mujoco.MjModel) -> ModelIds:
    """Indices of the elements that `trial_fields` rewrites."""
    i = lambda obj, n: int(mujoco.mj_name2id(m, obj, n))
    B, J, S, G = (
        mujoco.mjtObj.mjOBJ_BODY,
        mujoco.mjtObj.mjOBJ_JOINT,
        mujoco.mjtObj.mjOBJ_SITE,
        mujoco.mjtObj.mjOBJ_GEOM,
    )
    return ModelIds(
        surface_body=i(B, SURFACE_BODY),
        slider_body=i(B, SLIDER_BODY),
        rod_body=i(B, ROD_BODY),
        slide_jnt=i(J, SLIDE_JOINT),
        hinge_jnt=i(J, HINGE_JOINT),
        rod_grasp_site=i(S, ROD_GRASP_SITE),
        stem_geom=i(G, SURFACE_STEM_GEOM),
        plate_geom=i(G, SURFACE_PLATE_GEOM),
        rod_geom=i(G, ROD_GEOM),
    )


class TrialFields(NamedTuple):
    """The `mjx.Model` arrays that differ between trials (full arrays)."""

    body_pos: Array  # shape=(nbody, 3), slider at the joint point r2_e2
    body_ipos: Array  # shape=(nbody, 3), surface and rod centres of mass
    jnt_axis: Array  # shape=(njnt, 3), t_e2 (slide) and k_e2 (hinge)
    site_pos: Array  # shape=(nsite, 3), rod grasp −ᵉ²R_e1 r1_e1 from p_c
    site_quat: Array  # shape=(nsite, 4), rod grasp orientation ᵉ²R_e1
    geom_pos: Array  # shape=(ngeom, 3), visual geoms of the object
    geom_quat: Array  # shape=(ngeom, 4)
    geom_size: Array  # shape=(ngeom, 3)


def mat_to_quat(R: Array) -> Array:
    """Unit quaternion [w, x, y, z] of a rotation matrix (branch-free, vmappable)."""
    r = R
    cands = jnp.stack(
        [
            jnp.stack(
                [
                    1 + r[0, 0] + r[1, 1] + r[2, 2],
                    r[2, 1] - r[1, 2],
                    r[0, 2] - r[2, 0],
                    r[1, 0] - r[0, 1],
                ]
            ),
            jnp.stack(
                [
                    r[2, 1] - r[1, 2],
                    1 + r[0, 0] - r[1, 1] - r[2, 2],
                    r[0, 1] + r[1, 0],
                    r[0, 2] + r[2, 0],
                ]
            ),
            jnp.stack(
                [
                    r[0, 2] - r[2, 0],
                    r[0, 1] + r[1, 0],
                    1 - r[0, 0] + r[1, 1] - r[2, 2],
                    r[1, 2] + r[2, 1],
                ]
            ),
            jnp.stack(
                [
                    r[1, 0] - r[0, 1],
                    r[0, 2] + r[2, 0],
                    r[1, 2] + r[2, 1],
                    1 - r[0, 0] - r[1, 1] + r[2, 2],
                ]
            ),
        ]
    )
    best = jnp.argmax(jnp.diagonal(cands))
    q = cands[best]
    q = q * jnp.where(q[0] < 0, -1.0, 1.0).astype(q.dtype)
    return q / jnp.linalg.norm(q)


def _quat_z_to(v: Array) -> Array:
    """Quaternion of the shortest rotation taking the z axis to unit(v)."""
    n = jnp.linalg.norm(v)
    u = v / jnp.where(n > 0, n, 1.0)
    q = jnp.stack([1.0 + u[2], -u[1], u[0], jnp.zeros_like(u[0])])
    flip = jnp.asarray([0.0, 1.0, 0.0, 0.0], v.dtype)  # z → −z: half-turn about x
    q = jnp.where(1.0 + u[2] < 1e-6, flip, q)
    return q / jnp.linalg.norm(q)


def trial_fields(base, ids: ModelIds, trial: TrialParams) -> TrialFields:
    """The per-trial model arrays of one trial (pure JAX, vmappable).

    The surface body's frame is {h_e2}; the slider sits at the joint point
    r2_e2 (eq. (1)) with the slide axis t_e2, and the rod at the same point
    with the hinge axis k_e2 (eq. (8)), both frames parallel to {h_e2}. The
    rod's grasp site is where the rod end-effector must be at slide = hinge =
    0: offset ``−ᵉ²R_e1 r1_e1`` from p_c with orientation ``ᵉ²R_e1 = R_e2ᵀ R_e1``.

    Args:
      base: the shared `mjx.Model` (or any object with the same array fields).
      ids: `model_ids` of the model.
      trial: one trial (unbatched).

    Returns:
      `TrialFields`, ready for `apply_trial_fields`.
    """
    obj = trial.obj
    dtype = jnp.asarray(base.body_pos).dtype
    f = lambda x: jnp.asarray(x, dtype)
    r2, t, k = f(obj.r2_e2), f(obj.t_e2), f(obj.k_e2)
    t = t / jnp.linalg.norm(t)
    k = k / jnp.linalg.norm(k)
    R_rel = f(trial.R_e2).T @ f(trial.R_e1)
    grasp = -R_rel @ f(obj.r1_e1)

    body_pos = f(base.body_pos).at[ids.slider_body].set(r2).at[ids.rod_body].set(0.0)
    body_ipos = (
        f(base.body_ipos)
        .at[ids.surface_body]
        .set(0.5 * r2)
        .at[ids.rod_body]
        .set(0.5 * grasp)
        .at[ids.slider_body]
        .set(0.0)
    )
    jnt_axis = f(base.jnt_axis).at[ids.slide_jnt].set(t).at[ids.hinge_jnt].set(k)
    site_pos = f(base.site_pos).at[ids.rod_grasp_site].set(grasp)
    site_quat = f(base.site_quat).at[ids.rod_grasp_site].set(mat_to_quat(R_rel))

    # Visual geometry: stem from the hand to p_c, plate through p_c spanning
    # t with its normal along the part of k normal to t, rod from p_c to the grasp.
    z = k - (k @ t) * t
    z = jnp.where(jnp.linalg.norm(z) > 1e-6, z, jnp.cross(t, jnp.asarray([1.0, 0, 0], dtype)))
    z = z / jnp.linalg.norm(z)
    plate_R = jnp.stack([jnp.cross(t, z), t, z], axis=1)
    geom_pos = (
        f(base.geom_pos)
        .at[ids.stem_geom]
        .set(0.5 * r2)
        .at[ids.plate_geom]
        .set(r2)
        .at[ids.rod_geom]
        .set(0.5 * grasp)
    )
    geom_quat = (
        f(base.geom_quat)
        .at[ids.stem_geom]
        .set(_quat_z_to(r2))
        .at[ids.plate_geom]
        .set(mat_to_quat(plate_R))
        .at[ids.rod_geom]
        .set(_quat_z_to(grasp))
    )
    geom_size = f(base.geom_size)
    geom_size = (
        geom_size.at[ids.stem_geom, 1]
        .set(0.5 * jnp.linalg.norm(r2))
        .at[ids.rod_geom, 1]
        .set(0.5 * jnp.linalg.norm(grasp))
    )
    return TrialFields(
        body_pos, body_ipos, jnt_axis, site_pos, site_quat, geom_pos, geom_quat, geom_size
    )


def apply_trial_fields(mx, fields: TrialFields):
    """The shared `mjx.Model` with one trial's fields substituted."""
    return mx.replace(**fields._asdict())


def trial_in_axes(mx, axis: int = 0):
    """``in_axes`` for `jax.vmap` over models: batched only on `TrialFields`.

    Example::

        fields = jax.vmap(lambda tr: trial_fields(mx, ids, tr))(trials)
        batched = apply_trial_fields(mx, fields)  # leading axis on the fields only
        d = jax.vmap(mjx.step, in_axes=(trial_in_axes(mx), 0))(batched, data)
    """
    none = jax.tree_util.tree_map(lambda _: None, mx)
    return none.replace(**{name: axis for name in TrialFields._fields})


def trial_mj_model(m: mujoco.MjModel, trial: TrialParams) -> mujoco.MjModel:
    """A copy of the MuJoCo C model with one trial's fields (viewer, references)."""
    out = copy.deepcopy(m)
    fields = trial_fields(out, model_ids(out), trial)
    for name, value in fields._asdict().items():
        getattr(out, name)[:] = np.asarray(value, np.float64)
    return out


__all__ = [
    "ARM_JOINTS",
    "ModelIds",
    "TrialFields",
    "apply_trial_fields",
    "check_model",
    "load_model",
    "model_ids",
    "model_path",
    "trial_fields",
    "trial_in_axes",
    "trial_mj_model",
]
