"""The layering of driftloc and the service, checked over the imports of every module (an AST walk,
nothing is imported):

* ``driftloc`` never imports ``service``;
* ``service.client`` (the drifter side) imports no other module of ``service``;
* the service's layers only import downwards: ``storage`` nothing of the front doors above it,
  ``ingest`` nothing of the API, gateway, jobs, dashboard or CLI, and so on (:data:`FORBIDDEN`);
* no import cycles among the modules of ``driftloc`` and ``service``.

How imports count: an import anywhere in a module (at its top, inside a function, under ``if
TYPE_CHECKING:``) is a dependency for the first three rules: importing lazily does not make a
dependency go away. For cycles, the imports that run when a module is imported count (module
level, not ``TYPE_CHECKING``): those are the cycles that break at import time or make the
order of imports matter. In ``service`` imports inside functions count for cycles too (a lazy
import only hides a cycle, as ``cli`` <-> ``commands`` did); in ``driftloc`` they do not.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("driftloc", "service")

Kind = Literal["module", "function", "type-checking"]

#: (importer prefix, imported prefix, why): a module under the first may not import one under the second
FORBIDDEN: tuple[tuple[str, str, str], ...] = (
    ("driftloc", "service", "the science core knows nothing of the service"),
    *(
        (low, high, "a lower layer imports nothing of the layers above it")
        for low, highs in {
            "service.settings": ("service.",),
            "service.errors": ("service.",),
            "service.storage": (
                "service.api", "service.ingest", "service.gateway", "service.jobs", "service.dashboard",
                "service.cli", "service.client", "service.services", "service.forwarding",
            ),
            "service.access": ("service.api", "service.ingest", "service.gateway", "service.jobs", "service.cli"),
            "service.schemas": ("service.api", "service.ingest", "service.gateway", "service.jobs", "service.cli"),
            "service.ingest": ("service.api", "service.gateway", "service.jobs", "service.dashboard", "service.cli"),
            "service.services": ("service.api", "service.gateway", "service.jobs", "service.dashboard", "service.cli"),
            "service.gateway": ("service.api", "service.jobs", "service.dashboard", "service.cli"),
            "service.jobs": ("service.api", "service.gateway", "service.dashboard", "service.cli"),
            "service.forwarding": ("service.api", "service.gateway", "service.jobs", "service.dashboard", "service.cli"),
            "service.prediction": (
                "service.api", "service.ingest", "service.gateway", "service.jobs", "service.dashboard",
                "service.cli", "service.services", "service.forwarding",
            ),
            "service.dashboard": ("service.api", "service.gateway", "service.jobs", "service.cli"),
            "service.api": ("service.cli",),
        }.items()
        for high in highs
    ),
)


@dataclass(frozen=True)
class Import:
    importer: str  #: module name
    imported: str  #: module name (a module of the tree)
    kind: Kind
    line: int


def module_names(root: Path, packages: Iterable[str] = PACKAGES) -> dict[str, Path]:
    """Every module of ``packages`` under ``root`` by dotted name (``pkg/__init__.py`` is ``pkg``)."""
    found = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _targets(node: ast.Import | ast.ImportFrom, importer: str, is_package: bool, known: Mapping[str, Path]) -> list[str]:
    """The modules of the tree ``node`` imports: for ``from a import b``, ``a.b`` if it is a
    module, else ``a``; relative imports resolved against ``importer``."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:
        parts = importer.split(".")
        anchor = parts if is_package else parts[:-1]
        anchor = anchor[: len(anchor) - (node.level - 1)]
        base = ".".join([*anchor, base] if base else anchor)
    subs = [f"{base}.{alias.name}" for alias in node.names if f"{base}.{alias.name}" in known]
    return subs if len(subs) == len(node.names) else [*subs, base]


