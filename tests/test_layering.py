"""The layering of driftloc and the service, checked over the imports of every module (an AST walk,
nothing is imported), and the size of every module.

* **Deny by default**: every package of ``driftloc`` and ``service`` (and each top-level module of
  ``service``, a layer of its own) is a *unit* listed in :data:`ALLOWED` with the units it may
  import; importing any other unit of the tree fails, and so does a package that is not listed
  (a new package is constrained from the start). A new top-level module of ``driftloc`` joins
  the core (``driftloc``), one of ``service`` the bare package (``service``: it may import
  nothing of the tree until it is listed). Hence: ``driftloc`` never imports ``service``; no
  unit of ``service`` imports ``driftloc.evaluation``; ``service.client`` (the drifter side)
  imports nothing of the server; the service's layers only import downwards.
* No import cycles among the modules of ``driftloc`` and ``service``.
* No module of ``driftloc/``, ``service/`` or ``bench/`` is over :data:`MAX_LINES` lines.

How imports count: an import anywhere in a module (at its top, inside a function, under ``if
TYPE_CHECKING:``) is a dependency for the allow lists: importing lazily does not make a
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

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("driftloc", "service")
#: the trees whose modules the line cap covers
CAPPED = ("driftloc", "service", "bench")
MAX_LINES = 700

Kind = Literal["module", "function", "type-checking"]

_CORE = "driftloc"  # the core's top-level modules: cellmap, cells, model, log, geo, ...
_SCIENCE = (_CORE, "driftloc.analysis", "driftloc.flow", "driftloc.hmm", "driftloc.readers", "driftloc.roms")

#: unit -> the other units its modules may import (a unit always imports itself). A unit is a
#: package, or a module listed here on its own (the service's top-level layers, driftloc.demo).
ALLOWED: dict[str, tuple[str, ...]] = {
    # the science core
    _CORE: ("driftloc.analysis", "driftloc.flow", "driftloc.hmm", "driftloc.members", "driftloc.readers",
            "driftloc.roms"),
    "driftloc.analysis": (_CORE,),
    "driftloc.flow": (_CORE,),
    "driftloc.roms": (_CORE,),
    "driftloc.readers": (_CORE, "driftloc.roms"),  # the forecast layouts (ROMS, CF, CROCO, ensembles)
    "driftloc.hmm": (_CORE, "driftloc.analysis", "driftloc.hmm.kernels"),
    "driftloc.hmm.kernels": ("driftloc.hmm",),
    "driftloc.calibration": (_CORE, "driftloc.hmm", "driftloc.readers"),
    "driftloc.predict": (_CORE, "driftloc.analysis", "driftloc.hmm"),  # forward prediction
    "driftloc.members": (_CORE, "driftloc.analysis", "driftloc.hmm"),  # forecast-member chains
    # the evaluation, above the core; only the command line (demo) uses it
    "driftloc.evaluation": (*_SCIENCE, "driftloc.calibration", "driftloc.evaluation.methods",
                            "driftloc.evaluation.report", "driftloc.evaluation.truth", "driftloc.predict"),
    "driftloc.evaluation.methods": (_CORE, "driftloc.evaluation", "driftloc.flow", "driftloc.hmm", "driftloc.members"),
    "driftloc.evaluation.truth": (_CORE, "driftloc.evaluation", "driftloc.flow", "driftloc.hmm"),
    "driftloc.evaluation.report": ("driftloc.evaluation",),
    "driftloc.demo": (*_SCIENCE, "driftloc.evaluation", "driftloc.evaluation.methods", "driftloc.evaluation.truth"),
    # the service, bottom up
    "service": (),
    "service.client": (),  # the drifter side: nothing of the server
    "service.settings": (),
    "service.polling": (),
    "service.errors": (),
    "service.problems": (_CORE, "service.errors"),
    "service.access": ("service.errors", "service.storage"),
    "service.storage": (_CORE, "driftloc.hmm", "service.access", "service.errors", "service.problems"),
    "service.storage.migrations": ("service.settings", "service.storage"),
    "service.storage.migrations.versions": ("service.storage",),
    "service.prediction": ("driftloc.predict", "service.errors", "service.storage"),
    "service.schemas": (_CORE, "service.errors", "service.problems", "service.storage"),
    "service.ingest": (*_SCIENCE, "service.access", "service.errors", "service.problems", "service.schemas",
                       "service.storage"),
    "service.services": ("service.access", "service.errors", "service.ingest", "service.prediction",
                         "service.settings", "service.storage"),
    "service.forwarding": (_CORE, "service.errors", "service.polling", "service.prediction", "service.schemas",
                           "service.services", "service.settings", "service.storage"),
    "service.gateway": ("service.client", "service.errors", "service.ingest", "service.polling", "service.problems",
                        "service.schemas", "service.services", "service.settings", "service.storage"),
    "service.jobs": (*_SCIENCE, "driftloc.calibration", "service.errors", "service.ingest", "service.services",
                     "service.settings", "service.storage"),
    "service.dashboard": (_CORE, "driftloc.analysis"),
    "service.api": (_CORE, "service.access", "service.api.routes", "service.dashboard", "service.errors",
                    "service.forwarding", "service.ingest", "service.problems", "service.schemas", "service.services",
                    "service.settings", "service.storage"),
    "service.api.routes": (_CORE, "service.api", "service.dashboard", "service.errors", "service.forwarding",
                           "service.ingest", "service.jobs", "service.prediction", "service.problems",
                           "service.schemas", "service.services", "service.storage"),
    "service.cli": ("service.api", "service.client", "service.errors", "service.forwarding", "service.gateway",
                    "service.jobs", "service.schemas", "service.services", "service.settings", "service.storage"),
}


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


def unit_of(module: str, known: Mapping[str, Path], allowed: Mapping[str, object] = ALLOWED) -> str:
    """The unit of ``module``: itself when :data:`ALLOWED` lists it, else its package (a
    package is its own)."""
    if module in allowed or known[module].name == "__init__.py":
        return module
    return module.rpartition(".")[0]


def unlisted(known: Mapping[str, Path], allowed: Mapping[str, object] = ALLOWED) -> list[str]:
    """The units of ``known`` modules that ``allowed`` does not list, sorted."""
    return sorted({u for m in known if (u := unit_of(m, known, allowed)) not in allowed})


def not_allowed(
    imports: Iterable[Import], known: Mapping[str, Path], allowed: Mapping[str, tuple[str, ...]] = ALLOWED
) -> list[str]:
    """Every import of a unit its importer's unit may not import, as ``importer:line imports
    imported (importer's unit -> imported's unit is not allowed)``, sorted."""
    out = []
    for imp in imports:
        a, b = unit_of(imp.importer, known, allowed), unit_of(imp.imported, known, allowed)
        if a != b and b not in allowed.get(a, ()):
            out.append(f"{imp.importer}:{imp.line} imports {imp.imported} ({a} -> {b} is not allowed)")
    return sorted(out)


def cycles(edges: Iterable[tuple[str, str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (each a cycle), sorted
    (``scipy.sparse.csgraph.connected_components``, as the chain's classes)."""
    pairs = list(edges)
    names = sorted({n for pair in pairs for n in pair})
    if not names:
        return []
    index = {n: i for i, n in enumerate(names)}
    rows = np.array([index[a] for a, _ in pairs], dtype=np.int64)
    cols = np.array([index[b] for _, b in pairs], dtype=np.int64)
    graph = sp.csr_matrix((np.ones(len(pairs)), (rows, cols)), shape=(len(names), len(names)))
    _, labels = connected_components(graph, directed=True, connection="strong")
    groups: dict[int, list[str]] = {}
    for name, label in zip(names, labels, strict=True):
        groups.setdefault(int(label), []).append(name)
    return sorted(g for g in groups.values() if len(g) > 1)


