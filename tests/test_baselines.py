"""The MuJoCo-C baselines (`jaxident.testing.mujoco_c`) identify what the JAX MJX rollout does.

Same trials, same gains, noise off on both sides (σ_f = σ_τ = 0). The JAX
side is `jaxident.rollout` on `MJXPlant` (float32 MJX); the baselines are
MuJoCo C (float64) with the NumPy controller of `jaxident.testing.numpy_ref`.

Tolerances. The two plants differ by (i) float32 against float64 and (ii) the
weld's reference acceleration, which in MuJoCo C carries a J̇·v term that MJX
omits (tests/test_mjx_plant.py), so the constraint forces of the closed chain,
and with them the F/T readings, drift apart slowly. Measured on these trials
(simultaneous scenario, largest difference over both trials and all samples):

  run                         Δf [N]   Δτ [N m]  Δθ_t, Δθ_k [rad]  Δp̂_c [m]  Δ‖p_c − p̂_c‖ [m]
  0.5 s, settle_steps = 0     4.8e-3   8.9e-4    4.3e-6, 2.7e-6    7.1e-6    1.3e-6
  1 s, settle_steps = 200     6.2e-3   7.9e-4    7.4e-6, 1.2e-5    2.5e-5    1.9e-6

for forces of 0.7–3.4 N: 0.1–0.3 % of the peak force. The slow tests compare
the second configuration (the plant's default reset), in all three scenarios
in one JAX batch; the first is the quick tests' C-only fixture. The differences grow
with time (the plants' states drift apart through the closed loop). The
bounds below hold the 1 s runs with a margin of 3–5×; a disagreement beyond
them is a bug, not a tolerance to widen. The estimates must also move by
more than ten times the tolerance, so that the comparison says something
about the identification.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxident as ji
from jaxident import models, runner
from jaxident.plants.mjx import MJXPlant
from jaxident.testing import mujoco_c as mc
from jaxident.trials import TrialRanges

_N_TRIALS = 2
_SEED = 3
_THETA_TOL = 5e-5  # θ_t, θ_k [rad]
_PC_TOL = 1e-4  # p̂_c, each coordinate [m]
_PC_ERR_TOL = 1e-5  # ‖p_c − p̂_c‖ [m]
_F_TOL = 0.02  # f, each coordinate [N]
_TAU_TOL = 3e-3  # τ, each coordinate [N m]
_MIN_CHANGE = 1e-3  # the largest change of θ_t, θ_k or ‖p_c − p̂_c‖ along the run


def _plant(settle_steps: int) -> MJXPlant:
    return MJXPlant.create(settle_steps=settle_steps)


def _ranges(plant: MJXPlant) -> TrialRanges:
    """The ranges of `jaxident.plants.factory.make_plant("mjx", …)`: the plant's nominal
    grasps, its default friction, noise off."""
    return plant.trial_ranges().with_physics(sigma_f=0.0, sigma_tau=0.0)


def _baselines(settle_steps: int, scenario: str, horizon_s: float) -> dict:
    """Batch baseline and per-trial baseline (MuJoCo C) on the same trials."""
    plant = _plant(settle_steps)
    sc = ji.get_scenario(scenario)
    trials = ji.sample_trials(
        _SEED, _N_TRIALS, _ranges(plant), estimate_t=sc.translate, estimate_k=sc.rotate
    )
    q_ik, _ = mc.solve_ik(plant, trials)
    g, scd = mc.gains_dict(ji.paper_gains()), mc.scenario_dict(sc)
    batch_plant = mc.BatchPlant(plant, trials, q_ik=q_ik)
    loop_plant = mc.LoopPlant(plant, trials, q_ik=q_ik)
    batch, _, _ = mc.run_batch(batch_plant, g, scd, horizon_s)
    loop, _, _ = mc.run_loop(loop_plant, g, scd, horizon_s)
    return {
        "batch_plant": batch_plant,
        "loop_plant": loop_plant,
        "batch": batch,
        "loop": loop,
        "scenario": sc,
        "plant": plant,
        "trials": trials,
        "q_ik": q_ik,
        "horizon_s": horizon_s,
    }


def _check_against_jax(c: dict, jx: dict, sc) -> dict:
    worst = {
        "theta_t": np.abs(c["theta_t"] - jx["theta_t"]).max(),
        "theta_k": np.abs(c["theta_k"] - jx["theta_k"]).max(),
        "p_hat": np.abs(c["p_hat"] - jx["p_hat"]).max(),
        "pc_error": np.abs(c["pc_error"] - jx["pc_error"]).max(),
        "f": np.abs(c["f"] - jx["f"]).max(),
        "tau": np.abs(c["tau"] - jx["tau"]).max(),
    }
    assert c["theta_t"].shape == jx["theta_t"].shape
    np.testing.assert_allclose(c["time"], jx["time"], atol=1e-5)  # float32 clock
    assert worst["theta_t"] < _THETA_TOL, worst
    assert worst["theta_k"] < _THETA_TOL, worst
    assert worst["p_hat"] < _PC_TOL, worst
    assert worst["pc_error"] < _PC_ERR_TOL, worst
    assert worst["f"] < _F_TOL, worst
    assert worst["tau"] < _TAU_TOL, worst
    # The run identifies something: the estimated DOF's angle and p̂_c move.
    moved = lambda x: np.abs(x - x[:, :1]).max()
    if sc.translate:
        assert moved(jx["theta_t"]) > 10 * _THETA_TOL, moved(jx["theta_t"])
    if sc.rotate:
        assert moved(jx["theta_k"]) > 10 * _THETA_TOL, moved(jx["theta_k"])
    assert moved(jx["p_hat"]) > 10 * _PC_TOL, moved(jx["p_hat"])
    assert max(moved(jx[k]) for k in ("theta_t", "theta_k", "pc_error")) > _MIN_CHANGE
    return worst


@pytest.fixture(scope="module")
def fast():
    # settle_steps = 0 keeps the physics out of the reset jit; the slow
    # tests use the default 200.
    return _baselines(0, "simultaneous", 0.5)


@pytest.mark.slow  # moved out of the quick suite (its cold compile)
def test_batch_baseline_equals_loop_baseline(fast):
    """mujoco.batch with per-simulation fields is MuJoCo C one trial at a time."""
    for k in fast["batch"]:
        np.testing.assert_allclose(fast["batch"][k], fast["loop"][k], rtol=0, atol=1e-12)


def test_trial_models_match_trial_mj_model(fast):
    """The batched construction of the per-trial models is `models.trial_mj_model`."""
    plant, trials = fast["plant"], fast["trials"]
    ref = models.trial_mj_model(plant.mj_model, jax.tree_util.tree_map(lambda x: x[1], trials))
    got = mc.trial_mj_models(plant.mj_model, trials)[1]
    for name in models.TrialFields._fields:
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), atol=1e-6, err_msg=name)


def test_noise_from_numpy_generator(fast):
    trials, q_ik = fast["trials"], fast["q_ik"]
    loud = trials._replace(
        physics=trials.physics._replace(
            sigma_f=jnp.full_like(trials.physics.sigma_f, 0.5),
            sigma_tau=jnp.full_like(trials.physics.sigma_tau, 0.05),
        )
    )
    quiet = mc.LoopPlant(fast["plant"], trials, q_ik=q_ik)
    noisy = mc.LoopPlant(fast["plant"], loud, noise_seed=0, q_ik=q_ik)
    quiet.reset(0)
    noisy.reset(0)
    reading = lambda m: np.concatenate([m["f"], m["tau"]], -1)
    clean = reading(quiet.measure())
    err = np.stack([reading(noisy.measure()) for _ in range(400)]) - clean
    assert abs(err[..., :3].std() - 0.5) < 0.05
    assert abs(err[..., 3:].std() - 0.05) < 0.005
    assert np.abs(err.mean(0)).max() < 0.1


_SETTLED = ("translational", "rotational", "simultaneous")


@pytest.fixture(scope="module")
def settled():
    """{scenario: baselines and JAX rollout}: the default reset (200 settle steps),
    1 s; the scenarios' JAX rollouts in one mixed batch (one MJX compilation)."""
    runs = {name: _baselines(200, name, 1.0) for name in _SETTLED}
    plant = runs[_SETTLED[0]]["plant"]
    batch = [(runs[n]["scenario"], runs[n]["trials"]) for n in _SETTLED]
    out, _ = runner.run_scenarios(plant, ji.paper_gains(), batch, ji.Horizon(1.0))
    for name, (trace, finite) in zip(_SETTLED, out, strict=True):
        assert np.all(finite)
        runs[name]["jax"] = {k: np.asarray(v, np.float64) for k, v in trace._asdict().items()}
    return runs


