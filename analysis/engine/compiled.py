"""Compiling a diagram for the engine and running it, one member or a batch."""

from __future__ import annotations

import collections.abc
import concurrent.futures
import importlib
import numbers
import sys
import threading
import time

import numba
import numpy as np

from flexforce.blocks.params import check_keys, whole_steps

from .codegen import (REPORT_SIZE, cache_directory, compile_lock,
                      generate_source, import_module_file, load_module)
from .graph import (blocks_of, check_block, csr, evaluation_order,
                    source_digests)
from .helpers import stop_helpers
from .parallel import SIGNATURE, compile_kernels
from .results import SimulationResult
from .stability import StabilityReport, rk4_factor, rk4_step_limit

DEFAULT_DT = 1e-4
"""Default integration step, s."""

DEFAULT_STATE_BOUND = 1e6
"""Default bound on the magnitude of every state (SI units)."""

METHODS = ("rk4", "euler")
"""Fixed-step integrators of :meth:`CompiledDiagram.simulate`."""


def compile_diagram(system, *, cache_dir=None, announce=True, helpers=None,
                    prefetch=()):
    """Compile a diagram of KernelSystem blocks for the engine.

    Parameters
    ----------
    system : control.InterconnectedSystem
        A continuous-time diagram built with :func:`control.interconnect`
        whose subsystems are :class:`~flexforce.blocks.system.KernelSystem`.
    cache_dir : str or Path, optional
        Where the generated source and numba's machine code are kept;
        :func:`~flexforce.analysis.engine.codegen.cache_directory` by default.
    announce : bool, optional
        Print a message on stderr when the diagram is compiled for the
        first time (it takes tens of seconds).
    helpers : int, optional
        Helper processes that compile some of the kernels meanwhile on a
        first use (:mod:`.parallel`); one per further CPU, at most
        :data:`~.helpers.MAX_HELPERS`, by default, and 0 to compile
        them in this process only.
    prefetch : sequence of (dispatcher, str), optional
        Functions, with a numba signature each, that the helpers compile
        after the kernels while this process compiles the fused loop:
        what the caller runs next (:func:`simulate_compiled` passes the
        loops of the task's initial state).

    Returns
    -------
    CompiledDiagram

    Raises
    ------
    TypeError, ValueError
        If a subsystem is not a KernelSystem, is discrete-time, has kernels
        that are not importable compiled functions, or kernels whose sizes
        or feedthrough disagree with its declaration.
    """
    start = time.perf_counter()
    blocks = blocks_of(system)
    groups = evaluation_order(system, blocks)
    kernels = [b.system.output_kernel for b in blocks] + [
        b.system.update_kernel for b in blocks if b.system.nstates]
    source, loops = generate_source(system, blocks, groups,
                                     source_digests(kernels))
    cache_dir = cache_dir or cache_directory()
    # Until the loop's machine code is in numba's cache: a process that
    # waits for the lock then loads it.
    with compile_lock(source, cache_dir, announce):
        module, in_process = load_module(
            source, cache_dir, announce,
            check=lambda: (compile_kernels(kernels, helpers, prefetch),
                           [check_block(block) for block in blocks]))
        # Helpers started ahead of a compilation the cache made needless.
        stop_helpers()
        compiled = CompiledDiagram(system, blocks, groups, loops, module,
                                   source, kernels)
        if not in_process:
            compiled._load_machine_code(kernels)
    compiled.compile_time = time.perf_counter() - start
    stats = module.simulate_member.stats
    compiled.from_cache = in_process or (
        sum(stats.cache_hits.values()) > 0
        and not sum(stats.cache_misses.values()))
    return compiled


def simulate(system, duration, **options):
    """Compile `system` (or reuse its compilation) and simulate it.

    Parameters
    ----------
    system : control.InterconnectedSystem
    duration : float
        Simulated time, s.
    **options
        Keywords of :meth:`CompiledDiagram.simulate`, plus ``cache_dir``,
        ``announce`` and ``helpers`` of :func:`compile_diagram`.

    Returns
    -------
    SimulationResult
    """
    compile_options = {k: options.pop(k)
                       for k in ("cache_dir", "announce", "helpers")
                       if k in options}
    return compile_diagram(system, **compile_options).simulate(
        duration, **options)