def long_modules(root: Path = ROOT, trees: Iterable[str] = CAPPED, limit: int = MAX_LINES) -> dict[str, int]:
    """``path: lines`` of every module under ``trees`` with more than ``limit`` lines."""
    return {
        str(p.relative_to(root)): n
        for tree in trees
        for p in sorted((root / tree).rglob("*.py"))
        if (n := len(p.read_text().splitlines())) > limit
    }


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


@pytest.fixture(scope="module")
def known() -> dict[str, Path]:
    return module_names(ROOT)


def test_every_package_is_listed(known):
    assert unlisted(known) == []
    units = {unit_of(m, known) for m in known}
    assert not [u for u in ALLOWED if u not in units], "a listed unit that is not in the tree"


def test_every_import_is_allowed(tree_imports, known):
    assert not_allowed(tree_imports, known) == []


def test_the_drifter_client_imports_nothing_of_the_server(tree_imports):
    service_init = ast.parse((ROOT / "service" / "__init__.py").read_text())
    assert not [n for n in ast.walk(service_init) if isinstance(n, ast.Import | ast.ImportFrom)]
    assert ALLOWED["service.client"] == ()
    assert {imp.imported for imp in tree_imports if imp.importer.startswith("service.client")} >= {
        "service.client.protocol"
    }  # the walk does see the client's own imports


