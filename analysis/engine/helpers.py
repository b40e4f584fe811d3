"""The helper processes that compile kernels for a diagram's first use.

Starting them, ahead of need (:func:`start_helpers`, which a program calls
before its heavy imports) or when :func:`~.parallel.compile_kernels` needs
them, and what they run (:func:`helper_main`). This module imports neither
numba nor python-control, so that ``flexforce run`` starts its helper
before either.
"""

from __future__ import annotations

import atexit
import contextlib
import importlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import typing

MAX_HELPERS = 3
"""At most this many helper processes. Each first imports numba and the
block modules (about 1.5 s) and compiles for itself the functions that its
kernels share with others', while the paper's diagram has 14 kernels, the
largest a quarter of their compilation; one helper (on 2 CPUs) is what has
been measured."""

HELPER_TIMEOUT = 600.0
"""Seconds to wait for the helpers before compiling their share here."""


class _Started(typing.NamedTuple):
    """A helper of start_helpers waiting for compile_kernels."""
    process: subprocess.Popen
    claims: str       # its claims directory
    number: int
    prefetching: bool

    @property
    def ready(self):
        """Whether it has imported its modules and waits for work."""
        return os.path.exists(os.path.join(self.claims,
                                           f"{_READY}-{self.number}"))


_WAITING = []

# Files a helper writes in its claims directory: after the prefetch, and
# after its imports (with its number).
_PREFETCHED, _READY = "prefetched", "ready"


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


def start_helpers(prefetch=(), imports=(), helpers=None):
    """Start helper processes now, for this process's next
    :func:`~.parallel.compile_kernels`.

    Parameters
    ----------
    prefetch : sequence of str
        ``module:name`` of tables of (dispatcher, numba signature string)
        pairs (a dict's values or a sequence), such as
        ``flexforce.blocks.robot:POSE_FUNCTIONS``, that the first helper
        compiles into numba's cache first; :func:`wait_for_prefetch`
        waits for it.
    imports : sequence of str
        Modules the helpers import next, those of the kernels to come.
    helpers : int, optional
        :func:`default_helpers` by default.

    Returns
    -------
    int
        The number of helpers started; they wait for
        :func:`~.parallel.compile_kernels` and stop with
        :func:`stop_helpers` or at this process's exit.

    Raises
    ------
    ValueError
        If `helpers` is negative.
    """
    stop_helpers()
    helpers = default_helpers() if helpers is None else int(helpers)
    if helpers < 0:
        raise ValueError(f"helpers: {helpers} must be 0 or more")
    if not sys.executable:
        return 0
    claims = tempfile.mkdtemp(prefix="flexforce-claims-") if helpers else ""
    for number in range(helpers):
        mine = list(prefetch) if number == 0 else []
        _WAITING.append(_Started(
            start_helper(claims, number, mine, list(imports)), claims,
            number, bool(mine)))
    return helpers


@contextlib.contextmanager
def started_helpers(helpers=None, prefetch=(), imports=()):
    """:func:`start_helpers` for a ``with`` block, whose end stops those
    that no :func:`~.parallel.compile_kernels` took."""
    start_helpers(prefetch, imports, helpers)
    try:
        yield
    finally:
        stop_helpers()


def wait_for_prefetch():
    """Wait until the first helper of :func:`start_helpers` has compiled
    its prefetch (or stopped, or :data:`HELPER_TIMEOUT` has passed); at
    once without a prefetch."""
    if not _WAITING or not _WAITING[0].prefetching:
        return
    first = _WAITING[0]
    marker = os.path.join(first.claims, _PREFETCHED)
    deadline = time.monotonic() + HELPER_TIMEOUT
    while not os.path.exists(marker) and first.process.poll() is None \
            and time.monotonic() < deadline:
        time.sleep(0.01)


def stop_helpers():
    """Stop the helpers of :func:`start_helpers` that no
    :func:`~.parallel.compile_kernels` took."""
    while _WAITING:
        started = _WAITING.pop()
        if started.process.poll() is None:
            started.process.kill()
        started.process.wait()
        shutil.rmtree(started.claims, ignore_errors=True)


