"""The shape of the code base: no import cycle, layers import only earlier layers, modules stay small.

The imports are read from the source (every ``import`` statement, including
those inside functions and under ``TYPE_CHECKING``: a cycle "worked around" by
a deferred import is still a cycle), resolved to modules of the installed
``etdac`` namespace.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import etdac
import etdac.integrators
import etdac.model
import etdac.reports
import etdac.verification

#: The layers in the order data flows (scenario -> closed loop -> solution ->
#: verification report -> report -> commands); a module may import its own
#: layer and earlier ones only.
LAYERS = ("etdac.model", "etdac.integrators", "etdac.verification", "etdac.reports", "etdac")

#: "Modules under ~600 lines" (the project brief): a module past it is split.
MAX_LINES = 600


def _modules() -> dict[str, Path]:
    """Every Python module of the namespace, by dotted name (packages by their own name)."""
    roots = {"etdac": Path(etdac.__file__).parent}
    for pkg in (etdac.model, etdac.integrators, etdac.verification, etdac.reports):
        roots[pkg.__name__] = Path(pkg.__file__).parent
    mods = {}
    for name, root in roots.items():
        for path in root.rglob("*.py"):
            rel = path.relative_to(root).with_suffix("").parts
            if rel[0] in ("model", "integrators", "verification", "reports") and name == "etdac":
                continue  # a source tree laid out inside etdac/ would be counted twice
            parts = rel[:-1] if rel[-1] == "__init__" else rel
            mods[".".join((name, *parts))] = path
    return mods


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The namespace modules ``name`` imports (``from pkg import mod`` counts as ``pkg.mod``)."""
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
            out.update(t for t in targets if t.split(".")[0] == "etdac")
            continue
        if not isinstance(node, ast.ImportFrom):
            continue
        if node.level:
            base = package.split(".")
            base = base[:len(base) - (node.level - 1)]
            mod = ".".join(base + ([node.module] if node.module else []))
        else:
            mod = node.module or ""
        if mod.split(".")[0] != "etdac":
            continue
        for alias in node.names:
            sub = f"{mod}.{alias.name}"
            out.add(sub if sub in MODULES else mod)
    return {m for m in out if m in MODULES and m != name}


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _layer(module: str) -> int:
    """Index in LAYERS of the most specific layer holding ``module`` (``etdac`` holds the rest)."""
    k, prefix = max(((k, p) for k, p in enumerate(LAYERS) if module == p or module.startswith(p + ".")),
                    key=lambda kp: len(kp[1]))
    return k


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_walk_sees_the_whole_namespace():
    # the test would pass vacuously on an empty or unresolved graph
    assert {"etdac.cli", "etdac.model.closed_loop", "etdac.integrators.hybrid", "etdac.verification.api",
            "etdac.reports.build", "etdac.sweep.spec"} <= set(MODULES)
    assert "etdac.integrators.settings" in GRAPH["etdac.integrators.hybrid"]
    assert "etdac.model.closed_loop" in GRAPH["etdac.run"]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert [_layer(m) for m in ("etdac.model.scenario", "etdac.reports", "etdac.sweep.spec", "etdac.cli")] == [0, 3, 4, 4]


def test_no_import_cycle():
    assert _cycles(GRAPH) == []


@pytest.mark.parametrize("module", sorted(MODULES))
def test_layers_import_only_earlier_layers(module):
    later = sorted(m for m in GRAPH[module] if _layer(m) > _layer(module))
    assert not later, f"{module} imports the later layer(s) {later}"


def test_modules_stay_small():
    sources = list(MODULES.values())
    sources += [p for p in Path(etdac.integrators.__file__).parent.iterdir() if p.suffix in (".c", ".h")]
    sources += list(Path(etdac.verification.__file__).parent.glob("*.[ch]"))
    repo = Path(__file__).resolve().parents[1]
    sources += list((repo / "tests").glob("*.py")) + list((repo / "benchmarks").glob("*.py"))
    assert len(sources) > len(MODULES) + 20  # the C files, the tests and the benchmarks were found
    long = {str(p.name): n for p in sources if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert not long, long