def simulate_compiled(diagram, scenario, *, horizon, params=None,
                      initial=None, progress=False):
    """Run a diagram on a scenario's task with the engine.

    The compiled path of :func:`flexforce.analysis.simulate.simulate`:
    :func:`~flexforce.analysis.simulate.compile_for_task`, then
    :func:`run_compiled`.

    Parameters
    ----------
    diagram : control.InterconnectedSystem
    scenario : Scenario
    horizon : float
        Simulated time, s.
    params : dict, optional
        Flat params overriding the blocks'.
    initial : array_like, shape (diagram.nstates,), optional
        Initial state; the task's
        (:func:`~flexforce.analysis.simulate.initial_state`) by default.
    progress : bool, optional
        Say on stderr when compiling and when the run is done.

    Returns
    -------
    flexforce.analysis.results.SimulationResult

    Raises
    ------
    ValueError
        If `initial` is not one state vector, of shape (nstates,).
    SimulationDiverged
        If the run stopped; its ``result`` holds the run up to the stop.
    """
    from ..simulate import compile_for_task, engine_outputs, initial_state

    check_horizon(horizon, scenario.solver.dt)
    if initial is not None:
        # Before the compilation, which can take tens of seconds.
        initial = _check_initial(initial, diagram.nstates)
    compiled = compile_for_task(diagram)
    if initial is None:
        initial = initial_state(diagram, scenario, params,
                                engine_outputs(compiled))
    return run_compiled(compiled, scenario, horizon=horizon, initial=initial,
                        params=params, progress=progress)


def diagram_keys(system):
    """Every flat params key of an interconnected system: its own and its
    blocks'."""
    return set(system.params).union(*(sub.params for sub in system.syslist))


def check_horizon(horizon, dt):
    """Refuse a task's horizon that is not a whole number of steps.

    Parameters
    ----------
    horizon, dt : float
        The horizon and the engine's step ``solver.dt``, s.

    Raises
    ------
    ValueError
        Naming ``task.horizon`` and ``--horizon``; also for a horizon that
        is not > 0.
    """
    if not horizon > 0:
        raise ValueError(f"horizon: must be > 0, got {horizon!r} s")
    if whole_steps(horizon, dt) is None:
        raise ValueError(f"horizon: {horizon:g} s is not a whole number of "
                         f"steps solver.dt = {dt:g} s (set task.horizon or "
                         f"--horizon to a multiple of it)")


def _check_initial(initial, nstates):
    """One initial state of a task's run, as an array.

    Parameters
    ----------
    initial : array_like
        The initial state given to :func:`simulate_compiled` or
        :func:`run_compiled`.
    nstates : int
        The diagram's number of states.

    Returns
    -------
    ndarray, shape (nstates,)

    Raises
    ------
    ValueError
        For any other shape: the engine would take an (N, nstates) array
        as a batch and the run would return its first member only.
    """
    initial = np.asarray(initial, dtype=float)
    if initial.shape != (nstates,):
        raise ValueError(f"initial: must have shape ({nstates},), the "
                         f"diagram's states, got {initial.shape}")
    return initial


