"""Importing jaxident changes only what it documents; the library leaves matplotlib alone."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from jaxident import jaxconfig

PKG = Path(__file__).resolve().parents[1] / "jaxident"

_PROBE = """
import os, sys
before = dict(os.environ)
import jaxident, jaxident.runner, jaxident.tuning, jaxident.alpha_study, jaxident.report
changed = {k for k in set(before) | set(os.environ) if before.get(k) != os.environ.get(k)}
print(sorted(changed), repr(os.environ.get("XLA_FLAGS")), "matplotlib" in sys.modules)
"""


def _probe(**env_changes) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", jaxconfig.OPT_OUT_ENV)}
    env.update(env_changes)
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run(
        [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip()


def test_import_sets_only_the_documented_xla_flag():
    assert _probe() == f"['XLA_FLAGS'] {jaxconfig.CPU_XLA_FLAGS!r} False"


def test_opt_out_leaves_the_environment_alone():
    assert _probe(JAXIDENT_NO_XLA_FLAGS="1") == "[] None False"


def test_user_flags_are_kept():
    assert _probe(XLA_FLAGS="--xla_dump_to=/dev/null") == "[] '--xla_dump_to=/dev/null' False"


def test_apply_default_xla_flags_on_a_dict():
    env = {}
    assert jaxconfig.apply_default_xla_flags(env) and env == {"XLA_FLAGS": jaxconfig.CPU_XLA_FLAGS}
    assert not jaxconfig.apply_default_xla_flags({jaxconfig.OPT_OUT_ENV: "1"})
    assert jaxconfig.apply_default_xla_flags({jaxconfig.OPT_OUT_ENV: "0"})  # "0": not opted out
    assert jaxconfig.xla_flags("--a") == f"--a {jaxconfig.CPU_XLA_FLAGS}"


def _docstrings(tree: ast.AST) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def test_flag_string_is_written_once():
    """Code elsewhere uses `jaxconfig.CPU_XLA_FLAGS`; docstrings may quote the flag."""
    needle = "--xla_cpu_enable_" + "concurrency_optimized_scheduler"
    root = PKG.parent
    hits = []
    for path in sorted([*root.glob("jaxident/**/*.py"), *root.glob("tests/*.py")]):
        tree = ast.parse(path.read_text())
        docs = _docstrings(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                if needle in node.value and id(node) not in docs:
                    hits.append(str(path.relative_to(root)))
    assert hits == ["jaxident/jaxconfig.py"]


def _library_calls_matplotlib_use() -> list[str]:
    hits = []
    for path in PKG.rglob("*.py"):
        if "cli" in path.relative_to(PKG).parts:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "use"
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id in ("matplotlib", "mpl")
            ):
                hits.append(f"{path.name}:{node.lineno}")
    return hits


def test_library_never_selects_a_matplotlib_backend():
    assert _library_calls_matplotlib_use() == []


def test_plotting_keeps_the_users_backend(tmp_path):
    pytest.importorskip("matplotlib")
    code = textwrap.dedent(
        f"""
        import matplotlib
        matplotlib.use("svg")
        from jaxident.tuning import plot_loss_curve
        plot_loss_curve({str(tmp_path / "loss.svg")!r}, [dict(step=0, loss=1.0, val=0.5)])
        print(matplotlib.get_backend())
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip() == "svg" and (tmp_path / "loss.svg").stat().st_size > 0
