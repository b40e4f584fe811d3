"""Gain sweeps at scale: many points of a scenario, run in batches.

A sweep takes a base scenario and a
:class:`~flexforce.analysis.sweep_space.Space` (grids or samples over
block parameters, addressed by their flat params keys), runs its points in
chunks through a batch runner (the compiled batched engine,
:func:`~flexforce.analysis.simulate.simulate_batch`, by default), and
stores each point's metrics, status and wall time in ``DIR/sweep.sqlite``
(:mod:`~flexforce.analysis.sweep_store`).
Chunks run in this process, in local worker processes, or on a Dask
cluster; each completed chunk is committed at once, so an interrupted
sweep resumes where it stopped.

The points run on the scenario's own diagram,
:func:`~flexforce.diagrams.hybrid.hybrid_force_position`, or on the
diagram that ``diagram=factory`` builds, ``factory(scenario)``: a
module-level function, so that worker processes and Dask workers import
it by name (a sensor block of your own, a replacement controller). Its
blocks' keys that the scenario does not have are then sweepable too.

Each point gets a status:

``diverged``
    The engine stopped the member (a non-finite or out-of-bound state or
    signal); ``reason`` is the engine's. The metrics are those of the run
    up to the stop, where they can be computed.
``unstable``
    The run finished, but the arm left the wall after the settling time
    (:func:`~flexforce.analysis.metrics.contact_lost_at`), or the force is
    not under control at the end of a judged window:
    ``max |F - F_d|`` over the last :data:`END_WINDOW_S` exceeds
    :data:`UNSTABLE_FORCE_FRACTION` of ``|F_d|`` (at least
    :data:`UNSTABLE_FORCE_FLOOR_N`), or the force error is growing: its
    peak over the last quarter of the judged window exceeds
    :data:`UNSTABLE_GROWTH` times its peak over the third quarter (and
    the floor). The judged windows are those of the metrics: from the
    settling time to the payload, and from half a second after the payload
    to the end (each where the run reaches it).
``ok``
    Neither. A run too short for any judged window is ``ok`` with the
    reason "too short to judge"; one that ends before the window after the
    payload, with "judged before the payload only".

Examples
--------
>>> from flexforce.analysis.sweep import sweep
>>> from flexforce.analysis.sweep_space import Space
>>> from flexforce.diagrams.scenario import default_scenario
>>> space = Space(["stc_beta=40:120:5", "stc_alpha=log:60:6000:5"])
>>> table = sweep(default_scenario(), space, "sweeps/beta-alpha",
...               workers=2)                          # doctest: +SKIP
>>> table.query("status == 'ok'")["force_error_rms_N_post"].idxmin()
... # doctest: +SKIP
"""

from __future__ import annotations

import ast
import concurrent.futures
import dataclasses
import importlib.metadata
import importlib.util
import pickle
import re
import sys
import tempfile
import time

import numpy as np

from flexforce.diagrams.hybrid import hybrid_force_position

from .errors import FlexforceError
from .metrics import contact_lost_at
from .run import scenario_metrics
from .sweep_space import PointBuilder, Space
from .sweep_store import DEFAULT_DIAGRAM, SweepStore, load_sweep

__all__ = ["sweep", "run_sweep", "run_chunk", "classify", "factory_name",
           "SweepSummary", "Progress", "STATUSES", "DEFAULT_CHUNK_SIZE",
           "END_WINDOW_S", "UNSTABLE_FORCE_FRACTION", "UNSTABLE_FORCE_FLOOR_N",
           "UNSTABLE_GROWTH"]

STATUSES = ("ok", "unstable", "diverged")
"""The statuses of a sweep's points (see above)."""

DEFAULT_CHUNK_SIZE = 8
"""Points per chunk: one batch of the engine, one transaction."""

END_WINDOW_S = 0.1
"""Length of the final window of the force-error bound, s."""

UNSTABLE_FORCE_FRACTION = 0.1
"""Largest ``|F - F_d|`` at the end of an ``ok`` run, as a fraction of F_d."""

UNSTABLE_FORCE_FLOOR_N = 1.0
"""The force-error bound is never below this, N."""

UNSTABLE_GROWTH = 2.0
"""Growth of the force error's peak from the third quarter to the fourth."""


