"""Unconstrained coordinates of the tunable gains and reference motion (docs/TUNING.md).

Positive gains are tuned as their logarithm, the SPD covariances Q and R
(eqs. (12)–(13)) through a row-scaled Cholesky factor, and the ECTS linking
number α ∈ [0, 1] (eq. (10)) as its logit, so the optimiser cannot leave the
valid sets. The reference motion (the amplitudes and frequency of the
sinusoids v_d and ω_d of eqs. (14), (17), and the ratio of ω_d's frequency
to v_d's, docs/ALGORITHM.md §2.7) is not a gain but a field of the
`Scenario`; it is tunable the same way (logarithm) for excitation design
(docs/STUDIES.md §5).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp

from jaxident.types import Gains

Array = jax.Array

POSITIVE = ("gamma_t", "gamma_k", "alpha_f", "beta_f", "alpha_tau", "beta_tau")
COVARIANCES = ("Q", "R")
GAINS = POSITIVE + COVARIANCES + ("alpha",)
# Fields of the `Scenario`, all positive: v_d = v_amp sin(2π f t) and
# ω_d = w_amp sin(2π f w_freq_ratio t) (the ratio acts only when both DOF run).
REFERENCE = ("v_amp", "w_amp", "freq_hz", "w_freq_ratio")
TUNABLE = GAINS + REFERENCE
# α is left out by default: on the analytic plant its gradient is zero (a
# change of α adds a common rigid motion of both arms, which nothing measured
# in {h_e2} sees; docs/TUNING.md). Gains a scenario does not use (γ_k, α_τ,
# β_τ when only translating) get a zero gradient and Adam leaves them alone.
DEFAULT_FREE = POSITIVE + COVARIANCES

# The strictly lower entries of a 3×3 matrix, in the order of np.tril_indices(3, -1).
# Static Python ints, not a NumPy index array: under JAX 0.10 such an index,
# once used in float32 code, kept its int32 width inside a later
# `jax.enable_x64` block and failed there (tests/test_tuning.py).
_LOWER = ((1, 0), (2, 0), (2, 1))


def parse_free(text: str | Sequence[str] | None) -> tuple[str, ...]:
    """The free parameters from ``"gamma_t,Q"`` (or a sequence); None: the default set.

    Raises:
      ValueError: for an unknown or repeated name; the message lists the valid names.
    """
    if text is None:
        return DEFAULT_FREE
    names = [n.strip() for n in text.split(",")] if isinstance(text, str) else list(text)
    names = [n for n in names if n]
    if not names:
        raise ValueError(f"no free parameters given; valid names: {', '.join(TUNABLE)}")
    unknown = [n for n in names if n not in TUNABLE]
    if unknown:
        raise ValueError(
            f"unknown free parameter(s) {', '.join(unknown)}; valid names: {', '.join(TUNABLE)}"
        )
    if len(set(names)) != len(names):
        raise ValueError(f"free parameters repeated in {names}")
    return tuple(n for n in TUNABLE if n in names)  # canonical order


def spd_to_unconstrained(S: Array) -> Array:
    """6 free numbers of an SPD 3×3 matrix: log of the Cholesky diagonal, then the
    strictly lower part of L / diag(L) (row-scaled, so it is dimensionless)."""
    L = jnp.linalg.cholesky(S)
    d = jnp.diagonal(L)
    M = L / d[:, None]
    return jnp.concatenate([jnp.log(d), jnp.stack([M[i, j] for i, j in _LOWER])])


def unconstrained_to_spd(u: Array) -> Array:
    """Inverse of `spd_to_unconstrained`: S = L Lᵀ, L = diag(e^l)(I + M), M strictly lower."""
    d = jnp.exp(u[:3])
    M = jnp.zeros((3, 3), u.dtype)
    for k, (i, j) in enumerate(_LOWER):
        M = M.at[i, j].set(u[3 + k])
    L = d[:, None] * (jnp.eye(3, dtype=u.dtype) + M)
    return L @ L.T


def reference_names(free: Sequence[str]) -> tuple[str, ...]:
    """The reference-motion parameters among ``free``."""
    return tuple(n for n in free if n in REFERENCE)


def to_unconstrained(gains: Gains, free: Sequence[str], scenario=None) -> dict[str, Array]:
    """The free parameters in unconstrained coordinates: log, Cholesky (see above), logit.

    Reference-motion parameters (`REFERENCE`) are read from ``scenario``.

    Raises:
      ValueError: for a reference parameter without a single ``scenario``.
    """
    u = {}
    for name in free:
        if name in REFERENCE:
            if scenario is None or isinstance(scenario, tuple):
                raise ValueError(
                    f"the reference parameter {name} needs one scenario to start from "
                    "(not --scenario all: the three experiments command different motions)"
                )
            u[name] = jnp.log(jnp.asarray(getattr(scenario, name), gains.alpha.dtype))
            continue
        x = getattr(gains, name)
        if name in POSITIVE:
            u[name] = jnp.log(x)
        elif name in COVARIANCES:
            u[name] = spd_to_unconstrained(x)
        else:  # alpha ∈ [0, 1]; the endpoints map to ±inf
            u[name] = jnp.log(x) - jnp.log1p(-x)
    return u


def from_unconstrained(u: dict[str, Array], fixed: Gains) -> Gains:
    """Gains with the entries of ``u`` mapped back to their valid sets, the rest from ``fixed``.

    Reference-motion entries are left out (`reference_from_unconstrained`).
    """
    new = {}
    for name, v in u.items():
        if name in REFERENCE:
            continue
        if name in POSITIVE:
            new[name] = jnp.exp(v)
        elif name in COVARIANCES:
            new[name] = unconstrained_to_spd(v)
        elif name == "alpha":
            new[name] = jax.nn.sigmoid(v)
        else:
            raise ValueError(f"unknown parameter {name!r}; valid names: {', '.join(TUNABLE)}")
    return fixed._replace(**new)


def reference_from_unconstrained(u: dict[str, Array], scenario):
    """``scenario`` with the reference-motion entries of ``u`` (exp of each) in place.

    Returns ``scenario`` itself when ``u`` has none. The values may be traced:
    the controller computes the references from them with array ops.
    """
    new = {name: jnp.exp(v) for name, v in u.items() if name in REFERENCE}
    if not new:
        return scenario
    if isinstance(scenario, tuple):
        raise ValueError(
            f"reference parameters {', '.join(new)} need a single scenario, not --scenario all"
        )
    return dataclasses.replace(scenario, **new)


def reference_values(u: dict, scenario) -> dict[str, float]:
    """The reference motion of ``scenario`` with ``u``'s entries, as plain floats."""
    sc = reference_from_unconstrained(u, scenario)
    return {name: float(getattr(sc, name)) for name in REFERENCE}