def run_compiled(compiled, scenario, *, horizon, initial, params=None,
                 progress=False):
    """Run a compiled diagram on a scenario's task.

    The scenario's ``solver.dt`` is the step and ``solver.log_rate`` the
    logging rate (a whole number of steps per sample), blocks with a
    ``sample_period`` attribute are sampled, and a state beyond
    :data:`~flexforce.analysis.simulate.DIVERGENCE_BOUND` stops the run.

    Parameters
    ----------
    compiled : CompiledDiagram
    scenario : Scenario
    horizon : float
        Simulated time, s.
    initial : array_like, shape (nstates,)
        Initial state.
    params : dict, optional
        Flat params overriding the blocks'.
    progress : bool, optional
        Say on stderr when the run is done.

    Returns
    -------
    flexforce.analysis.results.SimulationResult
        Signals on the uniform log grid; ``meta`` adds ``compile_time_s``
        and ``sample_periods`` to the usual keys.

    Raises
    ------
    ValueError
        If `initial` is not one state vector, of shape (nstates,).
    SimulationDiverged
        If the run stopped; its ``result`` holds the run up to the stop.
    """
    from ..errors import SimulationDiverged
    from ..simulate import DIVERGENCE_BOUND, _steps_per_log, member_result

    solver = scenario.solver
    check_horizon(horizon, solver.dt)
    initial = _check_initial(initial, len(compiled.state_labels))
    result = compiled.simulate(
        horizon, dt=solver.dt, x0=initial, params=params or {},
        log_every=_steps_per_log(solver), state_bound=DIVERGENCE_BOUND)
    meta = {"engine": "compiled", "solver": f"RK4, dt = {solver.dt:g} s",
            "wall_time_s": result.wall_time,
            "compile_time_s": compiled.compile_time,
            "rhs_evaluations": int(result.rhs_evaluations[0]),
            "sample_periods": result.sample_periods,
            "status": "ok" if result.finished[0] else "diverged"}
    if not result.finished[0]:
        meta["reason"] = result.reasons[0]
    run = member_result(result, 0, meta)
    if progress:
        done = (f"{horizon:g} s" if result.finished[0]
                else f"{run.time[-1]:g} of {horizon:g} s before it stopped")
        print(f"  simulated {done} in {result.wall_time:.2f} s (compiled "
              f"engine)", file=sys.stderr, flush=True)
    if not result.finished[0]:
        raise SimulationDiverged(f"simulation diverged: {result.reasons[0]}",
                                 run)
    return run


