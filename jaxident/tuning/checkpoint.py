"""Tuning checkpoints: arrays in an ``.npz`` plus JSON, no pickled classes.

A run directory holds ``config.json`` (the `TuneConfig`) and
``checkpoint.npz``: the unconstrained parameters ``u/NAME`` and
``best_u/NAME`` (and ``avg_u/NAME``, the running sum behind
``--average-from``), the start gains ``fixed/FIELD``, the penalty limits
and references ``limits/FIELD``, the optimiser state as its flattened leaves
``opt_state/I``, and the rest of the loop state as a JSON string under
``state.json``. Arrays are stored by name, so a checkpoint written before a
field was added to `Gains` still loads (the missing gain comes from the run's
start gains); the optimiser state is restored into the tree structure of a
fresh ``optimizer.init``.

Runs of earlier versions wrote ``checkpoint.pkl`` (a pickle of the same
state); `load_state` still reads those, mapping the pickled `Gains` and
`Limits` onto names, and the next step rewrites the run in the new format.
"""

from __future__ import annotations

import io
import json
import os
import pickle
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxident.tuning.loss import Limits, LossConfig
from jaxident.types import Gains

CONFIG_FILE = "config.json"
CHECKPOINT_FILE = "checkpoint.npz"
LEGACY_CHECKPOINT_FILE = "checkpoint.pkl"
FORMAT = 1

# Field order of the pickled NamedTuples in LEGACY_CHECKPOINT_FILE (as written then).
_LEGACY_GAINS_FIELDS = (
    "gamma_t",
    "gamma_k",
    "alpha_f",
    "beta_f",
    "alpha_tau",
    "beta_tau",
    "Q",
    "R",
    "alpha",
    "f_d",
    "damping",
    "null_gain",
)
_LEGACY_LIMITS_FIELDS = ("force", "qdot")
_JSON_KEYS = ("step", "best_val", "bad_vals", "history", "stopped_early")


def to_numpy(tree):
    """A pytree with NumPy leaves (fetched from the device)."""
    return jax.tree_util.tree_map(np.asarray, jax.device_get(tree))


def to_jax(tree):
    """A pytree with JAX array leaves."""
    return jax.tree_util.tree_map(jnp.asarray, tree)


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def exists(out: Path) -> bool:
    """Whether ``out`` holds a checkpoint (either format)."""
    out = Path(out)
    return (out / CHECKPOINT_FILE).exists() or (out / LEGACY_CHECKPOINT_FILE).exists()


def write_config(out: Path, config: dict) -> None:
    """Write ``config.json`` (a `TuneConfig.to_json`)."""
    (Path(out) / CONFIG_FILE).write_text(json.dumps(config, indent=2))


def read_config(out: Path) -> dict:
    """The saved ``config.json`` of a run.

    Raises:
      ValueError: naming the file if it is missing or not valid JSON.
    """
    path = Path(out) / CONFIG_FILE
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(
            f"cannot resume from {out}: {path} is missing or unreadable ({e}); "
            "use another --out or remove the directory to start afresh"
        ) from None


# Settings a run saved before they existed had, implicitly: the paper's loop, no
# force limit (docs/ALGORITHM.md §2.5–2.6), the default physics (§3), the
# paper's observation model (§2.8), no joint-limit slow-down (§2.6), no
# averaged parameters.
LEGACY_DEFAULTS = {
    "loop": "paper",
    "max_force": None,
    "physics": "default",
    "observation": "paper",
    "limit_stop": None,
    "average_from": None,
}
# Loss settings a run recorded before they existed had, implicitly: the
# ``error`` objective, whose run leaves the tail-ratio settings at their
# defaults (as JSON: ``blocks`` a list).
_TAIL_RATIO_SETTINGS = ("blocks", "tail_target", "w_rms", "rms_window", "w_hold", "hold_slack")
LEGACY_LOSS_DEFAULTS = {
    "penalties": "batch",
    "w_cvar": 0.0,
    "cvar": 0.05,
    "objective": "error",
    **json.loads(json.dumps({k: getattr(LossConfig(), k) for k in _TAIL_RATIO_SETTINGS})),
}


