"""The packaged scene: loading, the robot-only MJCF, and the per-trial model fields."""

import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from jaxident import models
from jaxident.plants import scene
from jaxident.plants.mjx import MJXPlant
from jaxident.trials import TrialRanges, sample_trials

_FIELD_TOL = 1e-6  # nominal trial vs the MJCF's own values [m, unit quaternions]
_ANCHOR_TOL = 1e-5  # world joint point from batched kinematics vs p_e2 + R_e2 r2_e2 [m]
_BATCH = 1024


def _ranges() -> TrialRanges:
    return MJXPlant.create(settle_steps=0).trial_ranges()


def test_model_loads_and_passes_check():
    m = models.load_model()
    assert m.nq == m.nv == 16 and m.nu == 28 and m.neq == 1
    assert m.opt.iterations == 1
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    mujoco.mj_forward(m, mujoco.MjData(m))


def test_robot_file_holds_only_the_robot():
    """One copy of the model, robot only: the object, weld and sensors come from the builder."""
    repo = pathlib.Path(models.__file__).resolve().parents[1]
    assert not (repo / "jaxident" / "assets").exists()
    r = mujoco.MjModel.from_xml_path(str(models.model_path()))
    assert models.model_path() == repo / "models" / scene.ROBOT_FILE
    assert r.nq == 14 and r.neq == 0 and r.nsensor == 0 and r.nu == 28
    names = [r.body(i).name for i in range(r.nbody)]
    assert scene.SURFACE_BODY not in names and scene.ROD_BODY not in names


def test_wheel_ships_the_model_directory():
    """The packaging maps the data package onto ``models/`` (no second copy in the tree)."""
    import tomllib

    repo = pathlib.Path(models.__file__).resolve().parents[1]
    cfg = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert cfg["package-dir"]["jaxident.mjcf"] == "models"
    assert "*.xml" in cfg["package-data"]["jaxident.mjcf"]


def test_home_keyframe_closes_the_chain():
    m = models.load_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    gap = d.site("rod_grasp").xpos - d.site("r_ee").xpos
    assert np.linalg.norm(gap) < 1e-3


def test_nominal_trial_reproduces_the_mjcf():
    m = models.load_model()
    ids = models.model_ids(m)
    trial = sample_trials(0, 1, _ranges())
    trial = jax.tree_util.tree_map(lambda x: x[0], trial)
    obj = trial.obj._replace(
        r1_e1=jnp.asarray(scene.PACKAGED_NOMINAL.r1_e1, jnp.float32),
        r2_e2=jnp.asarray(scene.PACKAGED_NOMINAL.r2_e2, jnp.float32),
        t_e2=jnp.asarray([0.0, 1.0, 0.0]),
        k_e2=jnp.asarray([0.0, 0.0, 1.0]),
    )
    trial = trial._replace(
        obj=obj,
        R_e2=jnp.asarray(scene.PACKAGED_NOMINAL.R_e2, jnp.float32),
        R_e1=jnp.asarray(scene.PACKAGED_NOMINAL.R_e1, jnp.float32),
    )
    fields = models.trial_fields(m, ids, trial)
    for name in ("body_pos", "body_ipos", "jnt_axis", "site_pos", "site_quat"):
        err = np.abs(np.asarray(getattr(fields, name)) - getattr(m, name)).max()
        assert err < _FIELD_TOL, (name, err)


@pytest.mark.slow  # an MJX kinematics compile over 1024 models (~45 s)
def test_vmapped_models_hold_distinct_objects():
    """One vmapped call over 1024 models batched only on the TrialFields."""
    m = models.load_model()
    mx = mjx.put_model(m)
    ids = models.model_ids(m)
    trials = sample_trials(3, _BATCH, _ranges())
    fields = jax.vmap(lambda tr: models.trial_fields(mx, ids, tr))(trials)
    batched = models.apply_trial_fields(mx, fields)  # leading axis on the fields only
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, scene.HOME_KEY)
    d = mjx.make_data(mx).replace(qpos=jnp.asarray(m.key_qpos[key], jnp.float32))

    def anchor(mm, d):
        return mjx.kinematics(mm, d).xanchor[ids.hinge_jnt]

    # Everything outside the TrialFields stays shared (in_axes None).
    xa = jax.jit(jax.vmap(anchor, in_axes=(models.trial_in_axes(mx), None)))(batched, d)
    assert xa.shape == (_BATCH, 3)
    # The arms sit at the home pose, so the joint point is the home left
    # end-effector pose composed with each trial's r2_e2.
    dh = mujoco.MjData(m)
    dh.qpos[:] = m.key_qpos[key]
    mujoco.mj_kinematics(m, dh)
    site = dh.site(scene.DEFAULT_SURFACE_SITE)
    expect = site.xpos + np.asarray(trials.obj.r2_e2) @ site.xmat.reshape(3, 3).T
    assert np.abs(np.asarray(xa) - expect).max() < _ANCHOR_TOL
    assert len(np.unique(np.round(np.asarray(xa), 6), axis=0)) == _BATCH


def test_trial_mj_model_matches_fields():
    m = models.load_model()
    trial = jax.tree_util.tree_map(lambda x: x[0], sample_trials(5, 1, _ranges()))
    mt = models.trial_mj_model(m, trial)
    fields = models.trial_fields(m, models.model_ids(m), trial)
    assert np.allclose(mt.jnt_axis, np.asarray(fields.jnt_axis), atol=_FIELD_TOL)
    assert not np.allclose(mt.jnt_axis, m.jnt_axis)  # a copy was changed, not m
    mujoco.mj_forward(mt, mujoco.MjData(mt))
