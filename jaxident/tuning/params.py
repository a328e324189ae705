"""Unconstrained coordinates of the tunable gains (docs/TUNING.md).

Positive gains are tuned as their logarithm, the SPD covariances Q and R
(eqs. (12)–(13)) through a row-scaled Cholesky factor, and the ECTS linking
number α ∈ [0, 1] (eq. (10)) as its logit, so the optimiser cannot leave the
valid sets.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxident.types import Gains

Array = jax.Array

POSITIVE = ("gamma_t", "gamma_k", "alpha_f", "beta_f", "alpha_tau", "beta_tau")
COVARIANCES = ("Q", "R")
TUNABLE = POSITIVE + COVARIANCES + ("alpha",)
# α is left out by default: on the analytic plant its gradient is zero (a
# change of α adds a common rigid motion of both arms, which nothing measured
# in {h_e2} sees; docs/TUNING.md). Gains a scenario does not use (γ_k, α_τ,
# β_τ when only translating) get a zero gradient and Adam leaves them alone.
DEFAULT_FREE = POSITIVE + COVARIANCES

_LOWER = np.tril_indices(3, -1)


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
    return jnp.concatenate([jnp.log(d), M[_LOWER]])


def unconstrained_to_spd(u: Array) -> Array:
    """Inverse of `spd_to_unconstrained`: S = L Lᵀ, L = diag(e^l)(I + M), M strictly lower."""
    d = jnp.exp(u[:3])
    M = jnp.zeros((3, 3), u.dtype).at[_LOWER].set(u[3:])
    L = d[:, None] * (jnp.eye(3, dtype=u.dtype) + M)
    return L @ L.T


def to_unconstrained(gains: Gains, free: Sequence[str]) -> dict[str, Array]:
    """The free gains in unconstrained coordinates: log, Cholesky (see above), logit."""
    u = {}
    for name in free:
        x = getattr(gains, name)
        if name in POSITIVE:
            u[name] = jnp.log(x)
        elif name in COVARIANCES:
            u[name] = spd_to_unconstrained(x)
        else:  # alpha ∈ [0, 1]; the endpoints map to ±inf
            u[name] = jnp.log(x) - jnp.log1p(-x)
    return u


def from_unconstrained(u: dict[str, Array], fixed: Gains) -> Gains:
    """Gains with the entries of ``u`` mapped back to their valid sets, the rest from ``fixed``."""
    new = {}
    for name, v in u.items():
        if name in POSITIVE:
            new[name] = jnp.exp(v)
        elif name in COVARIANCES:
            new[name] = unconstrained_to_spd(v)
        elif name == "alpha":
            new[name] = jax.nn.sigmoid(v)
        else:
            raise ValueError(f"unknown parameter {name!r}; valid names: {', '.join(TUNABLE)}")
    return fixed._replace(**new)