@pytest.mark.slow
@pytest.mark.parametrize("scenario", _SETTLED)
def test_baselines_match_jax_with_settling(settled, scenario):
    """The default reset (200 settle steps) and the paper's three scenarios, 1 s."""
    run = settled[scenario]
    for baseline in ("batch", "loop"):
        _check_against_jax(run[baseline], run["jax"], run["scenario"])


def test_baselines_follow_the_plant_protocol(fast, monkeypatch):
    """Both MuJoCo-C plants are `Plant`s: state in, state out, host-side."""
    from jaxident.plants.base import Plant

    trials = fast["trials"]
    for plant in (fast["loop_plant"], fast["batch_plant"]):
        assert isinstance(plant, Plant), type(plant)
        assert (plant.dt, plant.n_joints, plant.n_sensors) == (fast["plant"].dt, 14, 1)
        state = plant.reset(0) if isinstance(plant, mc.LoopPlant) else plant.reset()
        q0 = plant.measure(state)["q"].copy()
        state = plant.step(state, np.zeros_like(q0))
        assert plant.measure(state)["q"].shape == q0.shape
        p_c, t, k = plant.truth(state)
        assert p_c.shape[-1] == t.shape[-1] == k.shape[-1] == 3
        # check_trials defers to the JAX plant's (its IK check compiles for ~40 s:
        # tests/test_mjx_plant.py runs it, slow); here only that it is asked.
        asked = []
        monkeypatch.setattr(plant, "jax_plant", type("P", (), {"check_trials": asked.append}))
        plant.check_trials(trials)
        assert asked == [trials]
