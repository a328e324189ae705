"""Loop variants (docs/ALGORITHM.md §2.5–2.6): the safe ECTS step, the force limit, the flags."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxident as ji
from jaxident import controller, ects, runner
from jaxident.cli import options
from jaxident.plants.analytic import AnalyticPlant
from jaxident.plants.factory import default_limit_stop, plant_scenario
from jaxident.scenarios import DEFAULT_LOOP, LOOPS, ScenarioData

_TOL_LINALG = 1e-9  # float64 against NumPy
_TOL_F32 = 1e-4  # float32 step against its float64 value [rad/s]


def _jacobian(seed: int, sigma_min: float, n: int = 14) -> np.ndarray:
    """A 12 × n Jacobian with singular values 1 … 0.2 and a smallest one of sigma_min."""
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.normal(size=(12, 12)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    S = np.zeros((12, n))
    sv = np.linspace(1.0, 0.2, 12)
    sv[-1] = sigma_min
    S[:, :12] = np.diag(sv)
    return U @ S @ V.T


def _dls_reference(J, v, lam, xi, eps, w=None):
    """W Jᵀ (J W Jᵀ + λI)⁻¹ v + ξ − Jᵀ (J Jᵀ + εI)⁻¹ J ξ in NumPy (float64)."""
    W = np.eye(J.shape[1]) if w is None else np.diag(w)
    task = W @ J.T @ np.linalg.solve(J @ W @ J.T + lam * np.eye(12), v)
    return task + xi - J.T @ np.linalg.solve(J @ J.T + eps * np.eye(12), J @ xi)


@pytest.mark.parametrize("seed", range(3))
def test_weighted_dls_step_matches_numpy(seed, x64):
    rng = np.random.default_rng(seed)
    J = _jacobian(seed, 0.05)
    v, xi = rng.normal(size=12), rng.normal(size=14)
    w = rng.uniform(1e-3, 1.0, 14)
    got = ects.dls_step(jnp.asarray(J), jnp.asarray(v), 1e-4, jnp.asarray(xi), 1e-4, jnp.asarray(w))
    np.testing.assert_allclose(got, _dls_reference(J, v, 1e-4, xi, 1e-4, w), atol=_TOL_LINALG)


def test_unit_weights_give_the_unweighted_step_exactly():
    J = jnp.asarray(_jacobian(0, 0.1), jnp.float32)
    v = jnp.linspace(-0.1, 0.1, 12, dtype=jnp.float32)
    xi = jnp.linspace(0.05, -0.05, 14, dtype=jnp.float32)
    plain = ects.dls_step(J, v, jnp.float32(1e-4), xi, 1e-4)
    weighted = ects.dls_step(J, v, jnp.float32(1e-4), xi, 1e-4, jnp.ones(14, jnp.float32))
    np.testing.assert_array_equal(plain, weighted)


def test_float32_projector_needs_the_safe_regularisation():
    """At σ_min = 1e-4 the paper's ε = 1e-9 is below float32's resolution: q̇ explodes."""
    rng = np.random.default_rng(0)
    J = _jacobian(1, 1e-4)
    v, xi = 0.1 * rng.normal(size=12), 0.1 * rng.normal(size=14)
    f32 = lambda x: jnp.asarray(x, jnp.float32)

    def step(eps):
        return np.asarray(ects.dls_step(f32(J), f32(v), jnp.float32(1e-4), f32(xi), eps))

    safe, paper = step(LOOPS["safe"]["null_eps"]), step(LOOPS["paper"]["null_eps"])
    np.testing.assert_allclose(safe, _dls_reference(J, v, 1e-4, xi, 1e-4), atol=_TOL_F32)
    assert np.abs(paper).max() > 100 * np.abs(safe).max()  # the failure this fixes


def test_limit_weights():
    lo = jnp.asarray([-1.0, -1.0, -1.0, -jnp.inf])
    hi = jnp.asarray([1.0, 1.0, 1.0, jnp.inf])
    q = jnp.asarray([0.0, 0.85, 1.0, 5.0])  # middle, inside the last 10 %, at the limit, free
    w = np.asarray(ects.limit_weights(q, lo, hi, 0.1))
    assert w[0] == 1.0 and w[3] == 1.0
    assert 1e-3 < w[1] < 1.0
    assert w[2] == pytest.approx(1e-3)
    g = jax.grad(lambda q: ects.limit_weights(q, lo, hi, 0.1).sum())(q)
    assert np.all(np.isfinite(g))


def test_force_limit_scale():
    f = lambda n: jnp.asarray([[n, 0.0, 0.0]])
    scale = lambda n, limit=20.0: float(controller.force_limit_scale(f(n), limit))
    assert scale(0.0) == 1.0 and scale(11.9) == 1.0
    assert scale(18.0) == 0.0 and scale(40.0) == 0.0
    assert 0.0 < scale(15.0) < 1.0
    assert scale(13.0) > scale(15.0) > scale(17.0)
    assert scale(1e6, jnp.inf) == 1.0
    g = jax.grad(lambda n: controller.force_limit_scale(f(n), 20.0))(15.0)
    assert np.isfinite(g) and g < 0


def _limit_stop_reference(qdot_ff, q, lo, hi, width):
    """NumPy: the smallest smoothstep over the joints driven towards their nearer limit."""
    stop = controller.LIMIT_STOP_MARGIN
    out = 1.0
    for qd, x, a, b in zip(qdot_ff, q, lo, hi, strict=True):
        if not (np.isfinite(a) and np.isfinite(b)):
            continue
        margin = min(x - a, b - x) / (b - a)
        toward = qd > 0 if x > 0.5 * (a + b) else qd < 0
        if toward:
            u = np.clip((margin - stop) / (width - stop), 0.0, 1.0)
            out = min(out, u * u * (3.0 - 2.0 * u))
    return out


def test_limit_stop_scale_slows_only_motion_towards_a_near_limit():
    lo = np.array([-1.0, -1.0, -np.inf, 0.0])
    hi = np.array([1.0, 1.0, np.inf, 2.0])
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform(-1.0, 1.0, 4) * np.array([1.0, 1.0, 5.0, 1.0]) + np.array([0, 0, 0, 1.0])
        qd = rng.normal(size=4)
        got = float(controller.limit_stop_scale(jnp.asarray(qd), q, lo, hi, 0.05))
        np.testing.assert_allclose(got, _limit_stop_reference(qd, q, lo, hi, 0.05), atol=1e-6)
    scale = lambda x, qd, width=0.05: float(
        controller.limit_stop_scale(
            jnp.asarray([qd, 0.0]), jnp.asarray([x, 0.0]), lo[:2], hi[:2], width
        )
    )
    assert scale(0.5, 1.0) == 1.0  # 25 % of the range from the limit
    assert scale(0.97, 1.0) < 1.0 and scale(0.99, 1.0) == 0.0  # within 1.5 %, at 0.5 %
    assert scale(0.99, -1.0) == 1.0  # moving away from the limit
    assert scale(0.99, 1.0, 0.0) == 1.0  # width 0: off
    g = jax.grad(lambda x: controller.limit_stop_scale(jnp.ones(1), x[None], lo[:1], hi[:1], 0.05))
    assert np.isfinite(g(0.95)) and g(0.95) < 0


def test_limit_stop_is_off_by_default_and_checked():
    sc = ji.get_scenario("rotational")
    assert sc.limit_stop is None
    assert ScenarioData.stack([sc, sc], [1, 1]).limit_stop is None  # nothing compiled
    on = sc.with_limit_stop(0.05)
    np.testing.assert_allclose(ScenarioData.stack([sc, on], [1, 2]).limit_stop, [0, 0.05, 0.05])
    with pytest.raises(ValueError, match=r"fraction of the joint range in \(0, 0.5\)"):
        sc.with_limit_stop(0.7)


def test_limit_stop_default_is_the_plants_and_off_with_the_papers_loop():
    """What ``--limit-stop`` runs unless told: on where the plant has joint limits."""
    assert default_limit_stop("mjx", "safe") == default_limit_stop("mjx", "robust") == 0.05
    assert default_limit_stop("mjx", "paper") is None  # the paper's loop stays the paper's
    assert default_limit_stop("analytic", "safe") is None  # no joint limits there
    assert options.resolve_limit_stop(None, "mjx", "safe") == 0.05
    assert options.resolve_limit_stop("off", "mjx", "safe") is None
    assert options.resolve_limit_stop(0.1, "analytic", "paper") == 0.1
    with pytest.raises(ValueError, match="unknown plant 'pr2'; choose one of analytic, mjx"):
        default_limit_stop("pr2", "safe")


def test_plant_scenario_is_what_the_commands_run_on_that_plant():
    """`plant_scenario`: the loop, and the plant's observation model and slow-down."""
    mjx = plant_scenario("mjx", "rotational")
    assert (mjx.loop, mjx.observation, mjx.limit_stop) == (DEFAULT_LOOP, "robust", 0.05)
    paper = plant_scenario("mjx", "simultaneous", "paper", max_force=20.0)
    assert (paper.observation, paper.limit_stop, paper.max_force) == ("robust", None, 20.0)
    assert paper == ji.get_scenario("simultaneous").with_loop("paper", 20.0).with_observation(
        "robust"
    )
    assert plant_scenario("analytic", "translational") == ji.get_scenario("translational")
    with pytest.raises(ValueError, match="unknown plant 'pr2'"):
        plant_scenario("pr2", "rotational")
    with pytest.raises(ValueError, match="unknown loop 'fast'"):
        plant_scenario("mjx", "rotational", "fast")


