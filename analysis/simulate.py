"""Simulating a diagram: the task's initial state and the two engines.

``engine="compiled"`` runs flexforce's fixed-step compiled engine
(:mod:`flexforce.analysis.engine`); ``engine="python-control"`` runs
``control.input_output_response`` on the same diagram, the reference path.
Both return a :class:`~flexforce.analysis.results.SimulationResult` on the
same uniform grid.
"""

from __future__ import annotations

import math
import sys
import time as _time

import numpy as np

from flexforce.blocks.observer import ObserverParams, observer_initial_state
from flexforce.blocks.params import check_keys
from flexforce.blocks.plant import static_motor_angles
from flexforce.blocks.reference import circle_output
from flexforce.blocks.robot import BATCH_LOOPS, inverse_kinematics

from .errors import SimulationDiverged, state_stop_reason
from .results import SimulationResult, group_signals

__all__ = ["initial_state", "compile_for_task", "simulate", "simulate_batch",
           "member_result", "time_grid", "DIVERGENCE_BOUND"]

DIVERGENCE_BOUND = 1e6
"""A state beyond this magnitude means the run has diverged."""


def time_grid(horizon, log_rate):
    """Uniform logging grid from 0 at `log_rate` samples/s.

    It ends at the last sample not after `horizon` (within a millionth of
    a sample period), where the compiled engine's log ends: a horizon of
    10.7 sample periods gives the 11 samples at 0 to 10 periods.
    """
    ratio = horizon * log_rate
    count = math.floor(ratio + 1e-6 * max(ratio, 1.0))
    return np.arange(count + 1) / log_rate


def _state_slices(diagram):
    slices = {}
    for index, system in enumerate(diagram.syslist):
        start = diagram.state_offset[index]
        slices[system.name] = slice(start, start + system.nstates)
    return slices


def initial_state(diagram, scenario, params=None, outputs=None):
    """The task's start: at rest on the wall, static equilibrium, F = 0.

    The wrist centre sits at the circle's first point, on the undeformed
    wall; the motors are at ``theta = q + K^-1 G(q)``; the observer starts
    from the measurements; the force PI and the controller's integrator
    start at zero; the switching block's derivative filter starts at the
    initial S, so that its S' estimate starts at zero.

    Parameters
    ----------
    diagram : control.InterconnectedSystem
        From :func:`flexforce.diagrams.hybrid.hybrid_force_position`.
    scenario : Scenario
    params : dict, optional
        Flat params of the run (python-control's ``params=``); the start
        follows them (a changed beta changes the initial S, a changed
        radius the start point).
    outputs : callable, optional
        ``outputs(t, x, params)``: the diagram's outputs, in the order of
        its ``output_labels``; python-control's ``diagram.output`` by
        default. The simulators pass the compiled engine's
        :meth:`~flexforce.analysis.engine.CompiledDiagram.evaluate`, which
        spares loading every block's kernel a second time.

    Returns
    -------
    ndarray, shape (diagram.nstates,)
    """
    params = params or {}
    # A replacement block's own parameters (a plant of other stiffness, a
    # circle of other radius) decide the start, not the scenario's.
    in_diagram = {system.name: getattr(system, "block_params", None)
                  for system in diagram.syslist}
    blocks = {}
    for name, block in scenario.block_params().items():
        own = in_diagram.get(name)
        if isinstance(own, type(block)):
            block = own
        blocks[name] = block.updated(params)
    plant = blocks["plant"]
    start = circle_output(0.0, np.zeros(0), np.zeros(0),
                          blocks["reference"].pack())[0:3]
    q0 = inverse_kinematics(start, plant.robot, scenario.ikm.right,
                            scenario.ikm.elbow_up)
    theta0 = static_motor_angles(q0, params=plant, time=0.0)
    x0 = np.zeros(diagram.nstates)
    slices = _state_slices(diagram)
    if "plant" in slices:
        x0[slices["plant"]] = np.concatenate(
            [q0, np.zeros(3), theta0, np.zeros(3)])
    observer = diagram.syslist[diagram.syslist_index["observer"]] \
        if "observer" in slices else None
    if isinstance(getattr(observer, "block_params", None), ObserverParams):
        x0[slices["observer"]] = observer_initial_state(
            theta0, np.zeros(3), params=observer.block_params.updated(params))
    sign = slices.get("sign")
    if sign is not None and sign.stop - sign.start == 3:
        if outputs is None:
            values = diagram.output(0.0, x0, np.zeros(diagram.ninputs),
                                    params=params)
        else:
            values = outputs(0.0, x0, params)
        labels = diagram.output_labels
        x0[sign] = [values[labels.index(f"S[{i}]")] for i in range(3)]
    return x0


