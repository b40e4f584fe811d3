"""numba's cache of flexforce's compiled functions, stamped by all of them.

numba keys a cached function on its own source file only. A kernel whose
file is unchanged while a function it calls in another module has changed
(the Newton-Euler passes of ``robot.py``, which the plant, the observer and
the IDM call) would load machine code compiled with the old callee, which
numba linked into it. :class:`PackageStampLocator`, registered ahead of
numba's own locators by :func:`register` when :mod:`flexforce.blocks` is
imported, adds to the stamp of every function defined in flexforce's
sources the digest of all of those sources that define compiled
functions: editing any of them compiles every flexforce function again,
once. Functions defined outside flexforce (a block of your own) are left
to numba's locators.

Where none of numba's locators can write (a read-only installation whose
user has no writable cache directory), flexforce's functions are cached
under the system's temporary directory rather than failing to import.
"""

from __future__ import annotations

import functools
import hashlib
import os
import tempfile
from pathlib import Path

from numba.core import caching

__all__ = ["PackageStampLocator", "compiled_sources_digest", "register"]

_CacheImpl = caching.CacheImpl
# numba 0.68 made the locator classes public; earlier releases name them
# with a leading underscore.
_UserProvided = (getattr(caching, "UserProvidedCacheLocator", None)
                 or caching._UserProvidedCacheLocator)

PACKAGE_DIRECTORIES = tuple(
    Path(__file__).resolve().parent.parent / name
    for name in ("blocks", "diagrams", "analysis"))
"""Where flexforce's sources are (the packages ``flexforce.blocks``,
``.diagrams`` and ``.analysis``, installed side by side)."""


@functools.lru_cache(maxsize=None)
def compiled_sources_digest(directories=PACKAGE_DIRECTORIES):
    """SHA-256 of the Python files under `directories` that use numba.

    Parameters
    ----------
    directories : tuple of Path

    Returns
    -------
    str
        Hex digest of each such file's path (relative to its directory's
        parent) and content; files that do not mention ``njit`` are left
        out, so that editing the command line compiles nothing again.
    """
    digest = hashlib.sha256()
    for directory in directories:
        for path in sorted(Path(directory).rglob("*.py")):
            content = path.read_bytes()
            if b"njit" in content:
                digest.update(str(path.relative_to(directory.parent)).encode())
                digest.update(content)
    return digest.hexdigest()


def _in_package(py_file):
    try:
        path = Path(py_file).resolve()
    except OSError:
        return False
    return any(directory in path.parents for directory in PACKAGE_DIRECTORIES)


class _TemporaryLocator(_UserProvided):
    """numba's user-provided locator, rooted in the temporary directory."""

    def __init__(self, py_func, py_file):
        super().__init__(py_func, py_file)
        self._cache_path = os.path.join(
            tempfile.gettempdir(), f"flexforce-numba-{os.getuid()}",
            self.get_suitable_cache_subpath(py_file))

    @classmethod
    def from_function(cls, py_func, py_file):
        # Past the check for NUMBA_CACHE_DIR of the class it derives from.
        return super(_UserProvided, cls).from_function(py_func, py_file)


class PackageStampLocator(caching._CacheLocator):
    """The locator numba would choose, with flexforce's digest in its stamp.

    Parameters
    ----------
    inner : numba cache locator
        The one of numba's locators that takes the function.
    """

    # Marks this class in copies of this module too: sources imported under
    # a second name (``blocks.fuzzy`` beside ``flexforce.blocks.fuzzy``, as
    # ``pytest --doctest-modules blocks`` from a checkout does) register a
    # second class, which must not wrap this one, nor this one it.
    stamps_flexforce = True

    def __init__(self, inner):
        self._inner = inner

    def ensure_cache_path(self):
        self._inner.ensure_cache_path()

    def get_cache_path(self):
        return self._inner.get_cache_path()

    def get_source_stamp(self):
        return self._inner.get_source_stamp(), compiled_sources_digest()

    def get_disambiguator(self):
        return self._inner.get_disambiguator()

    @classmethod
    def from_function(cls, py_func, py_file):
        if not _in_package(py_file):
            return None
        for locator_class in [*_CacheImpl._locator_classes,
                              _TemporaryLocator]:
            if getattr(locator_class, "stamps_flexforce", False):
                continue
            inner = locator_class.from_function(py_func, py_file)
            if inner is not None:
                return cls(inner)
        return None


def register():
    """Put :class:`PackageStampLocator` ahead of numba's locators, once."""
    if PackageStampLocator not in _CacheImpl._locator_classes:
        _CacheImpl._locator_classes.insert(0, PackageStampLocator)
