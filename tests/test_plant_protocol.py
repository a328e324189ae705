"""Both plants satisfy `jaxident.plants.base.Plant`, which names what a rollout needs.

(The MuJoCo-C test plants are checked in tests/test_baselines.py, where they
are built.)
"""

from __future__ import annotations

import inspect
import typing

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxident as ji
from jaxident.plants.analytic import AnalyticPlant
from jaxident.plants.base import Plant
from jaxident.plants.factory import PLANTS, make_plant
from jaxident.testing import mujoco_c
from jaxident.trials import checked_trials

# Member -> number of parameters after self.
METHODS = {"reset": 1, "step": 2, "measure": 1, "truth": 1, "check_trials": 1, "reachable": 1}
ATTRIBUTES = ("dt", "n_joints", "n_sensors")


def test_protocol_names_what_a_rollout_needs():
    assert set(METHODS) <= set(dir(Plant)) and set(ATTRIBUTES) <= set(typing.get_type_hints(Plant))
    for name in METHODS:
        assert getattr(Plant, name).__doc__, f"Plant.{name} has no docstring"


@pytest.mark.parametrize(
    "cls", [AnalyticPlant, "mjx", mujoco_c.LoopPlant, mujoco_c.BatchPlant], ids=str
)
def test_method_signatures(cls):
    if cls == "mjx":
        from jaxident.plants.mjx import MJXPlant as cls
    for name, n in METHODS.items():
        params = list(inspect.signature(getattr(cls, name)).parameters.values())[1:]
        required = [p for p in params if p.default is inspect.Parameter.empty]
        assert len(required) <= n <= len(params), (cls, name, params)


@pytest.mark.parametrize("name", PLANTS)
def test_plants_are_plants(name):
    plant, ranges = make_plant(name, None, 2)
    assert isinstance(plant, Plant)
    assert isinstance(plant.dt, float) and plant.dt > 0
    assert plant.n_sensors == 2 and plant.n_joints in (12, 14)


def test_not_a_plant():
    assert not isinstance(object(), Plant)


def test_analytic_plant_runs_through_the_protocol():
    plant = AnalyticPlant()
    sc = ji.get_scenario("translational")
    trials, rejected = checked_trials(plant, ji.TrialRanges(), sc, 0, 2)
    assert rejected == [] and plant.reachable(trials).tolist() == [True, True]
    one = jax.tree_util.tree_map(lambda x: x[0], trials)
    s = plant.reset(one)
    s = plant.step(s, jnp.zeros(plant.n_joints))
    meas, truth = plant.measure(s), plant.truth(s)
    assert meas.f.shape == (plant.n_sensors, 3)
    assert np.isclose(float(jnp.linalg.norm(truth.t)), 1.0, atol=1e-6)
