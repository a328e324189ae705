"""Checks of user-supplied configuration, run on concrete values before jitting.

Inside a jitted rollout a bad gain or a non-unit axis does not fail: it gives
NaNs or a silently wrong estimate many steps later. The runner and the CLI
call these checks first; each raises ``ValueError`` with a message that says
what to change. They read concrete arrays only: call them before `jax.jit`,
not from traced code (a traced input raises ``TypeError``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import jax
import numpy as np

from jaxident.physics import FIELDS as PHYSICS_FIELDS
from jaxident.physics import POSITIVE as PHYSICS_POSITIVE
from jaxident.types import Gains, TrialParams

# How far a direction may be from unit length before it is rejected: float32
# sampling and renormalisation stay far below it.
UNIT_TOL = 1e-4
# Orthonormality tolerance of the grasp rotations, ‖RᵀR − I‖_max.
ROTATION_TOL = 1e-4
# t and k closer than this angle [rad] to collinear leave n = t × k undefined.
MIN_TK_ANGLE = 1e-3

# Gains that must be strictly positive, and why.
_POSITIVE = {
    "gamma_t": "adaptation gain of t̂, eq. (16); which DOF is estimated is set by the scenario",
    "gamma_k": "adaptation gain of k̂, eq. (18); which DOF is estimated is set by the scenario",
    "alpha_f": "proportional force gain, eq. (15): it stabilises the contact",
    "alpha_tau": "proportional torque gain, eq. (17): it stabilises the contact",
    "damping": "damping λ of the least squares: λ = 0 is singular where J_E loses rank",
}
# Gains that may be zero, where zero switches a term off.
_NONNEGATIVE = {
    "beta_f": "integral force gain, eq. (15); 0 disables the integral action",
    "beta_tau": "integral torque gain, eq. (17); 0 disables the integral action",
    "null_gain": "null-space gain; 0 disables the joint-limit motion",
    "f_d": "desired contact force [N]; 0 commands no preload",
}


def _concrete(x, name: str) -> np.ndarray:
    if isinstance(x, jax.core.Tracer):
        raise TypeError(
            f"{name} is a traced value: run the jaxident.validation checks on concrete "
            "inputs before jax.jit / jax.vmap, not inside traced code"
        )
    return np.asarray(x, dtype=np.float64)


def _indices(mask: np.ndarray, limit: int = 10) -> str:
    idx = np.flatnonzero(mask).tolist()
    shown = ", ".join(map(str, idx[:limit]))
    return shown + (f", … ({len(idx)} in all)" if len(idx) > limit else "")


def check_gains(gains: Gains) -> None:
    """Raise ``ValueError`` unless every gain is admissible.

    Requirements: every entry finite; γ_t, γ_k, α_f, α_τ, λ (damping) > 0;
    β_f, β_τ, null_gain, f_d ≥ 0 (0 switches the term off); Q and R
    symmetric positive definite of shape (3, 3); the ECTS linking number α in
    [0, 1]. Leading batch axes (a batch of gain sets) are allowed and every
    member is checked.
    """
    values = {name: _concrete(getattr(gains, name), f"gains.{name}") for name in Gains._fields}
    for name, v in values.items():
        if not np.all(np.isfinite(v)):
            raise ValueError(f"gains.{name} must be finite, got {v}; replace the NaN/inf entry")
    for name, why in _POSITIVE.items():
        v = values[name]
        if not np.all(v > 0):
            raise ValueError(f"gains.{name} must be > 0 ({why}), got {v}")
    for name, why in _NONNEGATIVE.items():
        v = values[name]
        if not np.all(v >= 0):
            raise ValueError(f"gains.{name} must be >= 0 ({why}), got {v}")
    alpha = values["alpha"]
    if not np.all((alpha >= 0) & (alpha <= 1)):
        raise ValueError(
            f"gains.alpha (ECTS linking number, eq. (10)) must lie in [0, 1], got {alpha}"
        )
    for name, role in (("Q", "observation"), ("R", "process")):
        M = values[name]
        if M.shape[-2:] != (3, 3):
            raise ValueError(
                f"gains.{name} ({role}-noise covariance) must have shape (3, 3) "
                f"(one sensor's block), got {M.shape}"
            )
        scale = max(float(np.max(np.abs(M))), 1e-300)
        if not np.allclose(M, np.swapaxes(M, -1, -2), rtol=0.0, atol=1e-9 * scale):
            raise ValueError(
                f"gains.{name} ({role}-noise covariance) must be symmetric; "
                f"use ({name} + {name}.T) / 2"
            )
        eig_min = float(np.min(np.linalg.eigvalsh(M)))
        if not eig_min > 0:
            raise ValueError(
                f"gains.{name} ({role}-noise covariance) must be positive definite, its "
                f"smallest eigenvalue is {eig_min:g}; add a positive multiple of the identity "
                f"or parameterise it as L Lᵀ + εI"
            )


def _check_unit(name: str, v: np.ndarray) -> None:
    norm = np.linalg.norm(v, axis=-1)
    bad_finite = ~np.all(np.isfinite(v), axis=-1)
    if np.any(bad_finite):
        raise ValueError(f"{name} must be finite; trials {_indices(bad_finite)} are not")
    zero = norm < UNIT_TOL
    if np.any(zero):
        raise ValueError(
            f"{name} is a zero vector in trials {_indices(zero)}: a direction needs a unit "
            "vector; give it a direction and normalise it (v / ‖v‖)"
        )
    off = np.abs(norm - 1.0) > UNIT_TOL
    if np.any(off):
        i = int(np.flatnonzero(off)[0])
        raise ValueError(
            f"{name} must be a unit vector (within {UNIT_TOL:g}); trials {_indices(off)} are "
            f"not (trial {i} has norm {norm[i]:.6g}); normalise it (v / ‖v‖)"
        )


def _check_rotation(name: str, R: np.ndarray) -> None:
    if not np.all(np.isfinite(R)):
        bad = ~np.all(np.isfinite(R), axis=(-2, -1))
        raise ValueError(f"{name} must be finite; trials {_indices(bad)} are not")
    err = np.max(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)), axis=(-2, -1))
    bad = (err > ROTATION_TOL) | (np.linalg.det(R) <= 0)
    if np.any(bad):
        raise ValueError(
            f"{name} must be a rotation matrix (orthonormal, det = +1); trials {_indices(bad)} "
            "are not; orthonormalise it (e.g. the polar factor U Vᵀ of its SVD)"
        )


def check_trials(trials: TrialParams) -> None:
    """Raise ``ValueError`` unless a batch of trials is well formed.

    Requirements: every array has the same leading batch size n (p_e2 (n, 3),
    R_e2, R_e1 (n, 3, 3), the axes and offsets (n, 3), sensor_bias (n, 2, 6),
    key (n, 2)); everything finite; t_e2, k_e2, t_hat_e2, k_hat_e2 unit
    vectors within ``UNIT_TOL``; t and k not collinear (Remark 2); the
    initial estimate errors ∠(t, t̂) and ∠(k, k̂) below π/2 (the convergence
    condition of Sec. IV-C); the priors pc_std0 and sensor_std positive,
    angle_bound0 in (0, π]; R_e2 and R_e1 rotations; every physics field
    (n,), finite, >= 0 (the stiffnesses > 0). Messages name the trial
    indices that fail.
    """
    arrays = {
        "p_e2": (trials.p_e2, (3,)),
        "R_e2": (trials.R_e2, (3, 3)),
        "R_e1": (trials.R_e1, (3, 3)),
        "obj.r1_e1": (trials.obj.r1_e1, (3,)),
        "obj.r2_e2": (trials.obj.r2_e2, (3,)),
        "obj.t_e2": (trials.obj.t_e2, (3,)),
        "obj.k_e2": (trials.obj.k_e2, (3,)),
        "init.t_hat_e2": (trials.init.t_hat_e2, (3,)),
        "init.k_hat_e2": (trials.init.k_hat_e2, (3,)),
        "init.pc_std0": (trials.init.pc_std0, ()),
        "init.angle_bound0": (trials.init.angle_bound0, ()),
        "init.sensor_std": (trials.init.sensor_std, (2,)),
        "sensor_bias": (trials.sensor_bias, (2, 6)),
    }
    key_shape = np.shape(trials.key)
    if isinstance(trials.key, jax.core.Tracer):
        raise TypeError("trials is traced: run check_trials before jax.jit / jax.vmap")
    if len(np.shape(trials.p_e2)) != 2:
        raise ValueError(
            f"trials need a leading batch axis: p_e2 must have shape (n, 3), got "
            f"{np.shape(trials.p_e2)}; use sample_trials(seed, n) or add the axis with "
            "jax.tree.map(lambda x: x[None], trial)"
        )
    n = np.shape(trials.p_e2)[0]
    vals = {}
    for name, (x, tail) in arrays.items():
        v = _concrete(x, f"trials.{name}")
        if v.shape != (n, *tail):
            raise ValueError(
                f"trials.{name} must have shape {(n, *tail)} (batch of {n} trials), got "
                f"{v.shape}; every field needs the same leading batch axis"
            )
        vals[name] = v
    if key_shape[:1] != (n,):
        raise ValueError(f"trials.key must have leading batch axis {n}, got shape {key_shape}")
    for name in PHYSICS_FIELDS:
        v = _concrete(getattr(trials.physics, name), f"trials.physics.{name}")
        if v.shape != (n,):
            raise ValueError(
                f"trials.physics.{name} must have shape ({n},) (batch of {n} trials), got "
                f"{v.shape}; every field needs the same leading batch axis"
            )
        positive = name in PHYSICS_POSITIVE
        bad = ~np.isfinite(v) | ((v <= 0) if positive else (v < 0))
        if np.any(bad):
            raise ValueError(
                f"trials.physics.{name} must be finite and {'> 0' if positive else '>= 0'}; "
                f"trials {_indices(bad)} are not; draw the trials from a valid "
                "jaxident.physics.PhysicsRanges"
            )
    for name in ("p_e2", "obj.r1_e1", "obj.r2_e2", "sensor_bias"):
        v = vals[name]
        bad = ~np.all(np.isfinite(v.reshape(n, -1)), axis=-1)
        if np.any(bad):
            raise ValueError(f"trials.{name} must be finite; trials {_indices(bad)} are not")
    for name in ("obj.t_e2", "obj.k_e2", "init.t_hat_e2", "init.k_hat_e2"):
        _check_unit(f"trials.{name}", vals[name])
    # The controller's priors and datasheet (docs/ALGORITHM.md §2.9).
    for name, what in (
        ("init.pc_std0", "a positive length in m"),
        ("init.sensor_std", "positive noise levels (force in N, torque in N m)"),
    ):
        v = vals[name].reshape(n, -1)
        bad = ~np.all(np.isfinite(v) & (v > 0), axis=-1)
        if np.any(bad):
            raise ValueError(f"trials.{name} must be {what}; trials {_indices(bad)} are not")
    b0 = vals["init.angle_bound0"]
    bad = ~(np.isfinite(b0) & (b0 > 0) & (b0 <= math.pi))
    if np.any(bad):
        raise ValueError(
            f"trials.init.angle_bound0 must be an angle in (0, π] rad; trials {_indices(bad)} "
            "are not"
        )
    _check_rotation("trials.R_e2", vals["R_e2"])
    _check_rotation("trials.R_e1", vals["R_e1"])

    t, k = vals["obj.t_e2"], vals["obj.k_e2"]
    sin_tk = np.linalg.norm(np.cross(t, k), axis=-1)
    collinear = sin_tk < math.sin(MIN_TK_ANGLE)
    if np.any(collinear):
        raise ValueError(
            f"t_e2 and k_e2 must not be collinear (Remark 2: the C-frame needs n = t × k); "
            f"trials {_indices(collinear)} have them within {MIN_TK_ANGLE:g} rad"
        )
    for axis, est in (("t", "init.t_hat_e2"), ("k", "init.k_hat_e2")):
        true = vals[f"obj.{axis}_e2"]
        ang = np.arctan2(
            np.linalg.norm(np.cross(true, vals[est]), axis=-1), np.sum(true * vals[est], -1)
        )
        bad = ang >= math.pi / 2
        if np.any(bad):
            raise ValueError(
                f"the initial error ∠({axis}, {axis}̂) must be below π/2 (the convergence "
                f"condition of the adaptive law); trials {_indices(bad)} start at "
                f"{np.round(ang[bad][:10], 3).tolist()} rad; flip or re-draw {est}"
            )


def check_rates(dt: float, horizon_s: float, record_hz: float) -> None:
    """Raise ``ValueError`` unless the control period, horizon and record rate agree.

    Requirements: all three positive and finite; the control rate 1/dt a
    whole multiple of ``record_hz`` (so ``record_hz`` ≤ 1/dt); the horizon a
    whole number (≥ 1) of recording periods.
    """
    for name, v, unit in (
        ("dt", dt, "s"),
        ("horizon", horizon_s, "s"),
        ("record rate", record_hz, "Hz"),
    ):
        _concrete(v, name)
        if not (math.isfinite(float(v)) and float(v) > 0):
            raise ValueError(f"{name} must be positive and finite, got {v} {unit}")
    dt, horizon_s, record_hz = float(dt), float(horizon_s), float(record_hz)
    if record_hz * dt > 1.0 + 1e-9:
        raise ValueError(
            f"the record rate {record_hz:g} Hz exceeds the control rate {1 / dt:g} Hz; "
            f"record at most once per control step"
        )
    per = round(1.0 / (dt * record_hz))
    if per < 1 or not math.isclose(per * dt * record_hz, 1.0, rel_tol=1e-6):
        raise ValueError(
            f"the control rate {1 / dt:g} Hz must be a whole multiple of the record rate "
            f"{record_hz:g} Hz; choose a record rate that divides it"
        )
    n = horizon_s * record_hz
    if round(n) < 1:
        raise ValueError(
            f"the horizon {horizon_s:g} s is shorter than one recording period "
            f"({1 / record_hz:g} s); lengthen it or record faster"
        )
    if not math.isclose(n, round(n), rel_tol=0.0, abs_tol=1e-6 * max(1.0, n)):
        raise ValueError(
            f"the horizon {horizon_s:g} s must be a whole number of recording periods "
            f"({1 / record_hz:g} s); use {round(n) / record_hz:g} s"
        )


def nonfinite_trials(all_finite_flags: Sequence[bool]) -> list[int]:
    """Indices of the trials whose flag (e.g. from `rollout.all_finite`) is False."""
    if isinstance(all_finite_flags, jax.core.Tracer):
        raise TypeError("nonfinite_trials needs concrete flags, not traced values")
    flags = np.asarray(all_finite_flags)
    if flags.ndim != 1:
        raise ValueError(f"expected one flag per trial (a 1-D array), got shape {flags.shape}")
    return np.flatnonzero(~flags.astype(bool)).tolist()


__all__ = [
    "MIN_TK_ANGLE",
    "ROTATION_TOL",
    "UNIT_TOL",
    "check_gains",
    "check_rates",
    "check_trials",
    "nonfinite_trials",
]