def compile_for_task(diagram, *, announce=True):
    """The diagram compiled for a run of its task.

    :func:`~flexforce.analysis.engine.compile_diagram`, whose helper
    processes compile, after the kernels, the robot loops that
    :func:`initial_state` runs next (``blocks.robot.BATCH_LOOPS``).
    """
    from .engine import compile_diagram
    return compile_diagram(diagram, announce=announce,
                           prefetch=list(BATCH_LOOPS.values()))


def engine_outputs(compiled):
    """``outputs(t, x, params)`` for :func:`initial_state` from a
    :class:`~flexforce.analysis.engine.CompiledDiagram`."""
    return lambda t, x, params: compiled.evaluate(t, x, params or None)[1]


def simulate(diagram, scenario, *, horizon=None, engine=None, params=None,
             initial=None, progress=False):
    """Simulate a diagram on the scenario's task.

    Parameters
    ----------
    diagram : control.InterconnectedSystem
    scenario : Scenario
        Horizon, solver settings and initial state come from it.
    horizon : float, optional
        Overrides ``scenario.task.horizon``, s.
    engine : {"compiled", "python-control"}, optional
        Overrides ``scenario.solver.engine``.
    params : dict, optional
        Flat params that override the blocks' (python-control's ``params=``).
    initial : array_like, optional
        Initial state; :func:`initial_state` by default.
    progress : bool, optional
        Print the simulated time to stderr as the run goes.

    Returns
    -------
    SimulationResult

    Raises
    ------
    SimulationDiverged
        If the state leaves :data:`DIVERGENCE_BOUND` or becomes NaN; its
        ``result`` holds the run up to that point.
    """
    solver = scenario.solver
    horizon = scenario.task.horizon if horizon is None else float(horizon)
    engine = solver.engine if engine is None else engine
    if engine not in ("compiled", "python-control"):
        raise ValueError(f"engine: must be 'compiled' or 'python-control', "
                         f"got {engine!r}")
    if params is not None and not isinstance(params, dict):
        raise ValueError(f"params: must be one flat params dict, got "
                         f"{type(params).__name__}; simulate_batch runs a "
                         f"sequence of them")
    if engine == "compiled":
        from .engine import simulate_compiled
        return simulate_compiled(diagram, scenario, horizon=horizon,
                                 params=params, initial=initial,
                                 progress=progress)
    sampled = [s.name for s in diagram.syslist
               if getattr(s, "sample_period", None)]
    if sampled:
        raise ValueError(
            f"engine: python-control cannot hold the sampled blocks "
            f"{', '.join(sampled)} between samples; use the compiled engine "
            f"(engine='compiled', or --engine compiled)")
    # The compiled engine's checks, so that both engines take the same runs.
    from .engine import check_horizon, diagram_keys
    check_horizon(horizon, solver.dt)
    check_keys(params or {}, diagram_keys(diagram))
    x0 = initial_state(diagram, scenario, params) if initial is None else \
        np.asarray(initial, dtype=float)
    if x0.shape != (diagram.nstates,):
        raise ValueError(f"initial: must have shape ({diagram.nstates},), "
                         f"the diagram's states, got {x0.shape}")
    return _simulate_python_control(diagram, scenario, horizon, params, x0,
                                    progress)


