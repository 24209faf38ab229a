"""Every module of ``fgraph`` and ``fgraph_models`` imports alone, and no two modules import each
other, not even through imports written inside functions.

The second check reads the import statements (module level and inside functions; ``if
TYPE_CHECKING:`` blocks excepted, they never run) and fails on any cycle of modules, naming it.
The first imports each module alone, in a child process that has imported nothing of ours, so a
module that only works when something else was imported first fails here.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

import fgraph
import fgraph_models

PACKAGES = {"fgraph": Path(fgraph.__file__).parent,
            "fgraph_models": Path(fgraph_models.__file__).parent}
#: Third-party packages an optional extra installs; a module needing a missing one is skipped.
OPTIONAL = {"torch", "safetensors", "sionna", "mitsuba", "drjit", "h5py", "dask", "distributed",
            "pandas", "pyarrow", "jax", "websocket"}


def all_modules() -> dict[str, Path]:
    """Module name → source file, for every module of the two packages."""
    modules = {}
    for package, root in PACKAGES.items():
        for path in sorted(root.rglob("*.py")):
            parts = [package, *path.relative_to(root).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imported_modules(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of the two packages that module ``name`` imports anywhere in its source."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, *([node.module] if node.module else [])])
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                       for alias in node.names]
        else:
            targets = []
        found.update(t for t in targets if t in modules and t != name)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text(), str(path)))
    return found


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return cycles


def test_the_cycle_finder_finds_a_hidden_cycle(tmp_path: Path) -> None:
    """The check itself: a cycle made only of imports inside functions is found."""
    (tmp_path / "a.py").write_text("def f():\n    from pkg import b\n")
    (tmp_path / "b.py").write_text("import pkg.c\n")
    (tmp_path / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                   "    import pkg.a\ndef g():\n    from . import a\n")
    (tmp_path / "d.py").write_text("if TYPE_CHECKING:\n    import pkg.a\n")
    modules = {f"pkg.{n}": tmp_path / f"{n}.py" for n in "abcd"}
    graph = {name: imported_modules(name, path, modules) for name, path in modules.items()}
    assert graph["pkg.d"] == set()
    assert import_cycles(graph) == [["pkg.a", "pkg.b", "pkg.c"]]


def test_no_import_cycles() -> None:
    modules = all_modules()
    graph = {name: imported_modules(name, path, modules) for name, path in modules.items()}
    cycles = import_cycles(graph)
    assert not cycles, "import cycles (through any import statement): " + "; ".join(
        " <-> ".join(c) for c in cycles)


#: Run in a fresh interpreter: third-party libraries are loaded once (they are not what is
#: tested, and loading torch or Sionna ~100 times would take minutes), then each module of ours
#: is imported in a child forked from that state, which has imported nothing of ours.
_DRIVER = r"""
import importlib, json, os, sys
for lib in ("numpy", "scipy", "networkx", "matplotlib.pyplot", "jax", "tqdm", "h5py", "torch",
            "safetensors", "pandas", "dask", "distributed", "sionna.rt", "graphviz"):
    try:
        importlib.import_module(lib)
    except Exception:
        pass
assert not [m for m in sys.modules if m.split(".")[0] in ("fgraph", "fgraph_models")]
for name in sys.argv[1:]:
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(read)
        try:
            importlib.import_module(name)
            message = ""
        except BaseException as err:
            message = f"{type(err).__name__}: {err}"
        os.write(write, message.encode())
        os._exit(0)
    os.close(write)
    with os.fdopen(read) as handle:
        message = handle.read()
    os.waitpid(pid, 0)
    print(json.dumps([name, message]), flush=True)
"""


def test_every_module_imports_alone() -> None:
    import json

    names = sorted(all_modules())
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, "-c", _DRIVER, *names], capture_output=True,
                          text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    outcomes = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("[")]
    assert [name for name, _ in outcomes] == names
    failed, skipped = [], []
    for name, message in outcomes:
        if not message:
            continue
        missing = message.split("'")[1].split(".")[0] if "No module named" in message else ""
        (skipped if missing in OPTIONAL else failed).append(f"{name}: {message}")
    assert not failed, "modules that do not import alone:\n" + "\n".join(failed)
    if skipped:
        pytest.skip("optional dependencies missing for: " + "; ".join(skipped))