def take_started(count):
    """Up to `count` helpers of :func:`start_helpers`, for
    :func:`~.parallel.compile_kernels`; the others are stopped.

    Returns
    -------
    list of _Started
        Each helper's process, claims directory (the same for all),
        number and readiness.
    """
    taken = _WAITING[:count]
    for started in _WAITING[count:]:
        started.process.kill()    # their claims directory is the taken's
        started.process.wait()
    del _WAITING[:]
    return taken


atexit.register(stop_helpers)


def start_helper(claims, number, prefetch, imports):
    """Start helper `number`, which writes its claims, markers and log
    (``helper-NUMBER.log``, its standard error) in `claims`; see
    :func:`helper_main` for `prefetch` and `imports`."""
    path = [os.path.abspath(p) if p else os.getcwd() for p in sys.path]
    environment = dict(os.environ, PYTHONPATH=os.pathsep.join(path))
    numba = sys.modules.get("numba")
    if numba is not None:
        # As this process has them, which may differ from its environment.
        environment["NUMBA_OPT"] = str(int(numba.config.OPT))
        if numba.config.CACHE_DIR:
            environment["NUMBA_CACHE_DIR"] = numba.config.CACHE_DIR
    setup = json.dumps({"prefetch": prefetch, "imports": imports})
    with open(os.path.join(claims, f"helper-{number}.log"), "w") as log:
        return subprocess.Popen(
            [sys.executable, "-c", _HELPER_COMMAND, claims, str(number),
             setup],
            env=environment, stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL, stderr=log, text=True)


def assign(process, order, references, later):
    """Send a helper its work: one line of JSON on its standard input."""
    try:
        process.stdin.write(json.dumps({
            "order": order, "references": [r or "" for r in references],
            "later": later}) + "\n")
        process.stdin.close()
    except OSError:
        pass    # a helper that stopped leaves its share to this process


_HELPER_COMMAND = ("import sys; from flexforce.analysis.engine.helpers "
                   "import helper_main; sys.exit(helper_main(*sys.argv[1:]))")


def resolve(reference):
    """The object a ``module:qualname`` reference names."""
    module, _, name = reference.partition(":")
    function = importlib.import_module(module)
    for part in name.split("."):
        function = getattr(function, part)
    return function


def mark(claims, name, text=""):
    """Write file `name` (holding `text`) in `claims` at once: another
    process sees it whole or not at all."""
    partial = os.path.join(claims, f"{name}.partial")
    with open(partial, "w") as file:
        file.write(text)
    os.replace(partial, os.path.join(claims, name))


def helper_main(claims, number, setup):
    """A helper process: its prefetch and imports, then its kernels.

    Parameters
    ----------
    claims : str
        The directory of claim files.
    number : str
        The helper's number, for its ``ready-NUMBER`` file.
    setup : str
        JSON of ``prefetch`` (``module:name`` of tables of (dispatcher,
        signature) pairs) and ``imports`` (module names, skipped when the
        whole prefetch was in numba's cache already). The work comes
        then as one line of JSON on standard input (``order``,
        ``references`` and ``later`` of :func:`.parallel.helper`); the
        end of input without it stops the helper.

    Returns
    -------
    int
        The exit status, 0.
    """
    from .parallel import compile_signature, helper
    setup = json.loads(setup)
    compiled = False
    for table in setup["prefetch"]:
        try:
            table = resolve(table)
            for function, signature in (table.values() if isinstance(
                    table, dict) else table):
                compile_signature(function, signature)
                compiled |= sum(function.stats.cache_misses.values()) > 0
        except Exception:
            compiled = True    # whoever needs it compiles it
    if setup["prefetch"]:
        mark(claims, _PREFETCHED)
    if compiled or not setup["prefetch"]:
        # A prefetch found in numba's cache tells of a diagram compiled
        # before: the imports would only take CPU from the caller's.
        for module in setup["imports"]:
            try:
                importlib.import_module(module)
            except Exception:
                pass    # the kernels of that module then report the error
        mark(claims, f"{_READY}-{number}")
    line = sys.stdin.readline()
    if not line:
        return 0
    work = json.loads(line)
    return helper(claims, work["order"], work["references"], work["later"])