@pytest.mark.slow  # two rollout compilations (~65 s)
def test_limit_stop_leaves_a_plant_without_joint_limits_unchanged():
    """The analytic plant's joints are unlimited: the slow-down never acts."""
    sc = ji.get_scenario("simultaneous")
    trials = ji.sample_trials(0, 2)
    off, _, _ = runner.run(AnalyticPlant(), ji.paper_gains(), trials, sc, ji.Horizon(2.0))
    on, _, _ = runner.run(
        AnalyticPlant(), ji.paper_gains(), trials, sc.with_limit_stop(0.05), ji.Horizon(2.0)
    )
    for name in ("theta_t", "theta_k", "pc_error"):
        np.testing.assert_allclose(getattr(on, name), getattr(off, name), rtol=0, atol=1e-6)


def test_with_loop_checks_its_arguments():
    sc = ji.get_scenario("rotational")
    with pytest.raises(ValueError, match="unknown loop 'fast'; choose from paper, safe, robust"):
        sc.with_loop("fast")
    with pytest.raises(ValueError, match="max_force must be a positive force"):
        sc.with_loop("safe", max_force=0.0)
    assert sc.with_loop("paper").limit_width is None
    assert sc.with_loop("robust", max_force=20.0).max_force == 20.0
    assert sc == sc.with_loop("safe")  # the default scenarios are the safe loop