def _simulate_python_control(diagram, scenario, horizon, params, x0,
                             progress):
    # Imported here: a cached run of the compiled engine loads this module
    # without python-control (flexforce.analysis.run_cache).
    import control as ct

    solver = scenario.solver
    grid = time_grid(horizon, solver.log_rate)
    seen = {"count": 0, "t": [], "x": [], "next": 0.0, "shown": -1.0}
    rhs = diagram._rhs

    def counted_rhs(t, x, u):
        seen["count"] += 1
        bad = ~(np.abs(x) <= DIVERGENCE_BOUND)
        if bad.any():
            first = int(np.argmax(bad))
            raise _Diverged(t, first, float(x[first]))
        if t >= seen["next"]:
            seen["t"].append(t)
            seen["x"].append(np.array(x))
            seen["next"] = t + 1.0 / solver.log_rate
        if progress and t - seen["shown"] >= 0.05 * horizon:
            seen["shown"] = t
            print(f"\r  simulated {t:6.3f} of {horizon:g} s", end="",
                  file=sys.stderr, flush=True)
        return rhs(t, x, u)

    diagram._rhs = counted_rhs
    start = _time.perf_counter()
    meta = {"engine": "python-control", "solver": solver.method}
    try:
        response = ct.input_output_response(
            diagram, grid, 0.0, x0, params=params or {},
            solve_ivp_method=solver.method,
            solve_ivp_kwargs=dict(rtol=solver.rtol, atol=solver.atol,
                                  max_step=solver.max_step))
    except _Diverged as stop:
        partial = _partial_result(diagram, seen, params, meta, start,
                                  grid)
        partial.meta["reason"] = state_stop_reason(
            stop.time, diagram.state_labels[stop.index], stop.value,
            DIVERGENCE_BOUND)
        raise SimulationDiverged(
            f"simulation diverged: {partial.meta['reason']}", partial) from None
    except RuntimeError as error:
        # python-control reports a NaN among the block outputs (the IKM's
        # answer to an unreachable point, for one) as an algebraic loop:
        # its fixed-point sweep never settles on NaN.
        if "algebraic loop" not in str(error):
            raise
        partial = _partial_result(diagram, seen, params, meta, start,
                                  grid)
        partial.meta["reason"] = (
            "a block output became NaN (for example the corrected path "
            "x_cd left the workspace); python-control reports this as an "
            "algebraic loop")
        raise SimulationDiverged(
            f"simulation diverged: {partial.meta['reason']}", partial) from None
    finally:
        if "_rhs" in diagram.__dict__:
            del diagram._rhs
        if progress:
            print(file=sys.stderr)
    meta.update(wall_time_s=_time.perf_counter() - start,
                rhs_evaluations=seen["count"], status="ok")
    signals = group_signals(diagram.output_labels, response.outputs.T)
    return SimulationResult(grid, signals, response.states.T,
                            diagram.state_labels, meta)


class _Diverged(Exception):
    def __init__(self, time, index, value):
        super().__init__(time)
        self.time, self.index, self.value = time, index, value


def _partial_result(diagram, seen, params, meta, start, grid):
    # The solver's evaluations interpolated onto the grid of a finished
    # run: they sit at its stages' times, neither steps nor grid points,
    # and the metrics take a uniform grid.
    recorded = np.array(seen["t"])
    evaluated = np.array(seen["x"]).reshape(len(recorded), diagram.nstates)
    time = grid[grid <= recorded[-1]] if recorded.size else grid[:0]
    states = np.empty((len(time), diagram.nstates))
    for column in range(diagram.nstates if time.size else 0):
        states[:, column] = np.interp(time, recorded, evaluated[:, column])
    diagram._update_params(params or {})
    outputs = np.full((len(time), diagram.noutputs), np.nan)
    for row, (t, x) in enumerate(zip(time, states)):
        try:
            outputs[row] = diagram._out(t, x, np.zeros(diagram.ninputs))
        except RuntimeError:
            break
    meta = dict(meta, wall_time_s=_time.perf_counter() - start,
                rhs_evaluations=seen["count"], status="diverged")
    return SimulationResult(time, group_signals(diagram.output_labels,
                                                outputs),
                            states, diagram.state_labels, meta)