def _judged_windows(scenario, end):
    """The windows judged, latest first: after the payload (from half a
    second after it), and before it (from the settling time)."""
    start = scenario.task.settling_time
    disturbance = scenario.disturbance_time
    if disturbance is None or disturbance >= end:
        return [(start, end)]
    return [(max(start, disturbance + 0.5), end), (start, disturbance)]


def _judge(time_, error, desired, start, stop):
    """Why the force is not under control over [start, stop], or None."""
    inside = (time_ >= start - 1e-12) & (time_ <= stop + 1e-12)
    last = inside & (time_ >= stop - END_WINDOW_S - 1e-12)
    worst = float(np.max(np.abs(error[last])))
    bound = max(UNSTABLE_FORCE_FRACTION * float(np.max(np.abs(
        desired[last]))), UNSTABLE_FORCE_FLOOR_N)
    if worst > bound:
        return (f"|F - F_d| reaches {worst:.4g} N in the last "
                f"{END_WINDOW_S:g} s of [{start:g}, {stop:g}] s (bound "
                f"{bound:.4g} N)")
    length = stop - start
    if length >= 4 * END_WINDOW_S:
        third = inside & (time_ >= start + 0.5 * length - 1e-12) & \
            (time_ < start + 0.75 * length - 1e-12)
        fourth = inside & (time_ >= start + 0.75 * length - 1e-12)
        before = float(np.max(np.abs(error[third])))
        after = float(np.max(np.abs(error[fourth])))
        if after > UNSTABLE_GROWTH * before and \
                after > UNSTABLE_FORCE_FLOOR_N:
            return (f"the force error grows: peak {after:.4g} N over the "
                    f"last quarter of [{start:g}, {stop:g}] s against "
                    f"{before:.4g} N over the third")
    return None


def classify(result, scenario):
    """The status of one finished or stopped run.

    Parameters
    ----------
    result : SimulationResult
        With ``meta["status"]`` (``"ok"`` or ``"diverged"``) and
        ``meta["reason"]``, and the signals ``F`` and ``F_d``.
    scenario : Scenario
        The point's scenario: its settling time and payload set the
        judged windows.

    Returns
    -------
    (str, str or None)
        The status (one of :data:`STATUSES`) and why; an ``ok`` run that
        could not be judged over every window says which it missed.
    """
    if result.meta.get("status", "ok") != "ok":
        return "diverged", (result.meta.get("reason")
                            or "the engine stopped the run")
    time_ = np.asarray(result.time)
    desired = np.asarray(result.signals["F_d"]).reshape(len(time_))
    error = np.asarray(result.signals["F"]).reshape(len(time_)) - desired
    if not np.all(np.isfinite(error)):
        return "unstable", "the force error is not finite"
    lost = contact_lost_at(result, scenario.task.settling_time)
    if lost is not None:
        return "unstable", (f"the arm left the wall: F = 0 N at t = "
                            f"{lost:.4g} s, after the settling time")
    end = time_[-1]
    windows = _judged_windows(scenario, end)
    judged = [(a, b) for a, b in windows if b - a >= END_WINDOW_S]
    for start, stop in judged:
        reason = _judge(time_, error, desired, start, stop)
        if reason:
            return "unstable", reason
    if not judged:
        return "ok", (f"too short to judge: the run ends at {end:g} s, the "
                      f"judged window starts at {windows[-1][0]:g} s")
    if len(judged) < len(windows):
        return "ok", (f"judged before the payload only: the window after "
                      f"it starts at {windows[0][0]:g} s, the run ends at "
                      f"{end:g} s")
    return "ok", None


# One diagram and one point builder per process: a worker builds them for
# the first chunk of a scenario and reuses them for the next ones.
_PROCESS_CACHE = {}


