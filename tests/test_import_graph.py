"""Dependencies point down (issue 18): no import cycle between cophy_agent's modules, and only the CLI module
imports the CLI.

The graph is read from the sources (``ast``), not by importing them: every ``import cophy_agent...`` and
``from cophy_agent... import ...`` counts, at module level or inside a function (a lazy import still makes a
cycle, it only hides it until run time), relative imports included.  An edge goes to the named module, or to
the innermost package of the name when the name is not a module (``from cophy_agent import __version__`` ->
``cophy_agent``; ``from cophy_agent.data import dataset`` -> ``cophy_agent.data.dataset``).  Importing a
module also runs its parent packages' ``__init__``; that implicit edge is not counted (a package that re-exports
its submodules would otherwise be a cycle with each of them).
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Dict, List, Optional, Set

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "cophy_agent"
CLI = f"{PACKAGE}.cli"
# the modules allowed to import the CLI module: itself (and a package __main__, if one is added)
CLI_IMPORTERS_ALLOWED = {CLI, f"{PACKAGE}.__main__"}


def module_files(root: Path, package: str) -> Dict[str, Path]:
    """Dotted module name -> source file of every ``.py`` file of ``package`` under ``root``."""
    out = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _innermost_module(name: str, modules: Dict[str, Path]) -> Optional[str]:
    """``name`` itself when it is a module, else its longest prefix that is one (None outside the package)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def _imported_modules(tree: ast.AST, module: str, is_package: bool, modules: Dict[str, Path]) -> Set[str]:
    """The modules of ``modules`` that ``tree`` (the source of ``module``) imports anywhere, relative imports
    resolved: ``import X`` and ``from X import y`` name X (its innermost module), or X.y where that is a module."""
    package = module if is_package else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {_innermost_module(alias.name, modules) for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - (node.level - 1)] + ([base] if base else []))
            for alias in node.names:
                full = f"{base}.{alias.name}"
                found.add(full if full in modules else _innermost_module(base, modules))
    return {m for m in found if m is not None and m != module}


def import_graph(root: Path, package: str) -> Dict[str, Set[str]]:
    """Module -> the modules of ``package`` (under ``root``) it imports anywhere in its source."""
    modules = module_files(root, package)
    return {
        module: _imported_modules(
            ast.parse(path.read_text(), filename=str(path)), module, path.name == "__init__.py", modules
        )
        for module, path in modules.items()
    }


def find_cycle(graph: Dict[str, Set[str]]) -> Optional[List[str]]:
    """An import cycle of ``graph`` as ``[a, b, ..., a]``, or None when it has none (iterative depth-first
    search, modules and their imports visited in sorted order: the same graph names the same cycle)."""
    state: Dict[str, int] = {}  # 1: on the current path, 2: finished
    for start in sorted(graph):
        if state.get(start):
            continue
        path, stack = [start], [iter(sorted(graph[start]))]
        state[start] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def cli_importers(graph: Dict[str, Set[str]], cli: str = CLI, allowed=CLI_IMPORTERS_ALLOWED) -> List[str]:
    """The modules other than ``allowed`` that import ``cli``."""
    return sorted(m for m, deps in graph.items() if cli in deps and m not in allowed)


# ----------------------------------------------------------------------------- the checker itself
def test_find_cycle_on_synthetic_graphs():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b", "c"}, "b": {"d"}, "c": {"d"}, "d": set()}) is None  # a diamond is no cycle
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"x": {"y"}, "y": {"z"}, "z": {"y"}}) == ["y", "z", "y"]  # the cycle, not the path to it
    assert find_cycle({"a": {"a"}}) == ["a", "a"]
    assert find_cycle({"a": {"outside"}}) is None  # an import of a module not in the graph


def test_checker_finds_a_hand_built_cycle_and_cli_import(tmp_path):
    pkg = tmp_path / "toy"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "cli.py").write_text("from toy.sub import low\n")
    (pkg / "sub" / "__init__.py").write_text("from toy.sub.low import f\n")  # re-export: not a cycle
    (pkg / "sub" / "low.py").write_text("import os\n")
    (pkg / "a.py").write_text("from toy import b\n")
    (pkg / "b.py").write_text("def g():\n    from .c import h  # lazy and relative: still an edge\n")
    (pkg / "c.py").write_text("import toy.a\nfrom toy.cli import main\n")
    graph = import_graph(tmp_path, "toy")
    assert graph["toy.sub"] == {"toy.sub.low"}
    assert graph["toy.b"] == {"toy.c"}
    assert find_cycle(graph) == ["toy.a", "toy.b", "toy.c", "toy.a"]
    assert cli_importers(graph, cli="toy.cli", allowed={"toy.cli"}) == ["toy.c"]
    (pkg / "c.py").write_text("import os\n")
    graph = import_graph(tmp_path, "toy")
    assert find_cycle(graph) is None
    assert cli_importers(graph, cli="toy.cli", allowed={"toy.cli"}) == []


# ----------------------------------------------------------------------------- the repository
@pytest.fixture(scope="module")
def graph():
    return import_graph(ROOT, PACKAGE)


def test_graph_reads_the_package(graph):
    assert CLI in graph and f"{PACKAGE}.training.pipeline" in graph
    assert f"{PACKAGE}.eval.proxy_score" in graph[f"{PACKAGE}.training.pipeline"]
    assert f"{PACKAGE}.demo" in graph[CLI]  # imported inside cmd_demo: a function-level import counts


def test_no_import_cycle(graph):
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_only_the_cli_imports_the_cli(graph):
    offenders = cli_importers(graph)
    assert not offenders, f"{offenders} import {CLI}: move what they need below it (cli.py only parses and calls)"


def test_every_module_is_read(graph):
    assert len(graph) == len(list((ROOT / PACKAGE).rglob("*.py")))