@pytest.mark.parametrize(
    "loop", [("paper", None), ("safe", None), ("robust", 4.0), ("tracking", None)]
)
def test_loop_flags_as_data_match_static_flags(loop):
    """One control step with the flags as per-trial data (mixed batches) equals the static one."""
    plant, gains = AnalyticPlant(), ji.paper_gains()
    sc = ji.get_scenario("rotational").with_loop(*loop)
    trials = ji.sample_trials(3, 3, estimate_t=False, estimate_k=True)

    def inputs(trial):
        meas = plant.measure(plant.reset(trial))
        # A 3 N push, so a 4 N limit is inside its ramp (0.6 … 0.9 of the limit).
        meas = meas._replace(f=meas.f + jnp.asarray([3.0, 0.0, 0.0]))
        return controller.init(meas, trial.init), meas

    state, meas = jax.vmap(inputs)(trials)
    data = ScenarioData.stack([sc], [3])
    static = jax.vmap(lambda s, m: controller.step(gains, s, m, sc, plant.dt))(state, meas)
    as_data = jax.vmap(lambda s, m, d: controller.step(gains, s, m, d, plant.dt))(state, meas, data)
    leaves = zip(jax.tree_util.tree_leaves(static), jax.tree_util.tree_leaves(as_data), strict=True)
    for a, b in leaves:
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)
    if loop[1] is not None:
        scale = controller.force_limit_scale(meas.f[0], loop[1])
        assert 0.0 < float(scale) < 1.0  # the limit acts in this step


@pytest.mark.slow
def test_max_force_bounds_the_analytic_plant():
    """--max-force 20 on the rotation that pushes hardest: no trial above 22 N."""
    plant, gains, horizon = AnalyticPlant(), ji.paper_gains(), ji.Horizon(12.0)
    trials = ji.sample_trials(0, 8, estimate_t=False, estimate_k=True)
    sc = dataclasses.replace(ji.get_scenario("rotational"), w_amp=0.3)  # faster: more force
    free, _, _ = runner.run(plant, gains, trials, sc, horizon)
    limited, finite, _ = runner.run(plant, gains, trials, sc.with_loop("safe", 20.0), horizon)
    assert free.force_peak.max() > 25.0  # the limit has something to do
    assert finite.all() and limited.force_peak.max() <= 22.0


_START = 0.15  # initial angle error [rad]
_PAPER_BAR_T = 0.05  # the paper's simultaneous θ_t at 25 s (Fig. 6)


@pytest.mark.slow
def test_decoupled_excitation_removes_the_t_bias():
    """Simultaneous run, analytic plant, 30 s (§2.7): with the paper's common
    frequency of v_d and ω_d the disturbance (19) drives θ_t above its start in
    most trials; with ω_d at twice v_d's frequency every trial ends below its
    start and the mean meets the paper's value."""
    plant, gains, horizon = AnalyticPlant(), ji.paper_gains(), ji.Horizon(30.0, 10.0)
    trials = ji.sample_trials(3, 12, initial_error=_START, estimate_t=True, estimate_k=True)
    sc = ji.get_scenario("simultaneous")
    end = {}
    for loop in ("paper", "safe"):
        trace, finite, _ = runner.run(plant, gains, trials, sc.with_loop(loop), horizon)
        assert finite.all()
        end[loop] = np.asarray(trace.theta_t)[:, -1]
    assert np.mean(end["paper"] > _START) > 0.5, end["paper"]
    assert (end["safe"] < _START).all() and end["safe"].mean() <= _PAPER_BAR_T, end["safe"]
