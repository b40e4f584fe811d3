"""Prepared runs of a scenario, kept so that a repeated run skips the diagram.

A run of a scenario with the compiled engine builds the python-control
diagram, compiles it (or loads its machine code from the engine's cache)
and computes the task's initial state; only then does it simulate. Building
the diagram needs python-control, whose import alone takes 2.4 to 3.4 s on
the reference machine, more than the rest of a cached launch together. What
the simulation needs is the :class:`~flexforce.analysis.engine.CompiledDiagram`
and the initial state, and both are determined by the scenario and by the
code that turns it into a diagram. So :func:`store` pickles them (the
compiled diagram pickles without python-control's objects) under a key of
everything that determines them, and :func:`load` gives them back to a
later run of the same scenario, which then imports neither python-control
nor the diagram's builder before it simulates.

The key (:func:`run_key`) covers the scenario (all of it but the horizon,
which changes neither the diagram nor the start), the source of every
flexforce module and the versions of Python, numpy, numba, scipy and
python-control. Any change there misses the cache, and the run builds the
diagram as before. A record that cannot be used (its machine code cleared
from the engine's cache, a truncated or altered file: a record starts with
the SHA-256 of the rest) is a miss too, and one that cannot be written (a
read-only or full cache) is skipped with a warning.

Every edit of a scenario makes a new record (about 0.2 MB), so
:func:`store` keeps only the :data:`KEPT_RECORDS` most recently used ones;
:func:`load` marks a record used.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib.metadata
import importlib.util
import os
import pickle
import sys
import time
from pathlib import Path

__all__ = ["run_key", "load", "store", "record_path", "KEPT_RECORDS",
           "STALE_PARTIAL"]

_FORMAT = 2
"""Bumped when what a record holds changes."""

_DIGEST_SIZE = 32
"""Bytes of the SHA-256 of the pickle that a record file starts with."""

KEPT_RECORDS = 64
"""How many records :func:`store` keeps, the most recently used."""

STALE_PARTIAL = 3600.0
"""Age, s, beyond which :func:`store` removes a partial record file (its
writer crashed: one writes for well under a second)."""

_PACKAGES = ("flexforce.blocks", "flexforce.diagrams", "flexforce.analysis")
_VERSIONED = ("numpy", "numba", "scipy", "control")


def _source_digest():
    digest = hashlib.sha256()
    for package in _PACKAGES:
        spec = importlib.util.find_spec(package)
        for root in spec.submodule_search_locations:
            for path in sorted(Path(root).rglob("*.py")):
                digest.update(f"{package}/{path.relative_to(root)}\0".encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()


def run_key(scenario):
    """The key of a prepared run of `scenario`: a SHA-256 hex digest.

    Parameters
    ----------
    scenario : Scenario

    Returns
    -------
    str
    """
    timeless = dataclasses.replace(
        scenario, task=dataclasses.replace(scenario.task, horizon=1.0))
    versions = [sys.version] + [importlib.metadata.version(name)
                                for name in _VERSIONED]
    text = "\n".join([str(_FORMAT), *versions, _source_digest(),
                      timeless.to_toml()])
    return hashlib.sha256(text.encode()).hexdigest()


def record_path(scenario, cache_dir=None):
    """Where the prepared run of `scenario` is kept.

    Under ``runs/`` in the engine's cache directory
    (:func:`~flexforce.analysis.engine.cache_directory`) by default.
    """
    if cache_dir is None:
        from .engine.codegen import cache_directory
        cache_dir = cache_directory()
    return Path(cache_dir) / "runs" / f"{run_key(scenario)}.pickle"


def store(scenario, compiled, initial, cache_dir=None):
    """Keep a prepared run of `scenario` for later runs.

    The records beyond the :data:`KEPT_RECORDS` most recently used ones
    are removed, and so are the partial files of writers that stopped
    more than :data:`STALE_PARTIAL` seconds ago. The record is optional: if
    it cannot be written (a read-only or full cache), a warning says so
    and the run goes on without it.

    Parameters
    ----------
    scenario : Scenario
    compiled : CompiledDiagram
        ``hybrid_force_position(scenario)`` compiled for its task.
    initial : ndarray
        The task's initial state.
    cache_dir : path, optional

    Returns
    -------
    Path or None
        The record written; None if it could not be.
    """
    path = record_path(scenario, cache_dir)
    payload = pickle.dumps({"compiled": compiled, "initial": initial},
                           protocol=pickle.HIGHEST_PROTOCOL)
    partial = path.with_suffix(f".{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(partial, "wb") as handle:
            handle.write(hashlib.sha256(payload).digest())
            handle.write(payload)
        os.replace(partial, path)
    except OSError as error:
        print(f"flexforce: warning: cannot keep the prepared run in "
              f"{path.parent} ({error.strerror or error}); later runs of "
              f"this scenario build its diagram again (set "
              f"FLEXFORCE_CACHE_DIR to a writable directory to keep it)",
              file=sys.stderr, flush=True)
        return None
    finally:
        with contextlib.suppress(OSError):
            partial.unlink(missing_ok=True)
    _prune(path.parent)
    return path


def _prune(directory):
    def last_use(record):
        try:
            return record.stat().st_mtime
        except OSError:       # removed meanwhile by another run's pruning
            return 0.0

    # Removal is tidying, not needed by the run: one that fails (another
    # run's pruning was first, say) is left to the next.
    stale = time.time() - STALE_PARTIAL
    for partial in directory.glob("*.tmp"):
        if last_use(partial) < stale:
            with contextlib.suppress(OSError):
                partial.unlink(missing_ok=True)
    records = sorted(directory.glob("*.pickle"), key=last_use, reverse=True)
    for record in records[KEPT_RECORDS:]:
        with contextlib.suppress(OSError):
            record.unlink(missing_ok=True)


def load(scenario, cache_dir=None):
    """The prepared run of `scenario` that :func:`store` kept, if any.

    Parameters
    ----------
    scenario : Scenario
    cache_dir : path, optional

    Returns
    -------
    (CompiledDiagram, ndarray) or None
        The compiled diagram, its machine code loaded (its
        ``compile_time`` is the time taken to load the record), and the
        initial state; None if there is no usable record.
    """
    start = time.perf_counter()
    path = record_path(scenario, cache_dir)
    try:
        record = _unpickle(path.read_bytes())
    # Whatever stops a record from loading (there is none, most often), the
    # run can still be prepared from scratch, and its record replaces this.
    except Exception:
        return None
    try:
        os.utime(path)
    except OSError:           # a read-only cache still serves its records
        pass
    compiled = record["compiled"]
    compiled.compile_time = time.perf_counter() - start
    compiled.from_cache = True
    return compiled, record["initial"]


def _unpickle(data):
    """The record in `data`, a record file's bytes.

    Raises
    ------
    ValueError
        If the pickle does not hash to the digest before it (a flipped bit
        could otherwise unpickle to other numbers): checked before
        unpickling, which loads the machine code.
    """
    digest, payload = data[:_DIGEST_SIZE], data[_DIGEST_SIZE:]
    if hashlib.sha256(payload).digest() != digest:
        raise ValueError("the record does not hash to its digest")
    return pickle.loads(payload)