class CompiledDiagram:
    """A diagram compiled by :func:`compile_diagram`.

    A compiled diagram pickles without python-control's objects: unpickled
    (in another process, say), its `system` is None and it simulates and
    evaluates as before, with the machine code loaded from the cache where
    it was compiled (a ``FileNotFoundError`` if that cache is gone).

    Attributes
    ----------
    system : control.InterconnectedSystem or None
        The diagram; None once unpickled.
    name : str
        The diagram's name.
    order : list of str
        Block names in evaluation order.
    cycles : list of list of str
        Groups of feedthrough blocks that feed each other (block-level
        cycles), evaluated repeatedly until their inputs repeat.
    state_labels, output_labels, input_labels : list of str
        The diagram's, as python-control names them.
    compile_time : float
        Seconds spent in :func:`compile_diagram`: code generation plus
        compilation, or loading the cached machine code.
    from_cache : bool
        True when the machine code came from the cache.
    source : str
        The generated source.
    """

    def __init__(self, system, blocks, groups, cycles, module, source,
                 kernels):
        self.system = system
        self.name = system.name
        self._module = module
        self._module_file = module.__file__
        self._kernel_references = [
            (kernel.py_func.__module__, kernel.py_func.__qualname__)
            for kernel in kernels]
        self.order = [blocks[i].name for group in groups for i in group]
        self.cycles = cycles
        self.source = source
        self.state_labels = list(system.state_labels)
        self.output_labels = list(system.output_labels)
        self.input_labels = list(system.input_labels)
        n_outputs = system.connect_map.shape[1]
        self._n_signals = n_outputs + system.connect_map.shape[0]
        self._wiring = csr(system.connect_map)
        self._output_map = np.zeros((system.noutputs, self._n_signals))
        self._output_map[:, :system.output_map.shape[1]] = system.output_map
        self._signal_labels = (
            [f"{b.name}.{label}" for b in blocks
             for label in b.system.output_labels]
            + [f"{b.name}.{label}" for b in blocks
               for label in b.system.input_labels])
        self._keys = diagram_keys(system)
        self._blocks = blocks
        self._block_names = [b.name for b in blocks]
        self._input_map = np.array(system.input_map, dtype=float)
        self._block_ranges = [
            np.array([getattr(b, field) for b in blocks], dtype=np.int64)
            for field in ("output_start", "output_stop", "state_start",
                          "state_stop")]
        self.compile_time = 0.0
        self.from_cache = False

    # -- argument preparation ------------------------------------------------

    def _packed_params(self, members, periods):
        """Per block, the (N, P) matrix of packed parameters of the members.

        A member's flat dict overrides the diagram's params, which override
        the block's own, as python-control merges them. The parameters of
        a block sampled every ``periods[b]`` s (0: continuous) must accept
        that period (``check_sampled``).
        """
        packed = []
        for (_, params, base, _), period in zip(self._block_settings(),
                                                periods):
            rows = []
            for index, flat in enumerate(members):
                try:
                    member = params.updated({**base, **flat})
                    if period > 0:
                        member.check_sampled(period)
                    rows.append(member.pack())
                except ValueError as error:
                    if len(members) == 1:
                        raise
                    raise ValueError(f"params[{index}]: {error}") from None
            packed.append(np.ascontiguousarray(np.array(rows, dtype=float)))
        return tuple(packed)

    def _block_settings(self):
        """Per block: its name, params dataclass, flat defaults and period.

        Read from the diagram on every run, so that changes made to it
        after compiling apply; once unpickled, as they were when pickled.
        """
        if self.system is None:
            return self._pickled_settings
        return [(b.name, b.system.block_params,
                 {**b.system.params, **self.system.params},
                 getattr(b.system, "sample_period", None))
                for b in self._blocks]

    def _members(self, params, x0, inputs):
        """The batch: params dicts, initial states (N, nx), held inputs."""
        if params is None or isinstance(params, dict):
            param_list, sizes = [params or {}], set()
        else:
            param_list = list(params)
            if not param_list:
                raise ValueError("params: an empty batch")
            sizes = {len(param_list)}
        x0 = np.zeros(len(self.state_labels)) if x0 is None else \
            np.asarray(x0, dtype=float)
        inputs = self._input_values(inputs)
        sizes |= {array.shape[0] for array in (x0, inputs) if array.ndim == 2}
        if len(sizes) > 1:
            raise ValueError(f"params, x0 and inputs give different batch "
                             f"sizes {sorted(sizes)}")
        count = sizes.pop() if sizes else 1
        for index, flat in enumerate(param_list):
            where = "params" if len(param_list) == 1 else f"params[{index}]"
            if not isinstance(flat, dict):
                raise ValueError(f"{where}: must be a dict of flat params, "
                                 f"got {type(flat).__name__} {flat!r}")
            # check_keys would fail on such a key with a bare TypeError.
            for key in flat:
                if not isinstance(key, str):
                    raise ValueError(
                        f"{where}: keys must be strings, flat params names "
                        f"such as 'stc_alpha', got {key!r}")
            check_keys(flat, self._keys)
        if len(param_list) == 1:
            param_list = param_list * count
        nx = len(self.state_labels)
        if x0.shape not in ((nx,), (count, nx)):
            raise ValueError(f"x0: must have shape ({nx},) or ({count}, "
                             f"{nx}) for the states {self.state_labels}, "
                             f"got {x0.shape}")
        x0 = np.array(np.broadcast_to(x0, (count, nx)), order="C")
        inputs = np.broadcast_to(inputs, (count, len(self.input_labels)))
        const = np.ascontiguousarray(inputs @ self._input_map.T)
        return param_list, x0, const

    def _input_values(self, inputs):
        nu = len(self.input_labels)
        if inputs is None:
            return np.zeros(nu)
        if isinstance(inputs, dict):
            values = np.zeros(nu)
            for label, value in inputs.items():
                if label not in self.input_labels:
                    raise ValueError(f"inputs: {label!r} is not an input of "
                                     f"the diagram ({self.input_labels})")
                values[self.input_labels.index(label)] = value
            return values
        values = np.asarray(inputs, dtype=float)
        if values.shape[-1:] != (nu,) or values.ndim > 2:
            raise ValueError(f"inputs: must have shape ({nu},) or (N, {nu}) "
                             f"for {self.input_labels}, got {values.shape}")
        return values

    @staticmethod
    def _select(labels, wanted, what, names="signal names"):
        """Indices of `wanted` labels; a base name selects name[0], ..."""
        if wanted is None:
            return list(range(len(labels)))
        # A bare string would be taken letter by letter ("no signal named
        # 't'").
        if isinstance(wanted, (str, bytes)) or not isinstance(
                wanted, collections.abc.Iterable):
            raise ValueError(f"{what}: must be a list of {names}, got "
                             f"{wanted!r}")
        chosen = []
        for name in wanted:
            hits = [i for i, label in enumerate(labels)
                    if label == name or label.split("[")[0] == name]
            if not hits:
                raise ValueError(f"{what}: no signal named {name!r} among "
                                 f"{labels}")
            chosen += hits
        return chosen

    def _sampling(self, sample_periods, dt):
        names = self._block_names
        every = np.zeros(len(names), dtype=np.int64)
        period = np.zeros(len(names))
        for name in sample_periods or {}:
            if name not in names:
                raise ValueError(f"sample_periods: no block named {name!r} "
                                 f"in the diagram (blocks: {names})")
        chosen = {name: period
                  for name, _, _, period in self._block_settings() if period}
        # An error names where the period came from: the block's attribute
        # (set by the diagram builder, or by hand) or this run's argument.
        origin = {name: f"the sample_period of block {name!r}"
                  for name in chosen}
        chosen.update(sample_periods or {})
        origin.update({name: f"sample_periods[{name!r}]"
                       for name in sample_periods or {}})
        for name, value in chosen.items():
            if value is None:
                continue
            if isinstance(value, (bool, np.bool_)) or not isinstance(
                    value, numbers.Real):
                raise ValueError(
                    f"{origin[name]}: must be a number of "
                    f"seconds (0 or None: continuous), got {value!r}")
            if value == 0:
                continue
            steps = whole_steps(float(value), dt) if value > 0 else None
            if not steps:
                raise ValueError(
                    f"{origin[name]}: the period {value!r} s must "
                    f"be a positive whole multiple of dt = {dt!r} s")
            every[names.index(name)] = steps
            period[names.index(name)] = float(value)
        return every, period

    # -- simulation ----------------------------------------------------------

    def simulate(self, duration, *, dt=DEFAULT_DT, x0=None, params=None,
                 inputs=None, sample_periods=None, log_every=1,
                 log_outputs=None, log_states=None,
                 state_bound=DEFAULT_STATE_BOUND, output_bounds=None,
                 t0=0.0, threads=None, max_log_bytes=4 * 2 ** 30,
                 method="rk4"):
        """Simulate one member or a batch with a fixed step.

        Parameters
        ----------
        duration : float
            Simulated time, s; a whole number of steps `dt`.
        dt : float, optional
            Integration step, s (1e-4 by default).
        x0 : array_like, shape (nstates,) or (N, nstates), optional
            Initial states in ``state_labels`` order; zeros by default.
        params : dict or sequence of dict, optional
            Flat parameter dicts as python-control's ``params=`` takes
            them (``{"stc_alpha": 300}``); a sequence makes a batch, one
            member per dict. Keys override the blocks' defaults.
        inputs : array_like or dict, optional
            Constant values of the diagram's external inputs, shape
            (ninputs,) or (N, ninputs), or ``{label: value}``; 0 by default.
        sample_periods : dict, optional
            ``{block name: T_s}`` for blocks sampled with a zero-order
            hold; each T_s a whole multiple of `dt`, the samples at ``t0 +
            k T_s``. A block's attribute ``sample_period`` (which the
            diagram builder sets for a digital controller) is the default;
            None or 0 makes a block continuous.
        log_every : int, optional
            Log every this many steps, a whole number >= 1 (1: every
            step). The log ends at the last of these steps within
            `duration`: steps after it are run but not logged.
        log_outputs : list of str, optional
            Diagram outputs to log (a base name such as ``"tau"`` selects
            ``tau[0..2]``); all by default.
        log_states : list of str or False, optional
            States to log; all by default, none with False.
        state_bound : float, optional
            Stop a member when a state's magnitude exceeds this, > 0;
            ``inf`` for no bound.
        output_bounds : dict, optional
            ``{output label or base name: bound}``: stop a member when the
            magnitude of that diagram output exceeds the bound (> 0, as
            `state_bound`).
        t0 : float, optional
            Initial time, s.
        threads : int or None, optional
            Members run in parallel on this many threads, >= 1 (the
            compiled loop releases the GIL); None, the default, for
            numba's thread count (the cores).
        max_log_bytes : int, optional
            Refuse to allocate logs larger than this.
        method : {"rk4", "euler"}, optional
            Classical Runge-Kutta (four evaluations a step, the default) or
            forward Euler (one, first order). With Euler a block sampled at
            ``T_s = dt`` is evaluated and stepped exactly as in continuous
            mode, so the two results are equal; with RK4 they differ by
            O(dt), the hold keeping the block's output through the step's
            later stages. Euler is only first order: over the first second
            of the paper's task its contact force strays from RK4's by up
            to 160 N at dt = 1e-4 s and 1.9 N at 1e-5 s.

        Returns
        -------
        SimulationResult

        Notes
        -----
        RK4 evaluates every continuous block at the stage times ``t, t +
        dt/2, t + dt`` and states, feedthrough blocks included, so it is
        fourth order on a smooth diagram. A block that switches at a given
        time (the plant's payload, on from ``plant_payload_time``) is seen
        switched in the later stages of the step that reaches that time,
        on the grid or not: that one step's error is O(dt), and the run
        converges at first order across the switch (halving dt halves the
        error; for the plant alone and its 2 kg payload, 6e-6 rad/s in
        ``dq`` at dt = 1e-4 s). RK4 is stable while ``lambda dt`` stays in
        its region, ``|omega dt| < 2.83`` for an undamped mode: the
        plant's joint modes, up to 1170 rad/s with the links at the
        circle's centre, need dt < 2.4e-3 s. Beyond that a run grows until
        `state_bound` stops it; :meth:`rk4_stability` gives the limit about
        a state.
        """
        # Here rather than in _run: loading the machine code passes a
        # negative bound on purpose.
        _check_bound("state_bound", state_bound)
        for name, bound in (output_bounds or {}).items():
            _check_bound(f"output_bounds[{name!r}]", bound)
        return self._run(
            duration, dt=dt, x0=x0, params=params, inputs=inputs,
            sample_periods=sample_periods, log_every=log_every,
            log_outputs=log_outputs, log_states=log_states,
            state_bound=state_bound, output_bounds=output_bounds, t0=t0,
            threads=threads, max_log_bytes=max_log_bytes, method=method)[0]

    def _run(self, duration, *, dt, x0, params, inputs, sample_periods,
             log_every, log_outputs, log_states, state_bound, output_bounds,
             t0, threads, max_log_bytes, method):
        """simulate(), also returning the state derivatives at t0."""
        module = self._module
        if method not in METHODS:
            raise ValueError(f"method: {method!r} is not one of "
                             f"{', '.join(repr(m) for m in METHODS)}")
        rk4 = method == "rk4"
        dt = float(dt)
        if not dt > 0:
            raise ValueError(f"dt: must be > 0, got {dt!r}")
        nsteps = whole_steps(float(duration), dt)
        if duration < 0 or nsteps is None:
            raise ValueError(f"duration: {duration!r} s must be a "
                             f"non-negative whole number of steps dt = {dt!r}")
        # int() would truncate 2.5 steps to 2 without a word.
        whole = _whole_number(log_every)
        if whole is None or whole < 1:
            raise ValueError(f"log_every: must be a whole number >= 1 (of "
                             f"steps), got {log_every!r}")
        log_every = whole
        if threads is not None:
            # 0 and negative counts used to mean all cores and one thread.
            whole = _whole_number(threads)
            if whole is None or whole < 1:
                raise ValueError(f"threads: must be a whole number >= 1 (or "
                                 f"None for all cores), got {threads!r}")
            threads = whole
        param_list, x0, const = self._members(params, x0, inputs)
        count = x0.shape[0]
        every, period = self._sampling(sample_periods, dt)
        packed = self._packed_params(param_list, period)

        out_rows = self._select(self.output_labels, log_outputs, "log_outputs")
        state_rows = [] if log_states is False else self._select(
            self.state_labels, log_states, "log_states",
            "state names (or False)")
        n_log = nsteps // log_every + 1
        size = count * n_log * (len(out_rows) + len(state_rows)) * 8
        if size > max_log_bytes:
            raise ValueError(
                f"the logs would take {size / 2 ** 30:.1f} GiB (more than "
                f"max_log_bytes, {max_log_bytes / 2 ** 30:.3g} GiB): log less "
                f"often (log_every=, or a scenario's solver.log_rate), fewer "
                f"signals (log_outputs=, log_states=), or over a shorter "
                f"horizon")
        bound_rows, bound_values = [], []
        for name, bound in (output_bounds or {}).items():
            rows = self._select(self.output_labels, [name], "output_bounds")
            bound_rows += rows
            bound_values += [float(bound)] * len(rows)
        log_y = np.full((count, n_log, len(out_rows)), np.nan)
        log_x = np.full((count, n_log, len(state_rows)), np.nan)
        report = np.zeros((count, REPORT_SIZE))
        derivative = np.full(x0.shape, np.nan)
        state_bounds = np.full(len(self.state_labels), float(state_bound))
        shared = (
            *self._wiring, every, period, *self._block_ranges,
            np.int64(log_every), *csr(self._output_map[out_rows]),
            np.array(state_rows, dtype=np.int64), state_bounds,
            *csr(self._output_map[bound_rows]),
            np.array(bound_values, dtype=float))

        def run(m):
            module.simulate_member(
                float(t0), dt, np.int64(nsteps), rk4, x0[m],
                tuple(p[m] for p in packed), const[m], *shared, log_y[m],
                log_x[m], report[m], derivative[m])

        start = time.perf_counter()
        _run_members(run, count, threads)
        wall = time.perf_counter() - start
        result = SimulationResult._from_report(
            self, report, t0 + np.arange(n_log) * log_every * dt,
            log_y, log_x, [self.output_labels[i] for i in out_rows],
            [self.state_labels[i] for i in state_rows], bound_rows,
            bound_values, state_bound, param_list, dict(
                dt=dt, method=method, sample_periods={
                    name: float(period[i])
                    for i, name in enumerate(self._block_names) if every[i]},
                wall_time=wall, compile_time=self.compile_time))
        return result, derivative

    def _load_machine_code(self, kernels):
        """Load the kernels' and then the loop's machine code from the cache.

        In this order: the loop's cache carries the kernels' environments
        as the process that compiled it had them, numba shares environments
        by name, and a kernel loaded after the loop boxes its results
        through that copy, whose constants can differ from its own
        (python-control's call then fails: "'descr' is NULL").
        """
        for kernel in kernels:
            kernel.compile(SIGNATURE)
        # Every block continuous: a sampled block's period need not be a
        # multiple of the default step that this call takes. The negative
        # bound stops the member before its first evaluation, so that
        # loading runs no kernel on the zero state.
        self._run(
            0.0, dt=DEFAULT_DT, x0=None, params=None, inputs=None,
            sample_periods=dict.fromkeys(self._block_names), log_every=1,
            log_outputs=None, log_states=None, state_bound=-1.0,
            output_bounds=None, t0=0.0, threads=1, max_log_bytes=np.inf,
            method="rk4")

    def __getstate__(self):
        return dict(self.__dict__, system=None, _module=None, _blocks=None,
                    _pickled_settings=self._block_settings())

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._module = import_module_file(self._module_file)
        self._load_machine_code([
            getattr(importlib.import_module(module), qualname)
            for module, qualname in self._kernel_references])

    def evaluate(self, t, x, params=None, inputs=None):
        """One continuous evaluation of the diagram.

        Parameters
        ----------
        t : float
        x : array_like, shape (nstates,)
        params : dict, optional
        inputs : array_like or dict, optional

        Returns
        -------
        dx : ndarray, shape (nstates,)
            State derivative (every block continuous).
        y : ndarray, shape (noutputs,)
            Diagram outputs.
        """
        x = np.asarray(x, dtype=float)
        if x.shape != (len(self.state_labels),) or not (
                params is None or isinstance(params, dict)):
            raise ValueError("evaluate: one state vector and one params dict")
        result, derivative = self._run(
            0.0, dt=DEFAULT_DT, x0=x, params=params, inputs=inputs,
            sample_periods=dict.fromkeys(self._block_names),
            log_every=1, log_outputs=None,
            log_states=False, state_bound=np.inf, output_bounds=None,
            t0=float(t), threads=1, max_log_bytes=np.inf, method="rk4")
        return derivative[0], result.outputs[0, 0]

    def rk4_stability(self, x, dt=DEFAULT_DT, t=0.0, params=None,
                      inputs=None):
        """Linear stability of RK4 at step `dt` about the state `x`.

        The Jacobian of the (continuous) diagram is taken by central
        differences, and each eigenvalue lambda is checked against RK4's
        stability region ``|R(lambda dt)| <= 1``. The result is local: it
        holds near `x` and, for switching blocks, on the same side of the
        switching surface.

        Notes
        -----
        RK4's region crosses the negative real axis at ``lambda dt =
        -2.785`` and the imaginary axis at ``|lambda dt| = 2.828``. In the
        paper task the joints ring at 520 to 900 rad/s, but the fastest
        mode comes from the super-twisting term: about -1.5e4 rad/s at the
        start (a limit of 1.8e-4 s, so ``dt = 1e-4`` s has a margin of
        1.8) and about 4.7e3 rad/s once sliding (limit 6e-4 s). The check
        is local: that start mode scales with lambda, and lambda = 80 puts
        its limit at 9e-5 s, yet runs with lambda = 80 and 160 at ``dt =
        1e-4`` s stay bounded because the state leaves that region within
        a few steps. A mode that stays outside the region makes the run
        diverge, which stops the member (see the tests' stiff damping).

        Parameters
        ----------
        x : array_like, shape (nstates,)
        dt : float, optional
        t : float, optional
        params : dict, optional
        inputs : array_like or dict, optional

        Returns
        -------
        StabilityReport
        """
        x = np.asarray(x, dtype=float)
        jacobian = np.empty((x.size, x.size))
        for i in range(x.size):
            h = 1e-6 * max(1.0, abs(x[i]))
            up, down = x.copy(), x.copy()
            up[i] += h
            down[i] -= h
            jacobian[:, i] = (self.evaluate(t, up, params, inputs)[0]
                              - self.evaluate(t, down, params, inputs)[0]) \
                / (2 * h)
        eigenvalues = np.linalg.eigvals(jacobian)
        eigenvalues = eigenvalues[np.argsort(-np.abs(eigenvalues))]
        # Finite differences leave tiny positive real parts on undamped
        # modes; treat them as on the imaginary axis.
        tolerance = 1e-6 * np.abs(eigenvalues) + 1e-9
        decaying = eigenvalues.real <= tolerance
        modes = eigenvalues[decaying]
        modes = modes.real.clip(max=0.0) + 1j * modes.imag
        return StabilityReport(
            eigenvalues=eigenvalues, dt=float(dt),
            amplification=float(rk4_factor(modes * dt).max(initial=0.0)),
            dt_limit=float(min((rk4_step_limit(z) for z in modes),
                               default=np.inf)),
            unstable=eigenvalues[~decaying])


