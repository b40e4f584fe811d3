"""The blocks' kernels compiled by helper processes on a diagram's first use.

numba compiles one function at a time, in one thread, and the kernels of
the paper's diagram take most of a first, uncached compilation. Their
machine code goes to numba's on-disk cache (``cache=True``), which other
processes read, so helper processes can compile some of them meanwhile:
this process and its helpers take the kernels one at a time from a shared
list, each claiming a kernel by creating a file named after its index
(``O_EXCL``, so that exactly one process compiles it), this process from
the front and each helper from its own place in the list; this process
then loads the helpers' kernels from numba's cache, waiting only until
each of them has written ``INDEX.done``. A helper that fails only leaves
its kernels to this process, which compiles whatever it cannot load.

The helpers then go on to a prefetch list, functions the caller runs
after the compilation (a task's initial state), while this process
compiles the fused loop; without one, they stop with the kernels.
"""

from __future__ import annotations

import atexit
import importlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings

import numba
from numba import types
from numba.core import sigutils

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


def compile_kernels(kernels, helpers=None, prefetch=()):
    """Compile `kernels` for :data:`SIGNATURE`, sharing them with helpers.

    Parameters
    ----------
    kernels : list of numba dispatchers
        Compiled with ``cache=True``; duplicates are compiled once.
    helpers : int, optional
        Helper processes to start; :func:`default_helpers` by default. With
        0, or when every kernel is already compiled in this process, the
        kernels compile here alone.
    prefetch : sequence of (dispatcher, str), optional
        Further functions (``cache=True``), each with a numba signature
        string, that the helpers compile into numba's cache after the
        kernels while this process goes on without waiting for them; the
        caller that needs one later loads it from the cache if a helper
        has finished it, and compiles it itself otherwise.

    Returns
    -------
    int
        The number of kernels the helpers compiled.
    """
    _reap()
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
    later = [f"{reference}|{signature}" for reference, (function, signature)
             in zip(_references([f for f, _ in prefetch]), prefetch)
             if reference and sigutils.normalize_signature(signature)[0]
             not in function.overloads]
    claims = tempfile.mkdtemp(prefix="flexforce-claims-")
    processes = []
    try:
        for h in range(helpers):
            processes.append(_start_helper(
                claims, h, len(pending) * (h + 1) // (helpers + 1),
                references, later))
        for index, kernel in enumerate(pending):
            if references[index] is None or _claim(claims, index, "main"):
                kernel.compile(SIGNATURE)
        theirs = [i for i, reference in enumerate(references)
                  if reference and _owner(claims, i) != "main"]
        _wait(claims, theirs, processes)
        for index in theirs:
            # Loaded from numba's cache, or compiled here if a helper failed.
            pending[index].compile(SIGNATURE)
        return len(theirs)
    finally:
        _BACKGROUND.append((processes, claims))
        if not later:
            _reap()


# Helpers still at their prefetch list, with their claims directory; the
# next compile_kernels, or the end of this process, stops them (their work
# only fills numba's cache).
_BACKGROUND = []


def _reap():
    while _BACKGROUND:
        processes, claims = _BACKGROUND.pop()
        for process in processes:
            if process.poll() is None:
                process.kill()
            process.wait()
        shutil.rmtree(claims, ignore_errors=True)


atexit.register(_reap)


def _start_helper(claims, number, start, references, later):
    path = [os.path.abspath(p) if p else os.getcwd() for p in sys.path]
    environment = dict(os.environ, PYTHONPATH=os.pathsep.join(path),
                       NUMBA_OPT=str(int(numba.config.OPT)))
    if numba.config.CACHE_DIR:
        environment["NUMBA_CACHE_DIR"] = numba.config.CACHE_DIR
    with open(os.path.join(claims, f"helper-{number}.log"), "w") as log:
        return subprocess.Popen(
            [sys.executable, "-c", _HELPER_COMMAND, claims, str(start),
             *[reference or "" for reference in references], _THEN, *later],
            env=environment, stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=log)


def _wait(claims, theirs, processes):
    """Wait until the helpers have finished the kernels they claimed.

    A helper writes ``INDEX.done`` after each kernel, holding the error if
    it failed; a helper that exits, or overruns :data:`HELPER_TIMEOUT`,
    leaves the rest to this process. Failures are warned about.
    """
    deadline = time.monotonic() + HELPER_TIMEOUT
    done = [os.path.join(claims, f"{i}.done") for i in theirs]
    while not all(os.path.exists(path) for path in done):
        if all(process.poll() is not None for process in processes):
            break
        if time.monotonic() > deadline:
            for process in processes:
                process.kill()
            break
        time.sleep(0.01)
    errors = []
    for path in done:
        if os.path.exists(path):
            with open(path) as file:
                errors.append(file.read().strip())
    for number, process in enumerate(processes):
        if process.poll() not in (None, 0):
            with open(os.path.join(claims, f"helper-{number}.log")) as log:
                errors.append(f"helper {number} stopped with exit status "
                              f"{process.returncode}: {log.read().strip()}")
    errors = [error for error in errors if error]
    if errors:
        warnings.warn(
            "flexforce engine: a helper process could not compile kernels; "
            "this process compiles them instead:\n" + "\n".join(errors),
            RuntimeWarning, stacklevel=3)


_THEN = "--then"

_HELPER_COMMAND = ("import sys; from flexforce.analysis.engine.parallel "
                   "import helper; sys.exit(helper(*sys.argv[1:]))")


def _resolve(reference):
    module, _, name = reference.partition(":")
    function = importlib.import_module(module)
    for part in name.split("."):
        function = getattr(function, part)
    return function


def helper(claims, start, *arguments):
    """A helper process's work: the unclaimed kernels, then the prefetch.

    Parameters
    ----------
    claims : str
        The directory of claim files.
    start : str or int
        Index of the kernel to begin at; the helper wraps around.
    *arguments : str
        ``module:qualname`` of every kernel (``""`` for one to leave),
        then ``--then`` and ``module:qualname|signature`` of each function
        to compile afterwards.

    Returns
    -------
    int
        The exit status: 0, as failures are written to the ``.done`` files
        of their kernels (and a failed prefetch is left to the caller).
    """
    arguments = list(arguments)
    split = arguments.index(_THEN) if _THEN in arguments else len(arguments)
    references, later = arguments[:split], arguments[split + 1:]
    start = int(start)
    count = len(references)
    for offset in range(count):
        index = (start + offset) % count
        if not references[index] or not _claim(claims, index, "helper"):
            continue
        error = ""
        try:
            _resolve(references[index]).compile(SIGNATURE)
        except Exception as failure:
            error = f"{references[index]}: {type(failure).__name__}: {failure}"
        partial = os.path.join(claims, f"{index}.partial")
        with open(partial, "w") as file:
            file.write(error)
        os.replace(partial, os.path.join(claims, f"{index}.done"))
    for number, item in enumerate(later):
        if not _claim(claims, f"then-{number}", "helper"):
            continue
        reference, _, signature = item.partition("|")
        try:
            # As a tuple of types: numba's cache keys on what compile()
            # gets, and a call from Python asks for the tuple.
            _resolve(reference).compile(
                tuple(sigutils.normalize_signature(signature)[0]))
        except Exception:
            pass    # the caller compiles it when it needs it
    return 0