def check_resume_config(saved: dict, cfg) -> None:
    """Refuse to resume a run made with other settings.

    ``steps`` may change, and so may ``checkpoint`` (it changes how the
    gradient is computed, not its value).

    Raises:
      ValueError: naming each setting that differs, with both values.
    """
    now = json.loads(json.dumps(cfg.to_json()))
    saved = json.loads(json.dumps({**LEGACY_DEFAULTS, **saved}))  # tuples as lists
    if isinstance(saved.get("loss"), dict):
        saved["loss"] = {**LEGACY_LOSS_DEFAULTS, **saved["loss"]}
    diffs = []
    for key in sorted(set(saved) | set(now)):
        if key in ("steps", "checkpoint"):
            continue
        a, b = saved.get(key), now.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += [
                f"loss.{k}: saved {a.get(k)!r}, now {b.get(k)!r}"
                for k in sorted(set(a) | set(b))
                if a.get(k) != b.get(k)
            ]
        elif a != b:
            diffs.append(f"{key}: saved {a!r}, now {b!r}")
    if diffs:
        raise ValueError(
            "cannot resume: the run in the output directory was made with different "
            "settings (" + "; ".join(diffs) + "); use another --out or the same settings"
        )


def save_state(out: Path, state: dict) -> None:
    """Write the loop state (see the module docstring) atomically to ``out/checkpoint.npz``."""
    arrays: dict[str, np.ndarray] = {}
    for group in ("u", "best_u", "avg_u"):
        for name, v in state.get(group, {}).items():
            arrays[f"{group}/{name}"] = np.asarray(v)
    for group in ("fixed", "limits"):
        for name, v in state[group]._asdict().items():
            arrays[f"{group}/{name}"] = np.asarray(v)
    leaves = jax.tree_util.tree_leaves(state["opt_state"])
    for i, leaf in enumerate(leaves):
        arrays[f"opt_state/{i}"] = np.asarray(leaf)
    meta = {k: state[k] for k in _JSON_KEYS}
    meta.update(format=FORMAT, opt_state_leaves=len(leaves), avg_n=state.get("avg_n", 0))
    arrays["state.json"] = np.asarray(json.dumps(meta))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    _atomic_write(Path(out) / CHECKPOINT_FILE, buf.getvalue())
    legacy = Path(out) / LEGACY_CHECKPOINT_FILE
    if legacy.exists():  # superseded: resuming must not find two checkpoints
        legacy.unlink()


def _named(cls, values: dict, default, path: Path):
    """A NamedTuple of ``cls`` from ``values`` by field name; missing fields from ``default``."""
    unknown = sorted(set(values) - set(cls._fields))
    if unknown:
        raise ValueError(
            f"{path} holds {cls.__name__} fields this version does not know: {unknown}; "
            "resume it with the version that wrote it, or start a new run"
        )
    missing = [f for f in cls._fields if f not in values]
    if missing and default is None:
        raise ValueError(f"{path} lacks the {cls.__name__} fields {missing}")
    return cls(**{f: values[f] if f in values else default._asdict()[f] for f in cls._fields})


def _limits(values: dict, path: Path) -> Limits:
    """`Limits` from ``values``; a run saved before the tail-ratio references
    existed had none (`Limits`' defaults: no hold penalty)."""
    defaults = Limits._field_defaults
    return _named(Limits, {**defaults, **values}, None, path)


def _opt_state(leaves: list, template, path: Path):
    treedef = jax.tree_util.tree_structure(template)
    if treedef.num_leaves != len(leaves):
        raise ValueError(
            f"{path}: the optimiser state has {len(leaves)} arrays, this optimiser "
            f"{treedef.num_leaves}; resume with the same free gains and optax version"
        )
    return jax.tree_util.tree_unflatten(treedef, leaves)


