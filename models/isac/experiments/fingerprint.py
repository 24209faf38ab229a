"""Code fingerprints: a hash of the source of the modules a piece of work runs, for cache keys.

A cached result (a shard, a pipeline stage, a sweep point) is only valid for the code that made
it. :func:`code_fingerprint` hashes the source text of the given modules and of every module of
``fgraph`` and ``fgraph_models`` they import, directly or not, at module level or inside
functions (read from the import statements, nothing is imported). A change to the planner thus
changes the fingerprint of the closed-loop work that imports it, but not that of the ray tracing
or the training, which do not.

Code that is looked up by name at run time (a sensor chosen by its registry name, a factory
written as ``module:function``) is not an import statement: name its module among the roots.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
from collections.abc import Iterable
from pathlib import Path

__all__ = ["code_fingerprint", "file_fingerprint", "module_closure", "own_modules"]

#: Top-level packages whose source counts (third-party code is covered by the recorded versions).
OWN_PACKAGES = ("fgraph", "fgraph_models")


@functools.cache
def _package_root(package: str) -> Path | None:
    spec = importlib.util.find_spec(package)  # a top-level name: nothing is imported
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


@functools.cache
def _source_file(name: str) -> Path | None:
    """The source file of module ``name`` of our packages, found without importing anything."""
    top, *rest = name.split(".")
    if top not in OWN_PACKAGES or (root := _package_root(top)) is None:
        return None
    base = root.joinpath(*rest)
    for candidate in (base / "__init__.py", base.with_suffix(".py") if rest else None):
        if candidate is not None and candidate.is_file():
            return candidate
    return None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


@functools.cache
def _imports(name: str, path: Path) -> frozenset[str]:
    """Module names of our packages that ``name``'s source imports (any import statement)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, *([node.module] if node.module else [])])
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_bytes(), str(path)))
    return frozenset(m for m in found if m != name and _source_file(m) is not None)


def module_closure(roots: Iterable[str]) -> dict[str, Path]:
    """Module name → source file of ``roots``, every module of ours they import (followed), and
    the packages above those modules (their ``__init__`` source counts, but the re-exports it
    imports are not followed: a package's public names do not make its submodules part of every
    piece of work that lives under it)."""
    todo = list(roots)
    seen: dict[str, Path] = {}
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = _source_file(name)
        if path is None:
            raise ValueError(f"code_fingerprint: {name!r} is not a module of "
                             f"{' or '.join(OWN_PACKAGES)} with a source file")
        seen[name] = path
        todo.extend(_imports(name, path))
    parents = {".".join(n.split(".")[:i]) for n in seen for i in range(1, n.count(".") + 1)}
    for parent in parents - set(seen):
        path = _source_file(parent)
        if path is not None:
            seen[parent] = path
    return dict(sorted(seen.items()))


def file_fingerprint(module: str, length: int = 16) -> str:
    """Hex SHA-256 of one module's source alone (its imports not followed); ``""`` for a module
    outside ``fgraph``/``fgraph_models``."""
    path = _source_file(module)
    if path is None:
        return ""
    return hashlib.sha256(path.read_bytes()).hexdigest()[:length]


def own_modules(*objects: object) -> list[str]:
    """The modules of ``fgraph``/``fgraph_models`` that define ``objects`` (their classes);
    objects defined elsewhere (a user's own sensor) are not fingerprinted."""
    names = []
    for obj in objects:
        module = getattr(type(obj), "__module__", "") or ""
        if module.split(".")[0] in OWN_PACKAGES and _source_file(module) is not None:
            names.append(module)
    return names


def code_fingerprint(roots: Iterable[str], length: int = 16) -> str:
    """Hex SHA-256 over the names and source bytes of :func:`module_closure` of ``roots``."""
    digest = hashlib.sha256()
    for name, path in module_closure(roots).items():
        data = path.read_bytes()
        digest.update(f"{name}\0{len(data)}\0".encode())
        digest.update(data)
    return digest.hexdigest()[:length]
