"""The house's dependencies point one way.

The import graph of the project's packages, read from their sources with ``ast`` (every
import, those inside functions included, since a lazy import is still a dependency):

* no cycle between modules;
* the layers: ``uvd`` (the shared kernel) imports none of the others; ``perception``,
  ``selection`` and ``planning`` (pure computation) import neither ``drivers`` nor ``app``;
  ``drivers`` imports none of ``perception``, ``selection``, ``planning``, ``app``;
* no module uses another package's private names (a leading underscore), neither by
  ``from m import _x`` nor by ``m._x`` on an imported module.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass, field
from pathlib import Path

import pytest

pytestmark = pytest.mark.fast

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("uvd", "perception", "selection", "planning", "drivers", "app")

#: package -> the project packages it must not import
FORBIDDEN: dict[str, set[str]] = {
    "uvd": {"perception", "selection", "planning", "drivers", "app"},
    "perception": {"drivers", "app"},
    "selection": {"drivers", "app"},
    "planning": {"drivers", "app"},
    "drivers": {"perception", "selection", "planning", "app"},
    "app": set(),
}

#: (module, imported module) pairs let through the layer rule, each with its reason; every
#: one must still be in use (a test says when one can go)
#: Crossings of the layer rules that are accepted, each with its reason (none today: the
#: controller simulator has its own kinematics in drivers/ursim/kinematics.py).
ALLOWED: dict[tuple[str, str], str] = {}


@dataclass
class Module:
    name: str
    path: Path
    rel: str  # the path relative to the root, for messages
    is_package: bool
    #: (imported module, line) for every import of a project module
    imports: list[tuple[str, int]] = field(default_factory=list)
    #: (imported module, private name, line): a private name used from another module
    private_uses: list[tuple[str, str, int]] = field(default_factory=list)


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _discover(root: Path) -> dict[str, Module]:
    mods: dict[str, Module] = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            rel = path.relative_to(root).with_suffix("")
            parts = list(rel.parts)
            is_pkg = parts[-1] == "__init__"
            if is_pkg:
                parts = parts[:-1]
            name = ".".join(parts)
            mods[name] = Module(name, path, str(path.relative_to(root)), is_pkg)
    return mods


def _resolve_relative(mod: Module, level: int, target: str | None) -> str:
    base = mod.name.split(".")
    if not mod.is_package:
        base = base[:-1]
    base = base[: len(base) - (level - 1)] if level > 1 else base
    return ".".join([*base, *([target] if target else [])])


def _longest_module(dotted: str, mods: dict[str, Module]) -> str | None:
    parts = dotted.split(".")
    for n in range(len(parts), 0, -1):
        cand = ".".join(parts[:n])
        if cand in mods:
            return cand
    return None


def _attribute_chain(node: ast.Attribute) -> list[str] | None:
    """``a.b.c`` -> ['a', 'b', 'c']; None when the chain does not start at a name."""
    out = [node.attr]
    cur: ast.expr = node.value
    while isinstance(cur, ast.Attribute):
        out.append(cur.attr)
        cur = cur.value
    if not isinstance(cur, ast.Name):
        return None
    out.append(cur.id)
    return out[::-1]


def _scan(mod: Module, mods: dict[str, Module]) -> None:
    tree = ast.parse(mod.path.read_text(encoding="utf-8"), str(mod.path))
    aliases: dict[str, str] = {}  # local name -> the project module it is bound to
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                target = _longest_module(a.name, mods)
                if target is None:
                    continue
                mod.imports.append((target, node.lineno))
                if a.asname:
                    aliases[a.asname] = target
                else:  # ``import a.b`` binds ``a``: attribute chains resolve below
                    aliases.setdefault(a.name.split(".")[0], a.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom):
            source = (
                _resolve_relative(mod, node.level, node.module)
                if node.level
                else (node.module or "")
            )
            src = _longest_module(source, mods)
            if src is None:
                continue
            for a in node.names:
                sub = f"{source}.{a.name}"
                if sub in mods:  # ``from pkg import module``
                    mod.imports.append((sub, node.lineno))
                    aliases[a.asname or a.name] = sub
                    if _is_private(a.name):
                        mod.private_uses.append((source, a.name, node.lineno))
                else:
                    mod.imports.append((src, node.lineno))
                    if _is_private(a.name):
                        mod.private_uses.append((src, a.name, node.lineno))
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute) or not _is_private(node.attr):
            continue
        chain = _attribute_chain(node)
        if chain is None or chain[0] not in aliases:
            continue
        dotted = ".".join([aliases[chain[0]], *chain[1:-1]])
        target = _longest_module(dotted, mods)
        if target is not None and target == dotted:  # ``module._name``
            mod.private_uses.append((target, node.attr, node.lineno))


def import_graph(root: Path = ROOT) -> dict[str, Module]:
    """Every module of the project's packages with the project modules it imports."""
    mods = _discover(root)
    for m in mods.values():
        _scan(m, mods)
    return mods