def load_state(out: Path, opt_template, fixed_default: Gains | None = None) -> dict:
    """The loop state saved in ``out`` (new format, else the legacy pickle).

    Args:
      out: the run directory.
      opt_template: ``optimizer.init(u0)`` of the resumed run: gives the tree
        structure the saved optimiser leaves go back into.
      fixed_default: gains for `Gains` fields the checkpoint does not have
        (added after it was written): the run's start gains.

    Returns:
      dict with ``step``, ``u``, ``opt_state``, ``fixed`` (`Gains`), ``limits``
      (`Limits`), ``best_u``, ``best_val``, ``bad_vals``, ``history``,
      ``stopped_early``, leaves as NumPy arrays.

    Raises:
      ValueError: naming the file if it is unreadable or does not match this run.
    """
    out = Path(out)
    path = out / CHECKPOINT_FILE
    if not path.exists() and (out / LEGACY_CHECKPOINT_FILE).exists():
        return _load_legacy(out / LEGACY_CHECKPOINT_FILE, opt_template, fixed_default)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("state.json")))
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(
            f"cannot resume: {path} is not a readable tuning checkpoint ({e}); "
            "use another --out or remove the file to start afresh"
        ) from None
    groups: dict[str, dict] = {
        "u": {},
        "best_u": {},
        "avg_u": {},
        "fixed": {},
        "limits": {},
        "opt_state": {},
    }
    for key, v in arrays.items():
        group, _, name = key.partition("/")
        groups[group][name] = v
    leaves = [groups["opt_state"][str(i)] for i in range(meta["opt_state_leaves"])]
    state = {k: meta[k] for k in _JSON_KEYS}
    state.update(
        u=groups["u"],
        best_u=groups["best_u"],
        avg_u=groups["avg_u"],
        avg_n=int(meta.get("avg_n", 0)),
        fixed=_named(Gains, groups["fixed"], fixed_default, path),
        limits=_limits(groups["limits"], path),
        opt_state=_opt_state(leaves, opt_template, path),
    )
    return state


class _LegacyUnpickler(pickle.Unpickler):
    """Reads a legacy checkpoint: NumPy arrays, plain containers, optax states, and
    the pickled `Gains` / `Limits` as name → array dicts (nothing else is loaded)."""

    def find_class(self, module, name):
        if (module, name) == ("jaxident.types", "Gains"):
            return _legacy_record(_LEGACY_GAINS_FIELDS)
        if (module, name) == ("jaxident.tuning", "Limits"):
            return _legacy_record(_LEGACY_LIMITS_FIELDS)
        if module.split(".")[0] in ("numpy", "optax") or (module, name) in (
            ("builtins", "tuple"),
            ("collections", "OrderedDict"),
        ):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"unexpected class {module}.{name} in a checkpoint")


def _legacy_record(fields):
    class _Record(tuple):
        def __new__(cls, *values):
            return dict(zip(fields, values, strict=True))

    return _Record


def _load_legacy(path: Path, opt_template, fixed_default: Gains | None) -> dict:
    try:
        with open(path, "rb") as fh:
            state = _LegacyUnpickler(fh).load()
    except (OSError, pickle.UnpicklingError, EOFError, ValueError, TypeError) as e:
        raise ValueError(
            f"cannot resume: {path} is not a readable tuning checkpoint ({e}); "
            "use another --out or remove the file to start afresh"
        ) from None
    state = dict(state)
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(state["opt_state"])]
    state["opt_state"] = _opt_state(leaves, opt_template, path)
    state["fixed"] = _named(Gains, state["fixed"], fixed_default, path)
    state["limits"] = _limits(state["limits"], path)
    state.setdefault("avg_u", {})
    state.setdefault("avg_n", 0)
    return state
