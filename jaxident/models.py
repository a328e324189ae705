"""The per-trial model fields of an assembled dual-arm scene.

The scene (`jaxident.plants.scene.build`: a robot MJCF with the 2-DOF
articulated object attached between its end-effectors; the packaged robot is
``models/pr2_like.xml``) holds the object: the surface link (index 2) is
rigidly attached to the surface end-effector, a slide joint along t and a
hinge about k at the joint point p_c carry the rod link (index 1), and a weld
closes the rod onto the rod end-effector (the paper's Notation for the
indices).

One model serves every trial: `trial_fields` maps a `TrialParams` to the few
`mjx.Model` arrays that encode the object's geometry (eq. (1): the virtual
sticks r1_e1, r2_e2; eq. (8): the axes t_e2, k_e2), the rod's grasp and the
viscous friction of the object's joints (``trial.physics``), and
`trial_in_axes` gives the ``in_axes`` pytree that batches only those arrays
under `jax.vmap`. The indices come from the scene's one index table,
`jaxident.plants.scene.SceneIds` (`scene_ids`).
"""

from __future__ import annotations

import copy
import pathlib
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxident.plants import scene
from jaxident.types import TrialParams

Array = jax.Array


MODEL_FILE = scene.ROBOT_FILE  # the packaged robot, models/pr2_like.xml


def model_path(name: str | None = None) -> pathlib.Path:
    """Path of a model file of ``models/`` (default: the packaged robot; `scene.robot_path`)."""
    return scene.robot_path() if name is None else scene.robot_path(name)


def load_model(path: str | pathlib.Path | None = None, **options) -> mujoco.MjModel:
    """The compiled scene of a robot (default: the packaged PR2-like robot).

    Args:
      path: a robot MJCF; ``None`` is the packaged robot.
      **options: `scene.build` options (sites, joints, sensors, nominal).
    """
    return scene.build(path, **options).model


def model_ids(m: mujoco.MjModel) -> scene.SceneIds:
    """The scene's index table (`scene.scene_ids`)."""
    return scene.scene_ids(m)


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
    dof_damping: Array  # shape=(nv,), viscous friction of the slide and hinge (trial.physics)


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


def trial_fields(base, ids: scene.SceneIds, trial: TrialParams) -> TrialFields:
    """The per-trial model arrays of one trial (pure JAX, vmappable).

    The surface body's frame is {h_e2}; the slider sits at the joint point
    r2_e2 (eq. (1)) with the slide axis t_e2, and the rod at the same point
    with the hinge axis k_e2 (eq. (8)), both frames parallel to {h_e2}. The
    rod's grasp site is where the rod end-effector must be at slide = hinge =
    0: offset ``−ᵉ²R_e1 r1_e1`` from p_c with orientation ``ᵉ²R_e1 = R_e2ᵀ R_e1``.
    The slide's and the hinge's damping are the trial's viscous friction
    (``trial.physics.viscous_t``, ``viscous_r``); their Coulomb friction is
    not a model field (the plant writes it as a velocity-dependent damping).

    Args:
      base: the shared `mjx.Model` (or any object with the same array fields).
      ids: the scene's `scene.SceneIds`.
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
    ph = trial.physics
    dof_damping = (
        f(base.dof_damping)
        .at[ids.dof_slide]
        .set(f(ph.viscous_t))
        .at[ids.dof_hinge]
        .set(f(ph.viscous_r))
    )
    return TrialFields(
        body_pos,
        body_ipos,
        jnt_axis,
        site_pos,
        site_quat,
        geom_pos,
        geom_quat,
        geom_size,
        dof_damping,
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
    "TrialFields",
    "apply_trial_fields",
    "load_model",
    "model_ids",
    "model_path",
    "trial_fields",
    "trial_in_axes",
    "trial_mj_model",
]