def _package(name: str) -> str:
    return name.split(".")[0]


def find_cycles(mods: dict[str, Module]) -> list[list[str]]:
    """The strongly connected components of more than one module (or a module importing
    itself), each sorted: every one is an import cycle."""
    graph = {n: sorted({t for t, _ in m.imports}) for n, m in mods.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:  # Tarjan's algorithm (the graph is small: recursion is fine)
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return sorted(out)


def layer_violations(
    mods: dict[str, Module], allowed: dict[tuple[str, str], str] | None = None
) -> list[str]:
    """One line per import that breaks :data:`FORBIDDEN` (less the ``allowed`` pairs)."""
    allowed = ALLOWED if allowed is None else allowed
    out = set()
    for m in mods.values():
        banned = FORBIDDEN[_package(m.name)]
        for target, line in m.imports:
            if _package(target) in banned and (m.name, target) not in allowed:
                out.add(f"{m.rel}:{line}: {m.name} imports {target}")
    return sorted(out)


def private_violations(mods: dict[str, Module]) -> list[str]:
    """One line per use of a private name of another package's module."""
    out = set()
    for m in mods.values():
        for target, name, line in m.private_uses:
            if _package(target) != _package(m.name):
                out.add(f"{m.rel}:{line}: {m.name} uses {target}.{name}")
    return sorted(out)


@pytest.fixture(scope="module")
def graph() -> dict[str, Module]:
    return import_graph()


def test_the_graph_sees_every_package_and_lazy_imports(graph: dict[str, Module]) -> None:
    # the reader itself: every package is found, and an import inside a function counts
    assert {_package(n) for n in graph} == set(PACKAGES)
    assert len(graph) > 40
    planner = {t for t, _ in graph["planning.planner"].imports}
    assert "planning.dose" in planner  # imported inside functions only
    assert "uvd.errors" in planner


def test_no_import_cycle(graph: dict[str, Module]) -> None:
    assert find_cycles(graph) == []


def test_dependencies_point_one_way(graph: dict[str, Module]) -> None:
    assert layer_violations(graph) == []


def test_no_module_uses_another_packages_private_names(graph: dict[str, Module]) -> None:
    assert private_violations(graph) == []


def test_the_checks_catch_what_they_are_for(tmp_path: Path) -> None:
    # a made-up house with one of each fault: each check reports it
    files = {
        "uvd/__init__.py": "",
        "uvd/a.py": "def f():\n    from app import b\n",
        "perception/__init__.py": "",
        "selection/__init__.py": "",
        "selection/k.py": "_hidden = 1\n",
        "planning/__init__.py": "",
        "planning/p.py": "from selection.k import _hidden\nimport selection.k as sk\nsk._hidden\n",
        "drivers/__init__.py": "",
        "drivers/x.py": "from drivers import y\n",
        "drivers/y.py": "from . import x\n",
        "app/__init__.py": "",
        "app/b.py": "",
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    mods = import_graph(tmp_path)
    assert find_cycles(mods) == [["drivers.x", "drivers.y"]]
    assert [(m.name, t) for m in mods.values() for t, _ in m.imports if m.name == "uvd.a"] == [
        ("uvd.a", "app.b")
    ]
    assert layer_violations(mods, allowed={}) == ["uvd/a.py:2: uvd.a imports app.b"]
    assert private_violations(mods) == [
        "planning/p.py:1: planning.p uses selection.k._hidden",
        "planning/p.py:3: planning.p uses selection.k._hidden",
    ]
