"""The blocks' kernels compiled by helper processes on a diagram's first use.

numba compiles one function at a time, in one thread, and the kernels of
the paper's diagram take most of a first, uncached compilation. Their
machine code goes to numba's on-disk cache (``cache=True``), which other
processes read, so helper processes can compile some of them meanwhile:
this process and its helpers take the kernels one at a time from a shared
list, each claiming a kernel by creating a file named after its index
(``O_EXCL``, so that exactly one process compiles it), this process from
the front and each helper from its own place in the list; this process
then loads the helpers' kernels from numba's cache. A helper that fails
only leaves its kernels to this process, which compiles whatever it
cannot load.
"""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
import tempfile
import warnings

import numba
from numba import types

SIGNATURE = (types.float64, types.float64[::1], types.float64[::1],
             types.float64[::1])
"""The types a kernel ``f(t, x, u, params)`` is called with."""

MAX_HELPERS = 3
"""At most this many helper processes. Each first imports numba and
python-control (about 2 s) and compiles for itself the functions that its
kernels share with others', while the paper's diagram has 14 kernels, the
largest a quarter of their compilation; one helper (on 2 CPUs) is what has
been measured."""

HELPER_TIMEOUT = 600.0
"""Seconds to wait for the helpers before compiling their share here."""


def _claim(claims, index, owner):
    """Claim kernel `index` for `owner`; False if another process has it."""
    try:
        descriptor = os.open(os.path.join(claims, str(index)),
                             os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return False
    os.write(descriptor, owner.encode())
    os.close(descriptor)
    return True


def _owner(claims, index):
    with open(os.path.join(claims, str(index))) as file:
        return file.read()


def _references(kernels):
    """'module:qualname' of each kernel, or None where a new process cannot
    import it (a kernel of ``__main__``)."""
    references = []
    for kernel in kernels:
        module = kernel.py_func.__module__
        references.append(None if module == "__main__" else
                          f"{module}:{kernel.py_func.__qualname__}")
    return references


def _cpus():
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def default_helpers():
    """Helper processes used by default.

    ``$FLEXFORCE_COMPILE_HELPERS`` if set (0 turns them off, for instance
    where processes are counted), else one per further CPU, up to
    :data:`MAX_HELPERS`.

    Raises
    ------
    ValueError
        If ``$FLEXFORCE_COMPILE_HELPERS`` is not a whole number >= 0.
    """
    chosen = os.environ.get("FLEXFORCE_COMPILE_HELPERS", "").strip()
    if chosen:
        if not chosen.isdigit():
            raise ValueError(
                f"FLEXFORCE_COMPILE_HELPERS: {chosen!r} is not a whole "
                f"number >= 0 (the helper processes compiling kernels)")
        return int(chosen)
    return max(0, min(_cpus() - 1, MAX_HELPERS))


def compile_kernels(kernels, helpers=None):
    """Compile `kernels` for :data:`SIGNATURE`, sharing them with helpers.

    Parameters
    ----------
    kernels : list of numba dispatchers
        Compiled with ``cache=True``; duplicates are compiled once.
    helpers : int, optional
        Helper processes to start; :func:`default_helpers` by default. With
        0, or when every kernel is already compiled in this process, the
        kernels compile here alone.

    Returns
    -------
    int
        The number of kernels the helpers compiled.
    """
    unique = list({id(kernel): kernel for kernel in kernels}.values())
    pending = [k for k in unique if SIGNATURE not in k.overloads]
    helpers = default_helpers() if helpers is None else int(helpers)
    if helpers < 0:
        raise ValueError(f"helpers: {helpers} must be 0 or more")
    helpers = min(helpers, len(pending) - 1)
    references = _references(pending)
    if helpers <= 0 or not sys.executable or all(
            reference is None for reference in references):
        for kernel in pending:
            kernel.compile(SIGNATURE)
        return 0
    claims = tempfile.mkdtemp(prefix="flexforce-claims-")
    processes = []
    try:
        for h in range(helpers):
            processes.append(_start_helper(
                claims, len(pending) * (h + 1) // (helpers + 1), references))
        for index, kernel in enumerate(pending):
            if references[index] is None or _claim(claims, index, "main"):
                kernel.compile(SIGNATURE)
        theirs = [i for i, reference in enumerate(references)
                  if reference and _owner(claims, i) != "main"]
        _finish(processes, waiting=bool(theirs))
        for index in theirs:
            # Loaded from numba's cache, or compiled here if a helper failed.
            pending[index].compile(SIGNATURE)
        return len(theirs)
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.communicate()
        shutil.rmtree(claims, ignore_errors=True)


def _start_helper(claims, start, references):
    path = [os.path.abspath(p) if p else os.getcwd() for p in sys.path]
    environment = dict(os.environ, PYTHONPATH=os.pathsep.join(path),
                       NUMBA_OPT=str(int(numba.config.OPT)))
    if numba.config.CACHE_DIR:
        environment["NUMBA_CACHE_DIR"] = numba.config.CACHE_DIR
    return subprocess.Popen(
        [sys.executable, "-c", _HELPER_COMMAND, claims, str(start),
         *[reference or "" for reference in references]],
        env=environment, stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _finish(processes, waiting):
    """Wait for helpers that claimed kernels; stop the others."""
    for process in processes:
        if not waiting:
            process.kill()
        try:
            _, errors = process.communicate(timeout=HELPER_TIMEOUT)
        except subprocess.TimeoutExpired:
            process.kill()
            _, errors = process.communicate()
            errors = (errors or "") + (f"\nstopped after {HELPER_TIMEOUT:g} "
                                       f"s without finishing")
        if waiting and process.returncode:
            warnings.warn(
                f"flexforce engine: a helper process compiling kernels "
                f"failed (exit status {process.returncode}); this process "
                f"compiles its share instead:\n{errors.strip()}",
                RuntimeWarning, stacklevel=3)


_HELPER_COMMAND = ("import sys; from flexforce.analysis.engine.parallel "
                   "import helper; sys.exit(helper(*sys.argv[1:]))")


def helper(claims, start, *references):
    """A helper process's work: compile the unclaimed kernels.

    Parameters
    ----------
    claims : str
        The directory of claim files.
    start : str or int
        Index in `references` to begin at; the helper wraps around.
    *references : str
        ``module:qualname`` of every kernel, ``""`` for one to leave.

    Returns
    -------
    int
        The exit status: 1 if a kernel failed to import or compile.
    """
    start = int(start)
    failed = False
    count = len(references)
    for offset in range(count):
        index = (start + offset) % count
        if not references[index] or not _claim(claims, index, "helper"):
            continue
        module, _, name = references[index].partition(":")
        try:
            kernel = importlib.import_module(module)
            for part in name.split("."):
                kernel = getattr(kernel, part)
            kernel.compile(SIGNATURE)
        except Exception as error:  # reported by the main process
            print(f"{references[index]}: {type(error).__name__}: {error}",
                  file=sys.stderr)
            failed = True
    return 1 if failed else 0
