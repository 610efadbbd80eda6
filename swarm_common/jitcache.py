"""numba's on-disk cache for compiled functions that call compiled functions of other files.

numba keys a cached function on its own source file only: a function of `stacked.py` that
calls `batch_kernels.advance` keeps the machine code of the old `advance` after
`batch_kernels.py` changes, and the compiled runner would silently step an outdated engine
(numba also freezes the global constants a function reads, e.g. a table imported from
another file, into its machine code). So every cached function of the project's packages
depends on every project file its own file imports, directly or not (`project_imports`: read
from the import statements, so none can be forgotten): its cache entry goes stale when any
of them changes (the stamp numba compares is then the hash of all of them). This
over-approximates (a change to an imported file that the kernel does not use recompiles it
too), which costs a compile, never a wrong result. `depends_on(__file__, module, ...)` adds
files that the imports do not show (none in the project today).

Where: with `SWARM_JIT_CACHE` set (`./swarm` sets it: `toolchain.jit_cache_dir()`, a folder
under the user's cache keyed on the lock file, Python and numba), a project file's entries
are kept there under the file's path relative to the checkout, and stamped with the hash of
the contents of the file and its dependencies rather than numba's (modification time, size):
so a fresh clone of the same sources, or another checkout of them, loads what an earlier one
compiled instead of compiling again (about 2.5 minutes of a clean test run). Without it,
numba's own place (`__pycache__` beside the source) and stamp are used, with the
dependencies added.

This uses numba's cache-locator hook (`numba.core.caching.CacheImpl._locator_classes`),
an internal of numba 0.68 (the pinned version); `tests/repro/test_stacked.py` checks it.
"""

from __future__ import annotations

import ast
import hashlib
import os
import tempfile
from collections.abc import Iterator
from functools import cache
from pathlib import Path
from types import ModuleType
from typing import Any

from numba.core import caching

from swarm_common.layout import PACKAGES

__all__ = ["depends_on", "imported_files", "project_imports"]

_DEPENDENCIES: dict[str, tuple[str, ...]] = {}
ROOT = Path(__file__).resolve().parent.parent