def test_no_module_is_over_the_line_cap():
    assert long_modules() == {}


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
        "driftloc/evaluation/__init__.py": "",
        "driftloc/evaluation/runner.py": "from driftloc import core\n",
        "driftloc/newpkg/__init__.py": "",  # not listed
        "service/__init__.py": "",
        "service/client/__init__.py": "",
        "service/client/drifter.py": "from service.client import protocol\nfrom service.errors import Problem\n",
        "service/client/protocol.py": "",
        "service/errors.py": "",
        "service/newmodule.py": "from service import errors\n",  # a new top-level module: the bare package's rules
        "service/storage/__init__.py": "",
        "service/storage/tables.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from service.api import app\n",
        "service/jobs/__init__.py": "",
        "service/jobs/calibrate.py": "from driftloc.evaluation.runner import run\n",
        "service/api/__init__.py": "",
        "service/api/app.py": "from service.storage import tables\nfrom . import deps\n",
        "service/api/deps.py": "def f():\n    from service.api.app import x\n",
        "service/cli.py": "import service.api.app\n",
    })
    known = module_names(tmp_path)
    allowed = {u: ALLOWED[u] for u in ("driftloc", "driftloc.evaluation", "service", "service.client",
                                        "service.errors", "service.storage", "service.jobs", "service.api")}
    assert unlisted(known, allowed) == ["driftloc.newpkg"]
    assert not_allowed(imports, known, allowed) == [
        "driftloc.core:2 imports service.storage.tables (driftloc -> service.storage is not allowed)",
        "service.cli:1 imports service.api.app (service -> service.api is not allowed)",
        "service.client.drifter:2 imports service.errors (service.client -> service.errors is not allowed)",
        "service.jobs.calibrate:1 imports driftloc.evaluation.runner "
        "(service.jobs -> driftloc.evaluation is not allowed)",
        "service.newmodule:1 imports service.errors (service -> service.errors is not allowed)",
        "service.storage.tables:3 imports service.api.app (service.storage -> service.api is not allowed)",
    ]
    # app -> deps at import time, deps -> app inside a function: a cycle in service
    assert import_cycles(imports) == [["service.api.app", "service.api.deps"]]
    assert import_cycles(imports, lazy_count_under=()) == []
    # the TYPE_CHECKING import tables -> app does not make a cycle with app -> tables
    assert ["service.api.app", "service.storage.tables"] not in import_cycles(imports)


def test_cycles_are_the_strongly_connected_components():
    edges = [("a", "b"), ("b", "c"), ("c", "a"), ("c", "d"), ("d", "e"), ("e", "d"), ("f", "a")]
    assert cycles(edges) == [["a", "b", "c"], ["d", "e"]]
    assert cycles([("a", "b"), ("b", "c")]) == []
    assert cycles([]) == []


def test_the_line_cap_finds_a_long_module(tmp_path: Path):
    _tree(tmp_path, {"bench/long.py": "x = 1\n" * 701, "service/ok.py": "x = 1\n" * 700})
    assert long_modules(tmp_path, ("bench", "service")) == {"bench/long.py": 701}
