"""Randomized trials drawn from a seed: objects, grasps, initial estimates, physics, noise.

Trial ``i`` of seed ``s`` depends only on ``(s, i)``, so a trial is the same
whichever batch it is drawn in. The physics (`jaxident.physics`) is drawn from
a key of its own, so widening its ranges changes nothing else of a trial.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxident import physics as _physics
from jaxident import uncertainty
from jaxident.geometry import rotate_towards, so3_exp, unit
from jaxident.physics import PhysicsRanges
from jaxident.scenarios import select
from jaxident.types import EstimatorInit, ObjectParams, TrialParams

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class TrialRanges:
    """Where randomized trials are drawn from (static configuration).

    Attributes:
      p_e2: nominal surface end-effector position [m].
      R_e2, R_e1: nominal end-effector orientations (3×3, row-major tuples).
      r1_e1, r2_e2: nominal grasp offsets to the joint in each end-effector
        frame [m]; each trial scales the length by U(1 − s, 1 + s) with
        s = ``offset_scale`` and tilts it by up to ``offset_tilt`` rad.
      pos_spread: half-width of the uniform box around p_e2 [m].
      rot_spread: maximum angle of the random rotation of each grasp [rad].
      k_e2: nominal rotation axis in {h_e2}, the normal of the surface the
        rod slides on; t is drawn uniformly in that surface's plane.
      k_tilt: k is tilted from its nominal by a uniform angle up to this
        [rad] in a random direction, so t and k are not orthogonal in
        general (Remark 2); the angle between them stays ≥ π/2 − k_tilt.
      bias_f, bias_tau: standard deviations of a constant sensor bias.
      physics: ranges of the per-trial physics (`jaxident.physics.PhysicsRanges`;
        default: the analytic plant's constants; ``MJXPlant.trial_ranges()``
        has the MJX plant's).
    """

    p_e2: tuple = (0.55, 0.15, 0.85)
    R_e2: tuple = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    R_e1: tuple = ((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0))
    r1_e1: tuple = (0.2, 0.0, 0.0)
    r2_e2: tuple = (0.0, -0.15, 0.0)
    offset_scale: float = 0.3
    offset_tilt: float = 0.4
    pos_spread: float = 0.05
    rot_spread: float = 0.2
    k_e2: tuple = (0.0, 0.0, 1.0)
    k_tilt: float = math.pi / 6
    bias_f: float = 0.0
    bias_tau: float = 0.0
    physics: PhysicsRanges = PhysicsRanges()

    def with_physics(self, **values) -> TrialRanges:
        """A copy whose physics ranges are changed (`PhysicsRanges.replace`): each value
        a ``(low, high)`` pair or a constant, e.g. ``with_physics(sigma_f=0.0)``."""
        return dataclasses.replace(self, physics=self.physics.replace(**values))


def _random_perpendicular(key, a: Array) -> Array:
    """A unit vector ⊥ a, uniformly distributed on that circle."""
    u = unit(jnp.cross(a, jax.random.normal(key, (3,), a.dtype)))
    return u


def _random_rotation(key, max_angle: float, dtype) -> Array:
    k1, k2 = jax.random.split(key)
    axis = unit(jax.random.normal(k1, (3,), dtype))
    ang = max_angle * jax.random.uniform(k2, (), dtype)
    return so3_exp(axis * ang)


def _tilted(key, v: Array, max_tilt: float, scale: float) -> Array:
    k1, k2, k3 = jax.random.split(key, 3)
    d = unit(v)
    ang = max_tilt * jax.random.uniform(k1, (), v.dtype)
    d = rotate_towards(d, _random_perpendicular(k2, d), ang)
    length = jnp.linalg.norm(v) * jax.random.uniform(k3, (), v.dtype, 1 - scale, 1 + scale)
    return d * length


def sample_trial(
    key: Array,
    ranges: TrialRanges,
    initial_error: float,
    estimate_t: bool,
    estimate_k: bool,
    dtype=jnp.float32,
    physics_bounds: tuple | None = None,
) -> TrialParams:
    """Draw one trial from its own key (see `sample_trials`).

    ``physics_bounds``: ``(low, high)`` arrays to draw the physics from instead
    of ``ranges.physics`` (`jaxident.physics.sample`).
    """
    ks = jax.random.split(key, 12)
    as_arr = lambda x: jnp.asarray(np.asarray(x), dtype)
    # The rod slides on a surface of normal k0 (t in its plane) and turns
    # about k, k0 tilted by up to k_tilt: then the grasp offset r2, which lies
    # along the surface, is mostly normal to k. (In rotation alone the joint
    # location along k is unobservable: every point of the axis moves alike.)
    k0 = unit(as_arr(ranges.k_e2))
    t = _random_perpendicular(ks[0], k0)
    tilt_k = ranges.k_tilt * jax.random.uniform(ks[1], (), dtype)
    k = rotate_towards(k0, _random_perpendicular(ks[2], k0), tilt_k)
    k = k * jnp.where(jax.random.bernoulli(ks[3]), 1.0, -1.0).astype(dtype)

    def tilt(kk, axis, on):
        if initial_error == 0.0:
            return axis
        tilted = lambda: rotate_towards(
            axis, _random_perpendicular(kk, axis), jnp.asarray(initial_error, dtype)
        )
        return select(on, tilted, lambda: axis)

    obj = ObjectParams(
        r1_e1=_tilted(ks[4], as_arr(ranges.r1_e1), ranges.offset_tilt, ranges.offset_scale),
        r2_e2=_tilted(ks[5], as_arr(ranges.r2_e2), ranges.offset_tilt, ranges.offset_scale),
        t_e2=t,
        k_e2=k,
    )
    p_e2 = as_arr(ranges.p_e2) + ranges.pos_spread * jax.random.uniform(ks[6], (3,), dtype, -1, 1)
    R_e2 = _random_rotation(ks[7], ranges.rot_spread, dtype) @ as_arr(ranges.R_e2)
    R_e1 = _random_rotation(ks[8], ranges.rot_spread, dtype) @ as_arr(ranges.R_e1)
    bias = jnp.concatenate(
        [
            ranges.bias_f * jax.random.normal(ks[9], (2, 3), dtype),
            ranges.bias_tau * jax.random.normal(ks[10], (2, 3), dtype),
        ],
        -1,
    )
    init = EstimatorInit(
        t_hat_e2=tilt(ks[11], t, estimate_t),
        k_hat_e2=tilt(jax.random.fold_in(ks[11], 1), k, estimate_k),
        pc_std0=jnp.asarray(uncertainty.PC_STD0_M, dtype),
        angle_bound0=jnp.asarray(uncertainty.ANGLE_BOUND0, dtype),
        sensor_std=jnp.asarray(uncertainty.SENSOR_STD, dtype),
    )
    # A key of its own (not one more split), so every other field stays as it was.
    bounds = ranges.physics if physics_bounds is None else physics_bounds
    phys = _physics.sample(jax.random.fold_in(key, 11), bounds, dtype)
    return TrialParams(obj, init, p_e2, R_e2, R_e1, bias, jax.random.fold_in(key, 7), phys)


def sample_trials(
    seed: int,
    n: int,
    ranges: TrialRanges = TrialRanges(),
    initial_error: float = 0.15,
    estimate_t: bool = True,
    estimate_k: bool = True,
    start: int = 0,
    dtype=jnp.float32,
) -> TrialParams:
    """A batch of trials ``start … start + n − 1`` of ``seed`` (leading axis n).

    Args:
      seed: integer seed; trial i uses ``fold_in(PRNGKey(seed), i)``.
      n: number of trials.
      ranges: where objects and grasps are drawn from.
      initial_error: angle [rad] of the initial t̂ and k̂ errors, each tilted
        in a uniformly random direction; must lie in [0, π/2).
      estimate_t, estimate_k: a DOF that is not estimated starts exact.
      start: index of the first trial (for chunked runs).
      dtype: floating dtype of the result.
    """
    if not (0.0 <= initial_error < math.pi / 2):
        raise ValueError(
            f"initial_error must be in [0, pi/2) rad (the convergence argument needs an "
            f"initial angle error below pi/2), got {initial_error}"
        )
    if n <= 0:
        raise ValueError(f"number of trials must be positive, got {n}")
    if not (0.0 <= ranges.k_tilt < math.pi / 2):
        raise ValueError("k_tilt must be in [0, pi/2): t and k must not be collinear")
    # The physics ranges are data of the sampler: one compilation serves them all.
    static = dataclasses.replace(ranges, physics=PhysicsRanges())
    draw = _sampler(static, float(initial_error), dtype)
    flags = jnp.asarray(bool(estimate_t)), jnp.asarray(bool(estimate_k))
    bounds = tuple(np.asarray(x, dtype) for x in (ranges.physics.low(), ranges.physics.high()))
    return draw(jax.random.PRNGKey(seed), jnp.arange(start, start + n), *flags, bounds)


@functools.lru_cache(maxsize=64)
def _sampler(ranges: TrialRanges, initial_error: float, dtype):
    """``jit(draw(base_key, indices, estimate_t, estimate_k, physics_bounds))``: one
    compilation per ranges (the flags and the physics bounds are data, so every
    scenario and physics shares it), not one per op."""

    def draw(base, indices, estimate_t, estimate_k, bounds):
        one = lambda i: sample_trial(
            jax.random.fold_in(base, i),
            ranges,
            initial_error,
            estimate_t,
            estimate_k,
            dtype,
            physics_bounds=bounds,
        )
        with jax.default_matmul_precision("highest"):  # no TF32 rotations on GPUs
            return jax.vmap(one)(indices)

    return jax.jit(draw)


def reachable_trials(plant, sample, n: int, max_rounds: int = 8):
    """``n`` trials the plant can run, unreachable ones replaced by fresh draws.

    Trials are drawn ``n`` at a time (indices 0…n−1, then n…2n−1, …, so one
    compiled check serves every round); the first ``n`` the plant accepts
    (`Plant.reachable`), in index order, are kept. Nothing unreachable is run
    silently: the indices of the replaced draws are returned for the report.
    Where every trial is reachable this is ``sample(0, n)`` unchanged.

    Args:
      plant: a `jaxident.plants.base.Plant`.
      sample: ``sample(start, count)`` → `TrialParams` of trials start…start+count−1,
        e.g. ``lambda s, c: sample_trials(seed, c, ranges, start=s)``.
      n: trials wanted.
      max_rounds: draws of ``n`` before giving up.

    Returns:
      (trials, rejected): the batch (leading axis n) and the sorted indices of
      the draws replaced.

    Raises:
      ValueError: fewer than ``n`` reachable trials in ``max_rounds × n`` draws
        (the trial ranges are too wide for this robot: narrow them, or move
        the nominal grasp).
    """
    blocks, rejected, kept = [], [], 0
    for r in range(max_rounds):
        tr = sample(r * n, n)
        ok = np.asarray(plant.reachable(tr), bool)
        rejected += [r * n + int(i) for i in np.nonzero(~ok)[0]]
        take = np.nonzero(ok)[0][: n - kept]
        if r == 0 and take.size == n:
            return tr, rejected
        blocks.append(jax.tree_util.tree_map(lambda x, t=take: x[t], tr))
        kept += take.size
        if kept == n:
            return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *blocks), rejected
    raise ValueError(
        f"only {kept} of {n} wanted trials are reachable by both arms after "
        f"{max_rounds * n} draws ({len(rejected)} rejected): narrow the trial ranges "
        f"(pos_spread, rot_spread, offset_scale) or move the nominal grasp"
    )


def checked_trials(plant, ranges: TrialRanges, scenario, seed: int, n: int, initial_error=0.15):
    """A scenario's ``n`` randomized trials, validated, unreachable draws replaced.

    Args:
      plant: a `jaxident.plants.base.Plant`; draws it cannot run (on the MJX
        plant: grasps the arms cannot reach) are replaced by the next draws
        of the seed (`reachable_trials`).
      ranges: where the trials are drawn from.
      scenario: a `jaxident.scenarios.Scenario`; a DOF it does not estimate
        starts exact.
      seed, n, initial_error: as for `sample_trials`.

    Returns:
      (trials, rejected): the batch and the indices of the replaced draws.

    Raises:
      ValueError: for invalid trials, or too few reachable ones, naming the fix.
    """
    from jaxident import validation

    def sample(start, count):
        trials = sample_trials(
            seed,
            count,
            ranges,
            initial_error,
            estimate_t=scenario.translate,
            estimate_k=scenario.rotate,
            start=start,
        )
        validation.check_trials(trials)
        return trials

    return reachable_trials(plant, sample, n)