@cache
def _module_file(name: str, root: Path) -> str | None:
    base = root.joinpath(*name.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return os.path.realpath(candidate)
    return None


def imported_files(path: str, root: Path = ROOT,
                   packages: tuple[str, ...] = PACKAGES) -> set[str]:
    """The files of `packages` (under `root`) that `path`'s import statements name (anywhere
    in it: under TYPE_CHECKING and in functions too), with the packages they pass through
    (``import a.b.c`` runs a/__init__.py and a/b/__init__.py). Also what the layering test
    reads the project's import graph with."""
    return set(_imported_files(os.path.realpath(path), root, packages))


def _imports(body: list[Any]) -> Iterator[ast.Import | ast.ImportFrom]:
    """The import statements of `body`, at any depth: only statements are walked (import is
    one, and none sits inside an expression), not every node of the tree as `ast.walk` does,
    which took 0.06 CPU s of every process that defines kernels (36,000 nodes)."""
    for node in body:
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
            continue
        for field in ("body", "orelse", "finalbody", "handlers", "cases"):
            inner = getattr(node, field, None)
            if isinstance(inner, list):
                yield from _imports(inner)


@cache
def _imported_files(path: str, root: Path, packages: tuple[str, ...]) -> frozenset[str]:
    """`imported_files`, parsed once per process: the closures of a process's kernel files
    overlap (an agent's 29 cached functions in 6 files walked 14 files 54 times)."""
    tree = ast.parse(Path(path).read_bytes(), filename=path)
    here = Path(path).resolve().relative_to(root).with_suffix("").parts
    names: list[str] = []
    for node in _imports(tree.body):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the file's package
                package = here[:-1]  # a module's package; an __init__'s own (here ends "__init__")
                package = package[:len(package) - (node.level - 1)]
                base = ".".join([*package, *([base] if base else [])])
            names += [base] + [f"{base}.{a.name}" for a in node.names]
    files = set()
    for name in names:
        parts = name.split(".")
        if parts[0] not in packages:
            continue
        for k in range(1, len(parts) + 1):
            file = _module_file(".".join(parts[:k]), root)
            if file is not None:
                files.add(file)
    return frozenset(files)


def project_imports(path: str, root: Path = ROOT,
                    packages: tuple[str, ...] = PACKAGES) -> tuple[str, ...]:
    """Every file of `packages` (under `root`) that `path` imports, directly or through the
    files it imports (static: their import statements, also those under TYPE_CHECKING or in
    functions), `path` itself not included; sorted."""
    start = os.path.realpath(path)
    seen: set[str] = set()
    todo = [start]
    while todo:
        file = todo.pop()
        if file in seen:
            continue
        seen.add(file)
        todo += sorted(imported_files(file, root, packages) - seen)
    return tuple(sorted(seen - {start}))


@cache
def _dependencies_of(py_file: str) -> tuple[str, ...] | None:
    """The files a cached function of `py_file` depends on; None outside the project."""
    path = os.path.realpath(py_file)
    extra = _DEPENDENCIES.get(path)
    try:
        Path(path).relative_to(ROOT)
    except ValueError:
        return extra
    return tuple(sorted({*project_imports(path), *(extra or ())}))


class _WithDependencies(caching._CacheLocator):
    """numba's own locator for the function, with a stamp that covers its dependencies."""

    def __init__(self, inner: Any, dependencies: tuple[str, ...], source: str,
                 shared: Path | None) -> None:
        self._inner = inner
        self._dependencies = dependencies
        self._source = source
        self._shared = shared  # the folder in the shared cache, or None: numba's own

    def ensure_cache_path(self) -> None:
        if self._shared is None:
            self._inner.ensure_cache_path()
            return
        self._shared.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=self._shared).close()  # writable, as numba's own check

    def get_cache_path(self) -> Any:
        return self._inner.get_cache_path() if self._shared is None else str(self._shared)

    def get_source_stamp(self) -> Any:
        if self._shared is None:  # numba's stamp (mtime, size), with the dependencies
            digest = hashlib.sha256(repr(self._inner.get_source_stamp()).encode())
        else:  # contents only: the same sources in another checkout have the same stamp
            digest = hashlib.sha256(Path(self._source).read_bytes())
        for path in self._dependencies:
            digest.update(Path(path).read_bytes())
        return digest.hexdigest()

    def get_disambiguator(self) -> Any:
        return self._inner.get_disambiguator()

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> _WithDependencies | None:
        dependencies = _dependencies_of(py_file)
        if dependencies is None:
            return None
        for locator in caching.CacheImpl._locator_classes:
            if locator is cls:
                continue
            inner = locator.from_function(py_func, py_file)  # type: ignore[attr-defined]
            if inner is not None:
                return cls(inner, dependencies, os.path.realpath(py_file),
                           _shared_folder(py_file))
        return None


def _shared_folder(py_file: str) -> Path | None:
    """The folder of `py_file`'s entries in the shared cache (`SWARM_JIT_CACHE`), or None."""
    root = os.environ.get("SWARM_JIT_CACHE")
    if not root:
        return None
    try:
        relative = Path(os.path.realpath(py_file)).relative_to(ROOT)
    except ValueError:
        return None
    return Path(root) / relative.parent


def depends_on(path: str, *modules: ModuleType) -> None:
    """Cached numba functions defined in the file `path` from now on also depend on
    `modules` (beyond the project files it imports, which they always depend on)."""
    files = tuple(os.path.realpath(str(m.__file__)) for m in modules)
    _DEPENDENCIES[os.path.realpath(path)] = files
    _dependencies_of.cache_clear()
    install()


def install() -> None:
    """Put the locator first in numba's list (once): from then on every cached function of
    the project's files depends on what they import."""
    if _WithDependencies not in caching.CacheImpl._locator_classes:
        caching.CacheImpl._locator_classes.insert(0, _WithDependencies)  # type: ignore[arg-type]


install()