def factory_name(diagram):
    """``"module:qualname"`` of a diagram factory, checked.

    Parameters
    ----------
    diagram : callable or None
        ``diagram(scenario) -> control.InterconnectedSystem``; None for
        :func:`~flexforce.diagrams.hybrid.hybrid_force_position`.

    Returns
    -------
    str
        What the sweep's folder records, e.g.
        ``"flexforce.diagrams.hybrid:hybrid_force_position"``.

    Raises
    ------
    FlexforceError
        For anything but a module-level function: worker processes and
        Dask workers get it pickled by reference, module and name, so a
        lambda, a function defined inside another or a callable object is
        refused before any run.
    """
    if diagram is None:
        return DEFAULT_DIAGRAM
    if not callable(diagram):
        raise FlexforceError(f"diagram: must be a function diagram(scenario) "
                             f"-> control.InterconnectedSystem, got "
                             f"{type(diagram).__name__} {diagram!r}")
    module = getattr(diagram, "__module__", None)
    qualname = getattr(diagram, "__qualname__", None)
    shown = f"{module}:{qualname}" if module and qualname else repr(diagram)
    found = None
    if isinstance(module, str) and isinstance(qualname, str) and \
            "<" not in qualname:
        found = sys.modules.get(module)
        for part in qualname.split("."):
            found = getattr(found, part, None)
    if found is not diagram:
        raise FlexforceError(
            f"diagram: {shown} is not a module-level function; worker "
            f"processes and Dask workers import the diagram factory by "
            f"module and name, so define it with def at the top level of a "
            f"module (not a lambda, a nested function or a callable object)")
    try:
        pickle.dumps(diagram)
    except (pickle.PicklingError, TypeError, AttributeError) as error:
        raise FlexforceError(f"diagram: {shown} cannot be pickled by "
                             f"reference ({error})") from None
    return f"{module}:{qualname}"


def _build(diagram, scenario):
    """The diagram of `scenario` that the factory builds, checked."""
    import control
    built = diagram(scenario)
    if not isinstance(built, control.InterconnectedSystem):
        raise FlexforceError(
            f"diagram: {factory_name(diagram)}(scenario) returned "
            f"{type(built).__name__}, not a control.InterconnectedSystem")
    return built


def _prepared(scenario, diagram=None):
    if diagram is hybrid_force_position:
        diagram = None
    digest = (scenario.digest(), factory_name(diagram))
    cached = _PROCESS_CACHE.get(digest)
    if cached is None:
        _PROCESS_CACHE.clear()
        if diagram is None:
            cached = (hybrid_force_position(scenario), PointBuilder(scenario))
        else:
            built = _build(diagram, scenario)
            cached = (built, PointBuilder(scenario, built, digest[1]))
        _PROCESS_CACHE[digest] = cached
    return cached


def _default_runner():
    try:
        from .simulate import simulate_batch
    except ImportError:
        raise FlexforceError(
            "the batched engine (flexforce.analysis.simulate.simulate_batch) "
            "is not available in this installation; pass runner=") from None
    return simulate_batch


def run_chunk(scenario, points, runner=None, diagram=None):
    """Run one chunk of points and compute their rows.

    Parameters
    ----------
    scenario : Scenario
        The sweep's base scenario.
    points : list of (int, dict)
        Point index and values (column name to value).
    runner : callable, optional
        ``runner(diagram, scenario, params=[dict, ...], horizon=None)``
        returning one SimulationResult per dict, with ``meta["status"]``
        ("ok" or "diverged"), ``meta["reason"]`` and ``meta["wall_time_s"]``;
        :func:`flexforce.analysis.simulate.simulate_batch` by default. It
        gets the base scenario and each point's flat params (every key
        whose block value differs from the base's), so it must start each
        member from the initial state of that member's params: the
        switching filter's initial ``S = beta e + e'`` depends on the
        gains, the start pose on the circle and the plant.
    diagram : callable, optional
        The module-level factory ``diagram(scenario)`` of the points'
        diagram; :func:`~flexforce.diagrams.hybrid.hybrid_force_position`
        by default.

    Returns
    -------
    list of dict
        Per point: ``point``, ``values``, ``metrics``, ``status``,
        ``reason``.
    """
    diagram, builder = _prepared(scenario, diagram)
    built = [builder.build(values) for _, values in points]
    run = runner or _default_runner()
    results = run(diagram, scenario, params=[params for _, params in built],
                  horizon=scenario.task.horizon)
    results = list(results)
    if len(results) != len(points):
        raise RuntimeError(f"the runner returned {len(results)} results for "
                           f"{len(points)} points")
    rows = []
    for (index, values), (point, _), result in zip(points, built, results):
        status, reason = classify(result, point)
        try:
            metrics = scenario_metrics(result, point)
        except (ValueError, IndexError, KeyError) as error:
            # A run stopped at its first steps has too few samples for some
            # windows; a finished run always has its metrics.
            if status != "diverged":
                raise
            metrics = {"wall_time_s": result.meta.get("wall_time_s")}
            reason = f"{reason}; no metrics: {error}"
        rows.append({"point": index, "values": values, "metrics": metrics,
                     "status": status, "reason": reason})
    return rows


