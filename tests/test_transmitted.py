"""Transmitted torque (docs/STUDIES.md §3): the observation models and the line contact."""

import json

import numpy as np
import pytest

from jaxident.cli import main as cli_main
from jaxident.cli import options
from jaxident.plants.factory import default_observation, plant_scenario
from jaxident.scenarios import ROTATIONAL, ScenarioData, axis_observation, get_scenario
from jaxident.studies import transmitted
from jaxident.types import paper_gains

# Bounds from the 40-trial study (docs/STUDIES.md §3), with room for 8 trials:
# the paper's shift at 2 cm is 1.0 mm there (5 % of ℓ; with a couple about the
# free axis it was ℓ), robust's off-axis shift 0.24 of the paper's, its
# off-axis error at no offset 0.47 of the paper's.
_PAPER_SHIFT_MAX_FRACTION_OF_ELL = 0.1
_PAPER_SHIFT_MIN_M = 2e-4
_OFF_AXIS_SHIFT_RATIO = 0.35
_OFF_AXIS_ERROR_RATIO = 0.75


def test_unknown_observation_model_names_the_choices():
    with pytest.raises(ValueError, match="choose from paper, robust"):
        ROTATIONAL.with_observation("exact")
    assert axis_observation(ROTATIONAL) is False
    assert axis_observation(ROTATIONAL.with_observation("robust")) is True
    data = ScenarioData.stack([ROTATIONAL, ROTATIONAL.with_observation("robust")], [1, 2])
    np.testing.assert_array_equal(axis_observation(data), [False, True, True])
    # A batch of the paper's model only runs the paper's filter, not a switched one.
    assert axis_observation(ScenarioData.stack([ROTATIONAL, ROTATIONAL], [1, 2])) is False


def test_cli_refuses_an_unknown_observation_model(capsys):
    with pytest.raises(SystemExit):
        cli_main(["reproduce", "--observation", "exact"])
    assert "invalid choice: 'exact'" in capsys.readouterr().err


def test_the_default_observation_is_the_model_of_the_plants_joint():
    """The analytic plant's joint is the paper's point contact; the MJX plant's a
    hinge, which transmits torque normal to k (docs/STUDIES.md §1.8)."""
    assert default_observation("analytic") == "paper"
    assert default_observation("mjx") == "robust"
    assert options.resolve_observation(None, "mjx", "safe") == "robust"
    assert options.resolve_observation("paper", "mjx", "safe") == "paper"
    assert options.resolve_observation(None, "analytic", "safe") == "paper"
    with pytest.raises(ValueError, match="unknown plant 'pr2'; choose one of analytic, mjx"):
        default_observation("pr2")


def test_the_preset_loop_reads_all_of_12_on_mjx_only_where_the_joint_rotates():
    """With `tracking` on MJX the default is the rule "paper-in-rotation"
    (docs/STUDIES.md §1.5); every other loop and plant keeps its joint's model, and
    an explicit --observation wins."""
    assert options.resolve_observation(None, "mjx", "tracking") == "paper-in-rotation"
    assert options.resolve_observation("robust", "mjx", "tracking") == "robust"
    for loop in ("paper", "safe", "robust"):
        assert default_observation("mjx", loop) == "robust"
    assert default_observation("analytic", "tracking") == "paper"
    picked = {
        name: plant_scenario("mjx", name, "tracking").observation
        for name in ("translational", "rotational", "simultaneous", "simultaneous_true_pc")
    }
    assert picked == {
        "translational": "robust",
        "rotational": "paper",
        "simultaneous": "paper",
        "simultaneous_true_pc": "paper",
    }
    assert plant_scenario("mjx", "rotational", "safe").observation == "robust"


def test_an_observation_rule_resolves_per_scenario_and_an_unknown_name_lists_all():
    rule = "paper-in-rotation"
    assert get_scenario("translational").with_observation(rule).observation == "robust"
    assert get_scenario("rotational").with_observation(rule).observation == "paper"
    with pytest.raises(ValueError, match="choose from paper, robust, paper-in-rotation"):
        get_scenario("rotational").with_observation("exact")


@pytest.mark.slow  # 4 runs × 8 rotational trials × 90 s on the analytic plant: ~1.5 min
def test_robust_observation_ignores_the_transmitted_torque():
    ell = 0.02
    scenarios, _ = transmitted.study(
        "analytic", paper_gains(), 8, 0, 90.0, (0.0, ell), scenarios=("rotational",)
    )
    paper, robust = scenarios["rotational"]["paper"], scenarios["rotational"]["robust"]
    at = f"{ell:g}"
    assert all(r["finite"] == 8 for m in (paper, robust) for r in m.values())
    # The line contact passes no torque about the free axis: a small bias, not ℓ.
    assert _PAPER_SHIFT_MIN_M < paper[at]["shift"] < _PAPER_SHIFT_MAX_FRACTION_OF_ELL * ell
    assert robust[at]["shift_off_axis"] < _OFF_AXIS_SHIFT_RATIO * paper[at]["shift_off_axis"]
    # The hinge's own reaction torque no longer pulls p̂_c off the axis.
    off_axis = {m: r["0"]["pc_error_off_axis"] for m, r in (("paper", paper), ("robust", robust))}
    assert off_axis["robust"] < _OFF_AXIS_ERROR_RATIO * off_axis["paper"], off_axis
    # Along k robust observes nothing: p̂_c keeps (about) its prior there.
    assert robust["0"]["pc_error_along_k"] > paper["0"]["pc_error_along_k"]
    json.dumps(scenarios, allow_nan=False)