def imports_of(name: str, path: Path, known: Mapping[str, Path]) -> list[Import]:
    """The imports of module ``name`` of modules in ``known``, with where they stand."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found: list[Import] = []

    def visit(node: ast.AST, kind: Kind) -> None:
        if isinstance(node, ast.Import | ast.ImportFrom):
            for target in _targets(node, name, path.name == "__init__.py", known):
                while target and target not in known:  # ``import a.b.c`` of a module a.b
                    target = target.rpartition(".")[0]
                if target and target != name:
                    found.append(Import(name, target, kind, node.lineno))
            return
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.body:
                visit(child, "type-checking")
            for child in node.orelse:
                visit(child, kind)
            return
        inner: Kind = "function" if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda) else kind
        for child in ast.iter_child_nodes(node):
            visit(child, inner if kind == "module" else kind)

    visit(tree, "module")
    return found


def all_imports(root: Path = ROOT, packages: Iterable[str] = PACKAGES) -> list[Import]:
    known = module_names(root, packages)
    return [imp for name, path in known.items() for imp in imports_of(name, path, known)]


def _under(module: str, prefix: str) -> bool:
    return module.startswith(prefix) if prefix.endswith(".") else module == prefix or module.startswith(prefix + ".")


def forbidden(imports: Iterable[Import], rules=FORBIDDEN) -> list[str]:
    """Every import that breaks one of ``rules``, as ``importer:line imports imported (why)``."""
    return [
        f"{imp.importer}:{imp.line} imports {imp.imported} ({why})"
        for imp in imports
        for low, high, why in rules
        if _under(imp.importer, low) and _under(imp.imported, high) and not _under(imp.imported, low)
    ]


def client_leaks(imports: Iterable[Import], client: str = "service.client") -> list[str]:
    """Imports of the drifter-side client of service modules outside it (``service`` itself,
    the package, counts: importing it runs its ``__init__``)."""
    return [
        f"{imp.importer}:{imp.line} imports {imp.imported}"
        for imp in imports
        if _under(imp.importer, client) and _under(imp.imported, "service") and not _under(imp.imported, client)
    ]


def cycles(edges: Iterable[tuple[str, str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (each a cycle), sorted
    (Tarjan's algorithm, iterative)."""
    graph: dict[str, set[str]] = {}
    for a, b in edges:
        graph.setdefault(a, set()).add(b)
        graph.setdefault(b, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
            elif child not in index:
                index[child] = low[child] = len(index)
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph[child]))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return sorted(found)


def import_cycles(imports: Iterable[Import], lazy_count_under: tuple[str, ...] = ("service",)) -> list[list[str]]:
    """Cycles over the imports that run at import time, and for modules under
    ``lazy_count_under`` over their imports inside functions as well."""
    return cycles(
        (imp.importer, imp.imported)
        for imp in imports
        if imp.kind == "module" or (imp.kind == "function" and any(_under(imp.importer, p) for p in lazy_count_under))
    )


# --------------------------------------------------------------------------------- the tree


@pytest.fixture(scope="module")
def tree_imports() -> list[Import]:
    imports = all_imports()
    assert len({imp.importer for imp in imports}) > 60, "the walk found too few modules"
    return imports


def test_driftloc_never_imports_service_and_layers_import_downwards(tree_imports):
    assert forbidden(tree_imports) == []


def test_the_drifter_client_imports_nothing_of_the_server(tree_imports):
    assert client_leaks(tree_imports) == []
    service_init = ast.parse((ROOT / "service" / "__init__.py").read_text())
    assert not [n for n in ast.walk(service_init) if isinstance(n, ast.Import | ast.ImportFrom)]
    assert {imp.imported for imp in tree_imports if imp.importer.startswith("service.client")} >= {
        "service.client.protocol"
    }  # the walk does see the client's own imports


def test_no_import_cycles(tree_imports):
    assert import_cycles(tree_imports) == []


# --------------------------------------------------------------------------------- the checks


def _tree(root: Path, files: Mapping[str, str]) -> list[Import]:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return all_imports(root)


def test_the_checks_find_each_kind_of_violation(tmp_path: Path):
    imports = _tree(tmp_path, {
        "driftloc/__init__.py": "",
        "driftloc/core.py": "def f():\n    from service.storage import tables\n",  # lazy: still a dependency
        "service/__init__.py": "",
        "service/client/__init__.py": "",
        "service/client/drifter.py": "from service.client import protocol\nfrom service.errors import Problem\n",
        "service/client/protocol.py": "",
        "service/errors.py": "",
        "service/storage/__init__.py": "",
        "service/storage/tables.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from service.api import app\n",
        "service/api/__init__.py": "",
        "service/api/app.py": "from service.storage import tables\nfrom . import deps\n",
        "service/api/deps.py": "def f():\n    from service.api.app import x\n",
        "service/cli.py": "import service.api.app\n",
    })
    assert forbidden(imports) == [
        "driftloc.core:2 imports service.storage.tables (the science core knows nothing of the service)",
        "service.storage.tables:3 imports service.api.app (a lower layer imports nothing of the layers above it)",
    ]
    assert client_leaks(imports) == ["service.client.drifter:2 imports service.errors"]
    # app -> deps at import time, deps -> app inside a function: a cycle in service
    assert import_cycles(imports) == [["service.api.app", "service.api.deps"]]
    assert import_cycles(imports, lazy_count_under=()) == []
    # the TYPE_CHECKING import tables -> app does not make a cycle with app -> tables
    assert ["service.api.app", "service.storage.tables"] not in import_cycles(imports)


def test_cycles_are_the_strongly_connected_components():
    edges = [("a", "b"), ("b", "c"), ("c", "a"), ("c", "d"), ("d", "e"), ("e", "d"), ("f", "a")]
    assert cycles(edges) == [["a", "b", "c"], ["d", "e"]]
    assert cycles([("a", "b"), ("b", "c")]) == []
