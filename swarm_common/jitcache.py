"""numba's on-disk cache for compiled functions that call compiled functions of other files.

numba keys a cached function on its own source file only: a function of `stacked.py` that
calls `batch_kernels.advance` keeps the machine code of the old `advance` after
`batch_kernels.py` changes, and the compiled runner would silently step an outdated engine.
`depends_on(__file__, module, ...)`, called by a module before its ``@njit(cache=True)``
functions are defined, makes their cache entries stale when any of those modules' source
changes too (the stamp numba compares is then the hash of all of them).

This uses numba's cache-locator hook (`numba.core.caching.CacheImpl._locator_classes`),
an internal of numba 0.68 (the pinned version); `tests/repro/test_stacked.py` checks it.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from types import ModuleType
from typing import Any

from numba.core import caching

__all__ = ["depends_on"]

_DEPENDENCIES: dict[str, tuple[str, ...]] = {}


class _WithDependencies(caching._CacheLocator):
    """numba's own locator for the function, with a stamp that covers its dependencies."""

    def __init__(self, inner: Any, dependencies: tuple[str, ...]) -> None:
        self._inner = inner
        self._dependencies = dependencies

    def ensure_cache_path(self) -> None:
        self._inner.ensure_cache_path()

    def get_cache_path(self) -> Any:
        return self._inner.get_cache_path()

    def get_source_stamp(self) -> Any:
        digest = hashlib.sha256(repr(self._inner.get_source_stamp()).encode())
        for path in self._dependencies:
            digest.update(Path(path).read_bytes())
        return digest.hexdigest()

    def get_disambiguator(self) -> Any:
        return self._inner.get_disambiguator()

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> _WithDependencies | None:
        dependencies = _DEPENDENCIES.get(os.path.realpath(py_file))
        if dependencies is None:
            return None
        for locator in caching.CacheImpl._locator_classes:
            if locator is cls:
                continue
            inner = locator.from_function(py_func, py_file)  # type: ignore[attr-defined]
            if inner is not None:
                return cls(inner, dependencies)
        return None


def depends_on(path: str, *modules: ModuleType) -> None:
    """Cached numba functions defined in the file `path` from now on depend on `modules`."""
    files = tuple(os.path.realpath(str(m.__file__)) for m in modules)
    _DEPENDENCIES[os.path.realpath(path)] = files
    if _WithDependencies not in caching.CacheImpl._locator_classes:
        caching.CacheImpl._locator_classes.insert(0, _WithDependencies)