def simulate_batch(diagram, scenario, params, *, horizon=None, threads=None):
    """Simulate a batch of parameter sets with the compiled engine.

    Every member starts from the task's initial state under its own params
    (:func:`initial_state`) and runs in the same compiled loop; the members
    run in parallel over the cores. A member that diverges is stopped and
    reported while the others go on.

    Parameters
    ----------
    diagram : control.InterconnectedSystem
    scenario : Scenario
    params : sequence of dict
        One flat params dict per member (``{"stc_alpha": 300.0}``).
    horizon : float, optional
        Overrides ``scenario.task.horizon``, s.
    threads : int, optional
        Threads over which the members are spread; all cores by default.

    Returns
    -------
    list of SimulationResult
        One per member, in order; ``meta["status"]`` is ``"ok"`` or
        ``"diverged"`` (with ``meta["reason"]``), ``meta["wall_time_s"]``
        is the member's share of the batch's wall time.
    """
    solver = scenario.solver
    horizon = scenario.task.horizon if horizon is None else float(horizon)
    members = [] if isinstance(params, dict) else list(params)
    if isinstance(params, dict) or not all(isinstance(p, dict)
                                           for p in members):
        raise ValueError(f"params: must be a sequence of dicts, one per "
                         f"member, got {type(params).__name__}")
    params = [dict(p) for p in members]
    if not params:
        raise ValueError("params: the batch needs at least one member")
    from .engine import check_horizon
    check_horizon(horizon, solver.dt)
    compiled = compile_for_task(diagram)
    outputs = engine_outputs(compiled)
    starts = []
    for index, member in enumerate(params):
        try:
            starts.append(initial_state(diagram, scenario, member, outputs))
        except ValueError as error:
            message = str(error).removeprefix("params: ")
            raise ValueError(f"params[{index}]: {message}") from None
    x0 = np.array(starts)
    batch = compiled.simulate(
        horizon, dt=solver.dt, x0=x0, params=params,
        log_every=_steps_per_log(solver), state_bound=DIVERGENCE_BOUND,
        threads=threads)
    share = batch.wall_time / len(params)
    results = []
    for member in range(len(params)):
        meta = {"engine": "compiled", "solver": f"RK4, dt = {solver.dt:g} s",
                "wall_time_s": share,
                "compile_time_s": compiled.compile_time,
                "rhs_evaluations": int(batch.rhs_evaluations[member]),
                "status": "ok" if batch.finished[member] else "diverged"}
        if not batch.finished[member]:
            meta["reason"] = batch.reasons[member]
        results.append(member_result(batch, member, meta))
    return results


def member_result(batch, member, meta):
    """One member of an engine batch as a result of its own.

    Returns a :class:`~flexforce.analysis.results.SimulationResult`. A
    stopped member keeps the rows logged before its stop (the engine
    leaves the later rows NaN).
    """
    outputs, states = batch.outputs[member], batch.states[member]
    kept = slice(None)
    if not batch.finished[member]:
        logged = np.concatenate([outputs, states], axis=1)
        kept = (~np.all(np.isnan(logged), axis=1) if logged.shape[1]
                else batch.time < batch.stop_time[member])
    return SimulationResult(
        batch.time[kept], group_signals(batch.output_labels, outputs[kept]),
        states[kept], batch.state_labels, meta)


def _steps_per_log(solver):
    steps = 1.0 / (solver.log_rate * solver.dt)
    if abs(steps - round(steps)) > 1e-9 * steps or round(steps) < 1:
        raise ValueError(
            f"solver.log_rate: {solver.log_rate:g} samples/s must divide "
            f"the step rate 1/dt = {1.0 / solver.dt:g} /s into whole steps")
    return int(round(steps))