def _check_bound(name, bound):
    """Refuse a bound of :meth:`CompiledDiagram.simulate` that is not > 0.

    The loop stops when a magnitude exceeds the bound: NaN would never
    stop it, a bound <= 0 would at once (or on any non-zero value).
    """
    if isinstance(bound, (bool, np.bool_)) or not isinstance(
            bound, numbers.Real) or not bound > 0:
        raise ValueError(f"{name}: must be a number > 0 (inf: no bound), "
                         f"got {bound!r}")


def _whole_number(value):
    """`value` as an int if it is a whole number (2 or 2.0), else None.

    A bool is not one: ``threads=True`` is a slip, not one thread.
    """
    if isinstance(value, (bool, np.bool_)):
        return None
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real) and float(value).is_integer():
        return int(value)
    return None


def _run_members(run, count, threads):
    """Call run(m) for every member, spread over threads as they free up.

    Members are handed out one at a time, so a member that stops early
    frees its thread for the next one. An exception, in a worker or in
    this thread (KeyboardInterrupt on Ctrl-C), stops the handing out: the
    members already running finish, the threads are joined and the
    exception is raised.
    """
    threads = min(count, threads or numba.config.NUMBA_NUM_THREADS)
    if threads <= 1:
        for m in range(count):
            run(m)
        return
    members = iter(range(count))
    lock = threading.Lock()
    stop = threading.Event()

    def worker():
        while not stop.is_set():
            with lock:
                m = next(members, None)
            if m is None:
                return
            try:
                run(m)
            except BaseException:
                stop.set()
                raise

    with concurrent.futures.ThreadPoolExecutor(threads) as pool:
        futures = [pool.submit(worker) for _ in range(threads)]
        try:
            # Short waits: a signal's handler (Ctrl-C's KeyboardInterrupt)
            # runs between them, where a wait without a timeout is not
            # interrupted on every platform (on Windows, not at all).
            pending = futures
            while pending:
                done, pending = concurrent.futures.wait(
                    pending, timeout=0.05,
                    return_when=concurrent.futures.FIRST_EXCEPTION)
                for future in done:
                    future.result()
        except BaseException:
            # A member already running finishes: the compiled loop has
            # released the GIL and cannot be interrupted. The workers then
            # take no further member, and leaving the pool joins them.
            stop.set()
            raise