def _inline(scenario, chunks, runner, diagram):
    for chunk in chunks:
        yield run_chunk(scenario, chunk, runner, diagram)


def _processes(scenario, chunks, runner, diagram, workers):
    import multiprocessing
    # spawn, not fork: the parent may hold numba's or Dask's threads.
    pool = concurrent.futures.ProcessPoolExecutor(
        workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        futures = [pool.submit(run_chunk, scenario, chunk, runner, diagram)
                   for chunk in chunks]
        for future in concurrent.futures.as_completed(futures):
            yield future.result()
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def _dask(scenario, chunks, runner, diagram, dask):
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise FlexforceError("--dask needs dask.distributed: pip install "
                             "'flexforce[dask]'") from None
    own = isinstance(dask, str)
    if own:
        try:
            client = Client(dask)
        except (OSError, ValueError) as error:
            raise FlexforceError(f"--dask {dask}: cannot reach the "
                                 f"scheduler: {error}") from None
    else:
        client = dask
    futures = []
    try:
        try:
            shared = client.scatter(scenario, broadcast=True)
            futures = [client.submit(run_chunk, shared, chunk, runner,
                                     diagram, pure=False) for chunk in chunks]
            for future in as_completed(futures):
                yield future.result()
        except Exception as error:
            if str(error) == "No valid workers found":
                raise FlexforceError(
                    f"the Dask scheduler at {_dask_address(client, dask)} "
                    f"has no workers; start them with: dask worker "
                    f"{_dask_address(client, dask)}") from None
            failure = _dask_import_failure(error)
            if failure is None:
                raise
            raise FlexforceError(_dask_import_message(
                _dask_address(client, dask), *failure)) from None
    finally:
        for future in futures:
            future.cancel()
        if own:
            client.close()


# What the client raises when a worker fails to unpickle the data scattered
# to it: a bare Exception holding the repr of the worker's error,
# 'ModuleNotFoundError("No module named \'flexforce\'")'.
_REMOTE_IMPORT_ERROR = re.compile(
    r"^\s*(?:ModuleNotFoundError|ImportError)\((?P<args>.*)\)\s*$", re.S)


def _dask_import_failure(error):
    """``(where, text, module)`` if `error`, raised by the Dask client, comes
    from a scheduler or worker that cannot import what a chunk needs; else
    None. `where` is "scheduler" or "workers"."""
    where = "workers"
    if isinstance(error, RuntimeError) and \
            "deserialization of the task graph" in str(error):
        # distributed unpickles the task graph on the scheduler too.
        where = "scheduler"
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if isinstance(error, ImportError):
            return where, str(error), error.name
        match = _REMOTE_IMPORT_ERROR.match(str(error)) \
            if type(error) is Exception else None
        if match:
            try:
                text = ast.literal_eval(match["args"])
            except (ValueError, SyntaxError):
                text = match["args"]
            return where, str(text), None
        error = error.__cause__
    return None


def _dask_address(client, dask):
    """The scheduler's address: the one given, or the client's."""
    if isinstance(dask, str):
        return dask
    return getattr(getattr(client, "scheduler", None), "address", None) or \
        "the client's scheduler"


def _dask_import_message(address, where, text, module):
    if module is None:
        named = re.search(r"No module named '([^']+)'", text)
        module = named[1] if named else None
    module = module.split(".")[0] if module else "flexforce"
    try:
        release = f"flexforce {importlib.metadata.version('flexforce')}"
    except importlib.metadata.PackageNotFoundError:
        release = "the same flexforce as here"
    # Both need it: the scheduler unpickles the tasks, the workers run them.
    return (f"the Dask {where} at {address} cannot import {module} "
            f"({text}); install {release} in the environment of the "
            f"scheduler and of the workers, and restart them")


class Progress:
    """A one-line progress bar on stderr: points done, rate and ETA.

    Parameters
    ----------
    total : int
        Points of the sweep.
    done : int
        Points stored before this run.
    stream : file, optional
    enabled : bool, optional
    """

    def __init__(self, total, done=0, stream=None, enabled=True):
        self.total = total
        self.done = done
        self.ran = 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.start = time.perf_counter()
        self._last = -np.inf
        self._tty = getattr(self.stream, "isatty", lambda: False)()
        self._show(force=True)

    def advance(self, count):
        """Count `count` more points done."""
        self.done += count
        self.ran += count
        self._show(force=self.done >= self.total)

    def line(self):
        """The current progress line."""
        elapsed = time.perf_counter() - self.start
        share = self.done / self.total if self.total else 1.0
        text = (f"sweep {self.done}/{self.total} points "
                f"({100 * share:.0f}%)")
        if self.ran and elapsed > 0:
            rate = self.ran / elapsed
            left = (self.total - self.done) / rate
            text += (f", {60 * rate:.3g} points/min, ETA "
                     f"{_clock(left)}, elapsed {_clock(elapsed)}")
        return text

    def _show(self, force=False):
        if not self.enabled:
            return
        now = time.perf_counter()
        # A terminal gets the line redrawn; a log a line every few seconds.
        if not force and not self._tty and now - self._last < 5.0:
            return
        self._last = now
        end = "" if self._tty else "\n"
        self.stream.write(("\r" if self._tty else "") + self.line() + end)
        self.stream.flush()

    def close(self):
        """End the line."""
        if self.enabled and self._tty:
            self.stream.write("\n")
            self.stream.flush()


def _clock(seconds):
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


@dataclasses.dataclass
class SweepSummary:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    database : Path
    points : int
        Points of the space.
    stored_before : int
        Points found stored (resume).
    ran : int
        Points run now.
    counts : dict
        Status to the number of stored points.
    elapsed_s : float
        Wall time of this run, s.
    """

    database: object
    points: int
    stored_before: int
    ran: int
    counts: dict
    elapsed_s: float

    @property
    def points_per_minute(self):
        """Points run per minute of wall time (NaN if none ran)."""
        return 60 * self.ran / self.elapsed_s if self.ran and \
            self.elapsed_s > 0 else float("nan")

    def __str__(self):
        counts = ", ".join(f"{self.counts.get(s, 0)} {s}" for s in STATUSES)
        text = (f"{sum(self.counts.values())}/{self.points} points in "
                f"{self.database}: {counts}")
        if self.ran:
            text += (f"; ran {self.ran} in {self.elapsed_s:.1f} s "
                     f"({self.points_per_minute:.3g} points/min)")
        return text


def run_sweep(scenario, space, out_dir, *, runner=None, workers=1, dask=None,
              chunk_size=DEFAULT_CHUNK_SIZE, resume=False, overwrite=False,
              horizon=None, progress=True, diagram=None):
    """Run a sweep into ``out_dir/sweep.sqlite``; see :func:`sweep`.

    Returns
    -------
    SweepSummary
    """
    if diagram is hybrid_force_position:
        diagram = None
    source = factory_name(diagram)
    if not isinstance(space, Space):
        space = Space(space)
    if horizon is not None:
        scenario = scenario.replace(task=dataclasses.replace(
            scenario.task, horizon=float(horizon)))
    for name, value in (("workers", workers), ("chunk_size", chunk_size)):
        if isinstance(value, bool) or \
                not isinstance(value, (int, np.integer)) or value < 1:
            raise FlexforceError(f"{name}: must be a whole number >= 1, got "
                                 f"{value!r}")
    if dask is not None and workers > 1:
        raise FlexforceError("--workers and --dask: choose one (the Dask "
                             "cluster has its own workers)")
    if diagram is None:
        PointBuilder(scenario).check(space)
    else:
        # Built here too, to check the space against its blocks; an inline
        # sweep reuses it.
        _prepared(scenario, diagram)[1].check(space)
    from .engine import check_horizon
    try:
        check_horizon(scenario.task.horizon, scenario.solver.dt)
    except ValueError as error:
        raise FlexforceError(str(error)) from None
    points = space.points()
    store = SweepStore(out_dir, scenario, space, resume=resume,
                       overwrite=overwrite, diagram=source)
    try:
        stored = store.stored_points()
        pending = [(i, dict(zip(space.names, values)))
                   for i, values in enumerate(points) if i not in stored]
        chunks = [pending[k:k + chunk_size]
                  for k in range(0, len(pending), chunk_size)]
        bar = Progress(len(points), len(stored), enabled=progress)
        start = time.perf_counter()
        if dask is not None:
            backend = _dask(scenario, chunks, runner, diagram, dask)
        elif workers > 1 and len(chunks) > 1:
            backend = _processes(scenario, chunks, runner, diagram,
                                 min(workers, len(chunks)))
        else:
            backend = _inline(scenario, chunks, runner, diagram)
        try:
            for rows in backend:
                store.write_chunk(rows)
                bar.advance(len(rows))
        finally:
            backend.close()
            bar.close()
        counts = dict(store.connection.execute(
            "SELECT status, COUNT(*) FROM points GROUP BY status"))
        return SweepSummary(store.path, len(points), len(stored),
                            len(pending), counts,
                            time.perf_counter() - start)
    finally:
        store.close()


def sweep(scenario, space, out_dir=None, runner=None, workers=1, dask=None,
          chunk_size=DEFAULT_CHUNK_SIZE, resume=False, overwrite=False,
          horizon=None, progress=True, diagram=None):
    """Run every point of a space and return the table of results.

    Parameters
    ----------
    scenario : Scenario
        The base scenario; each point changes the parameters of `space`.
    space : Space, list of str or dict
        The points: a :class:`~flexforce.analysis.sweep_space.Space`
        (``Space(specs, samples=N, seed=S, sampler="lhs")`` for samples),
        or specs for a full grid (``["stc_beta=10:200:20"]`` or
        ``{"stc_beta": [60, 80, 100]}``).
    out_dir : path, optional
        The sweep's folder (``sweep.sqlite`` goes there); a temporary one,
        deleted afterwards, by default.
    runner : callable, optional
        ``runner(diagram, scenario, params=[dict, ...], horizon=None) ->
        list of SimulationResult``; the batched compiled engine,
        :func:`flexforce.analysis.simulate.simulate_batch`, by default. It
        must be picklable for `workers` > 1 and for `dask`.
    workers : int, optional
        Local worker processes; each builds the diagram once and runs
        chunks.
    dask : str or distributed.Client, optional
        Run the chunks on a Dask cluster (``"tcp://HOST:PORT"``); the
        results are the same as local ones.
    chunk_size : int, optional
        Points per batch of the runner and per transaction.
    resume : bool, optional
        Continue a sweep of the same scenario and space in `out_dir`,
        skipping the points it stored.
    overwrite : bool, optional
        Replace whatever sweep `out_dir` holds.
    horizon : float, optional
        Simulated time of each point, s; the scenario's by default.
    progress : bool, optional
        Show points done, rate and ETA on stderr.
    diagram : callable, optional
        ``diagram(scenario) -> control.InterconnectedSystem``, the diagram
        the points run on;
        :func:`~flexforce.diagrams.hybrid.hybrid_force_position` by
        default. A module-level function (worker processes and Dask
        workers import it by module and name; a lambda or a nested
        function is refused). The keys of its blocks that the scenario
        does not have are sweepable too (each value checked by the block's
        ``block_params``, or numeric for a block without them), and change
        the points' flat params only; the folder records the factory's
        ``module:qualname``, and a resume with another factory is refused.

    Returns
    -------
    pandas.DataFrame
        The table ``points`` (see :mod:`~flexforce.analysis.sweep_store`),
        indexed by point.

    Raises
    ------
    FlexforceError
        A bad space (an unknown key, a bad spec, a value that the block
        refuses), a `diagram` that is not a module-level function, or an
        output folder that holds another sweep.
    """
    if importlib.util.find_spec("pandas") is None:
        # Fail before the runs, not after them.
        raise FlexforceError("sweep() returns a pandas DataFrame: pip "
                             "install 'flexforce[sweep]' (or use run_sweep "
                             "and the SQLite file)")
    options = dict(runner=runner, workers=workers, dask=dask,
                   chunk_size=chunk_size, resume=resume, overwrite=overwrite,
                   horizon=horizon, progress=progress, diagram=diagram)
    if out_dir is None:
        with tempfile.TemporaryDirectory(prefix="flexforce-sweep-") as folder:
            run_sweep(scenario, space, folder, **options)
            return load_sweep(folder)
    run_sweep(scenario, space, out_dir, **options)
    return load_sweep(out_dir)
