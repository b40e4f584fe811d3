"""The blocks' kernels compiled by helper processes on a diagram's first use.

numba compiles one function at a time, in one thread, and the kernels of
the paper's diagram take most of a first, uncached compilation. Their
machine code goes to numba's on-disk cache (``cache=True``), which other
processes read, so helper processes can compile some of them meanwhile:
this process and its helpers take the kernels one at a time from a shared
list, each claiming a kernel by creating a file named after its index
(``O_EXCL``, so that exactly one process compiles it); this process then
loads the helpers' kernels from numba's cache, waiting only until each of
them has written ``INDEX.done``. A helper that fails only leaves its
kernels to this process, which compiles whatever it cannot load.

Each process first takes the kernels :func:`work_orders` gives it, then
the others' from the end of their lists. A process compiles for itself
every jitted function its kernels call (numba links their code into each
caller), so the orders keep kernels that call the same functions in one
process, largest first, and balance the processes by an estimate of the
compile time from the size of the functions' bytecode.

The helpers then go on to a prefetch list, functions the caller runs
after the compilation (a task's initial state), while this process
compiles the fused loop; without one, they stop with the kernels.

A program that is about to build and compile a diagram can start the
helpers first (:func:`.helpers.start_helpers`, as ``flexforce run``
does): they then compile the functions that building the diagram needs
(the IKM's path check) and import the block modules while this process
imports python-control and builds the diagram, and
:func:`compile_kernels` gives them their share as soon as it is called.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
import time
import types as pytypes
import warnings

import numpy as np
from numba import types
from numba.core import sigutils
from numba.core.registry import CPUDispatcher

from .helpers import (HELPER_TIMEOUT, assign, default_helpers, mark,
                      resolve, start_helper, stop_helpers, take_started)

SIGNATURE = (types.float64, types.float64[::1], types.float64[::1],
             types.float64[::1])
"""The types a kernel ``f(t, x, u, params)`` is called with."""

COMPILE_COST = (0.15, 7e-4)
"""Estimated compile time of a jitted function: a fixed part and a part
per byte of its bytecode (its nested functions included), in seconds of
the AMD EPYC of the README's Speed section, where a least-squares fit to
the 54 functions of the paper's diagram leaves 0.15 s rms (mean 0.42 s).
Only the ratios, among these and to :data:`HELPER_START_COST`, matter:
they balance the work orders."""


def _code_objects(code):
    yield code
    for constant in code.co_consts:
        if isinstance(constant, pytypes.CodeType):
            yield from _code_objects(constant)


def callees(function):
    """The jitted functions `function` refers to by a global name.

    Parameters
    ----------
    function : numba dispatcher

    Returns
    -------
    list of numba dispatchers
        In order of first mention, nested functions included.
    """
    found = {}
    namespace = function.py_func.__globals__
    for code in _code_objects(function.py_func.__code__):
        for name in code.co_names:
            value = namespace.get(name)
            if isinstance(value, CPUDispatcher):
                found.setdefault(id(value), value)
    return list(found.values())


def _closure(function, memo):
    """Ids of `function` and every jitted function it calls, transitively,
    each with its estimated compile time; 0 for one already compiled in
    this process (the helpers load it from numba's cache)."""
    key = id(function)
    if key not in memo:
        memo[key] = {}    # a placeholder that ends recursion in a cycle
        size = sum(len(code.co_code) for code in
                   _code_objects(function.py_func.__code__))
        cost = {key: 0.0 if function.overloads else
                COMPILE_COST[0] + COMPILE_COST[1] * size}
        for callee in callees(function):
            cost.update(_closure(callee, memo))
        memo[key] = cost
    return memo[key]


HELPER_START_COST = 1.5
"""Estimated time from starting a helper to its first compile (importing
numba and the block modules, which no longer import python-control), in
the units of :data:`COMPILE_COST`: 1.40 to 1.49 s measured there."""

EXHAUSTIVE_KERNELS = 16
"""Between two processes, up to this many kernels are split by trying
every split (2^16 of them: some 30 ms with numpy)."""


def work_orders(kernels, workers, pinned=(), delays=None):
    """Which kernels each of `workers` processes compiles first, in order.

    A process's work is the estimated compile time of its kernels and of
    every function they call, each counted once, after its start delay.
    The orders minimise the end of the last process's work, then the
    total: between two processes by trying every split, among more by a
    greedy assignment (largest kernel first, to the process whose work
    would end earliest with it) improved by moving single kernels.

    Parameters
    ----------
    kernels : list of numba dispatchers
    workers : int
        Processes, this one first.
    pinned : collection of int, optional
        Indices of kernels that only the first process can compile.
    delays : list of float, optional
        When each process starts, in the units of :data:`COMPILE_COST`;
        all at once by default.

    Returns
    -------
    list of list of int
        Indices into `kernels`, one list per process, largest first.
    """
    memo = {}
    closures = [_closure(kernel, memo) for kernel in kernels]
    sizes = [sum(closure.values()) for closure in closures]
    delays = np.asarray(delays if delays is not None else [0.0] * workers,
                        dtype=float)
    # Each function: its cost, and a bit per kernel that calls it.
    functions = {}
    for index, closure in enumerate(closures):
        for key, cost in closure.items():
            functions[key] = (cost, functions.get(key, (0, 0))[1] | 1 << index)
    costs = np.array([cost for cost, _ in functions.values()])
    callers = np.array([mask for _, mask in functions.values()], dtype=object)
    everything = (1 << len(kernels)) - 1
    pinned_mask = sum(1 << index for index in pinned)

    def work(members):
        mask = sum(1 << index for index in members)
        return float(costs[(callers & mask) != 0].sum())

    if workers == 2 and len(kernels) <= EXHAUSTIVE_KERNELS:
        theirs = np.arange(everything + 1, dtype=np.int64)
        theirs = theirs[(theirs & pinned_mask) == 0]
        bits = callers.astype(np.int64)[None, :]
        ends = np.stack([
            delays[0] + (((everything ^ theirs)[:, None] & bits) != 0) @ costs,
            delays[1] + ((theirs[:, None] & bits) != 0) @ costs])
        best = int(theirs[np.lexsort((ends.sum(axis=0),
                                      ends.max(axis=0)))[0]])
        groups = [{i for i in range(len(kernels)) if not best >> i & 1},
                  {i for i in range(len(kernels)) if best >> i & 1}]
    else:
        groups = _greedy_groups(sizes, workers, pinned, delays, work)
    return [sorted(group, key=lambda i: (-sizes[i], i)) for group in groups]


def _greedy_groups(sizes, workers, pinned, delays, work):
    def score(groups):
        ends = [delay + work(group) for delay, group in zip(delays, groups)]
        return max(ends), sum(ends)

    groups = [set() for _ in range(workers)]
    for index in sorted(range(len(sizes)), key=lambda i: -sizes[i]):
        chosen = 0 if index in pinned else min(
            range(workers), key=lambda w: (
                delays[w] + work(groups[w] | {index}), w))
        groups[chosen].add(index)
    best = score(groups)
    improved = True
    while improved:
        improved = False
        for index in set(range(len(sizes))) - set(pinned):
            owner = next(w for w in range(workers) if index in groups[w])
            for target in set(range(workers)) - {owner}:
                groups[owner].discard(index)
                groups[target].add(index)
                trial = score(groups)
                if trial < best:
                    best, improved = trial, True
                    break
                groups[target].discard(index)
                groups[owner].add(index)
    return groups


def _sequence(orders, worker):
    """Every kernel index in the order `worker` tries to claim them: its
    own, then the others' from the end of their lists."""
    theirs = [index for number, order in enumerate(orders)
              if number != worker for index in reversed(order)]
    return orders[worker] + theirs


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


def compile_kernels(kernels, helpers=None, prefetch=()):
    """Compile `kernels` for :data:`SIGNATURE`, sharing them with helpers.

    Parameters
    ----------
    kernels : list of numba dispatchers
        Compiled with ``cache=True``; duplicates are compiled once.
    helpers : int, optional
        Helper processes to use: those :func:`.helpers.start_helpers`
        started, then new ones; :func:`~.helpers.default_helpers` by
        default. With 0, or when every kernel is already compiled in this
        process, the kernels compile here alone.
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
        stop_helpers()
        for kernel in pending:
            kernel.compile(SIGNATURE)
        return 0
    later = [f"{reference}|{signature}" for reference, (function, signature)
             in zip(_references([f for f, _ in prefetch]), prefetch)
             if reference and sigutils.normalize_signature(signature)[0]
             not in function.overloads]
    started = take_started(helpers)
    claims = started[0].claims if started else tempfile.mkdtemp(
        prefix="flexforce-claims-")
    # A started helper that has imported its modules starts at once.
    delays = [0.0] + [0.0 if helper.ready else HELPER_START_COST
                      for helper in started]
    delays += [HELPER_START_COST] * (helpers - len(started))
    orders = work_orders(
        pending, helpers + 1,
        pinned={i for i, reference in enumerate(references)
                if reference is None},
        delays=delays)
    processes = [helper.process for helper in started]
    try:
        for number in range(len(started), helpers):
            processes.append(start_helper(claims, number, [], []))
        for number, process in enumerate(processes):
            assign(process, _sequence(orders, number + 1), references, later)
        for index in _sequence(orders, 0):
            if references[index] is None or _claim(claims, index, "main"):
                pending[index].compile(SIGNATURE)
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


def _wait(claims, theirs, processes):
    """Wait until the helpers have finished the kernels they claimed.

    A helper writes ``INDEX.done`` after each kernel, holding the error if
    it failed; a helper that exits, or overruns
    :data:`~.helpers.HELPER_TIMEOUT`, leaves the rest to this process.
    Failures are warned about.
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


def compile_signature(function, signature):
    """Compile `function` for a numba signature string, or load it from
    numba's cache."""
    # As a tuple of types: numba's cache keys on what compile() gets, and
    # a call from Python asks for the tuple.
    function.compile(tuple(sigutils.normalize_signature(signature)[0]))


def helper(claims, order, references, later=()):
    """A helper process's work: the unclaimed kernels, then the prefetch.

    Parameters
    ----------
    claims : str
        The directory of claim files.
    order : list of int
        Indices of the kernels, in the order to try them.
    references : list of str
        ``module:qualname`` of every kernel (``""`` for one to leave).
    later : list of str, optional
        ``module:qualname|signature`` of each function to compile
        afterwards.

    Returns
    -------
    int
        The exit status: 0, as failures are written to the ``.done`` files
        of their kernels (and a failed prefetch is left to the caller).
    """
    for index in order:
        if not references[index] or not _claim(claims, index, "helper"):
            continue
        error = ""
        try:
            resolve(references[index]).compile(SIGNATURE)
        except Exception as failure:
            error = f"{references[index]}: {type(failure).__name__}: {failure}"
        mark(claims, f"{index}.done", error)
    for number, item in enumerate(later):
        if not _claim(claims, f"then-{number}", "helper"):
            continue
        reference, _, signature = item.partition("|")
        try:
            compile_signature(resolve(reference), signature)
        except Exception:
            pass    # the caller compiles it when it needs it
    return 0
