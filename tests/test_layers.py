"""The package's import graph: no circles, and the layers import downwards only.

Every ``import`` statement counts, those inside functions included. Layers,
lowest first (a module may import its own layer or any below it):

0. ``types``, ``physics``, ``geometry``, ``smallmat``, ``scenarios``, ``jaxconfig``, ``presets``,
   ``stats``, ``progress``, ``jsonfile``
1. ``kalman``, ``adaptive``, ``ects``, ``kinematics``, ``validation``, ``trials``, ``models``
2. ``controller``, ``plants.*``, ``metrics``
3. ``rollout``
4. ``runner``, ``report``, ``gains_io``, ``alpha_study``, ``tuning.*``, the package itself
5. ``testing.*`` (references for the tests; the library never imports them),
   ``studies.*`` (the studies of docs/STUDIES.md, one command each)
6. ``cli.*``

A new module must be given a layer here (the test says so).
"""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "jaxident"

LAYERS = {
    0: [
        "types",
        "physics",
        "geometry",
        "smallmat",
        "scenarios",
        "jaxconfig",
        "stats",
        "progress",
        "presets",
        "jsonfile",
    ],
    1: ["kalman", "adaptive", "ects", "kinematics", "validation", "trials", "uncertainty"],
    2: ["controller", "plants", "metrics", "models"],
    3: ["rollout"],
    4: ["runner", "report", "gains_io", "alpha_study", "tuning", "study", "replay", ""],
    5: ["testing", "studies"],
    6: ["cli"],
}
# Modules that may read the ground truth (`Truth`, ``plant.truth(...)``): the
# plants make it, metrics compares the estimates with it, rollout hands it
# from one to the other (and to the oracle diagnostic), types defines it, the
# package re-exports it, and the test references mirror the plants.
TRUTH_READERS = {"jaxident", "jaxident.types", "jaxident.metrics", "jaxident.rollout"}
TRUTH_PREFIXES = ("jaxident.plants.", "jaxident.testing.")


def _modules() -> dict[str, Path]:
    mods = {}
    for path in sorted(PKG.rglob("*.py")):
        parts = ("jaxident",) + path.relative_to(PKG).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The jaxident module an import of ``name`` loads last (None: not jaxident)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(mod: str, tree: ast.AST) -> set[str]:
    out = set()
    is_pkg = MODULES[mod].name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = mod.split(".") if is_pkg else mod.split(".")[:-1]
                anchor = anchor[: len(anchor) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names = [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for n in names:
            target = _resolve(n)
            if target is not None and target != mod:
                out.add(target)
    return out


GRAPH = {m: _imports(m, ast.parse(p.read_text(), str(p))) for m, p in MODULES.items()}


def _layer(mod: str) -> int:
    rest = mod.removeprefix("jaxident").removeprefix(".")
    top = rest.split(".")[0]
    for level, names in LAYERS.items():
        if top in names:
            return level
    raise AssertionError(f"module {mod} has no layer: add it to LAYERS in {__file__}")


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_cycle_detector_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_graph_sees_imports_inside_functions():
    assert "jaxident.plants.mjx" in GRAPH["jaxident.plants.factory"]  # a lazy import


def test_no_import_cycles():
    assert _cycles(GRAPH) == []


def test_layers_import_downwards():
    bad = [
        f"{m} (layer {_layer(m)}) imports {t} (layer {_layer(t)})"
        for m, targets in GRAPH.items()
        for t in sorted(targets)
        if _layer(t) > _layer(m)
    ]
    assert bad == []


def test_only_the_cli_imports_the_cli():
    bad = [
        m
        for m, ts in GRAPH.items()
        if not m.startswith("jaxident.cli") and any(t.startswith("jaxident.cli") for t in ts)
    ]
    assert bad == []


def test_plants_and_controller_do_not_know_each_other():
    for m, ts in GRAPH.items():
        if m.startswith("jaxident.plants"):
            assert "jaxident.controller" not in ts, m
        if m == "jaxident.controller":
            assert not any(t.startswith("jaxident.plants") for t in ts), ts


def test_library_never_imports_the_test_references():
    bad = [
        m
        for m, ts in GRAPH.items()
        if not m.startswith(("jaxident.testing", "jaxident.cli"))
        and any(t.startswith("jaxident.testing") for t in ts)
    ]
    assert bad == []


def _reads_truth(tree: ast.AST) -> bool:
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id == "Truth":
            return True
        if isinstance(node, ast.alias) and node.name == "Truth":
            return True
        if isinstance(node, ast.Attribute) and node.attr in ("truth", "Truth"):
            return True
    return False


def test_only_plants_and_metrics_read_the_ground_truth():
    readers = {m for m, p in MODULES.items() if _reads_truth(ast.parse(p.read_text()))}
    bad = sorted(m for m in readers if m not in TRUTH_READERS and not m.startswith(TRUTH_PREFIXES))
    assert bad == []
    assert "jaxident.metrics" in readers and "jaxident.plants.analytic" in readers  # it can see
