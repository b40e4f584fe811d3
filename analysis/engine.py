"""A compiled, multirate, batched simulator for flexforce block diagrams.

python-control simulates an :class:`~control.InterconnectedSystem` by
sweeping every block's output function until the signals settle, on every
right-hand-side evaluation, through Python. This module takes the same
diagram, whose blocks are :class:`~flexforce.blocks.system.KernelSystem`
objects, and turns it into one compiled loop:

* **Ordering.** The outputs of the blocks without direct feedthrough are
  evaluated first (they depend on state and time only), then the
  feedthrough blocks in a topological order of the feedthrough graph, so
  that every input is computed before it is read; there is no sweep over
  the diagram. Feedthrough is declared per block, not per signal, so a
  block-level cycle need not be an algebraic loop: in the paper diagram
  the controller's tau needs the switching block's sgn, which needs the
  controller's S, which needs no sgn. Such a cycle (and only it) is
  evaluated repeatedly until its inputs repeat exactly, two passes for
  the controller and the switching block; a genuine algebraic loop never
  settles and stops the run with a reason naming its blocks.
* **Code generation.** Python source for the fused loop is generated: it
  calls each block's own compiled kernels (imported, never retyped),
  gathers each block's input vector from the outputs through the
  diagram's connection gains, and fills the state derivative. The source
  lives in a cache directory under a name derived from a hash of its text
  (which records the digests of the kernels' source files), so numba's
  ``cache=True`` keeps the machine code between processes.
  :attr:`CompiledDiagram.compile_time` reports the one-off cost.
* **Integration.** Fixed-step classical Runge-Kutta (RK4), ``dt = 1e-4`` s
  by default, with the diagram's outputs and states logged every
  ``log_every`` steps into preallocated arrays.
  :meth:`CompiledDiagram.rk4_stability` linearises the diagram and gives
  the largest stable step.
* **Multirate.** A block can be sampled with a period ``T_s`` that is a
  whole number of steps: at the sample instants ``t_k`` its output is
  computed from its inputs at ``t_k`` (no computation delay) and held
  until the next instant (zero-order hold), and its state advances by one
  forward-Euler step of its own update kernel,
  ``x(t_k + T_s) = x(t_k) + T_s f(t_k, x(t_k), u(t_k))``, taking that
  value at ``t_k + T_s``; the continuous blocks integrate with RK4
  meanwhile. Sensor blocks (quantisation, noise from
  :func:`~flexforce.blocks.sensors.gaussian_noise`) are ordinary
  blocks sampled the same way.
* **Batches.** N parameter sets (flat python-control ``params`` dicts) and
  initial states run as N members, handed one at a time to as many
  threads as there are cores (the compiled loop releases the GIL); a
  member's result does not depend on the rest of the batch.
* **Divergence.** A non-finite signal or state, a state beyond a bound or
  a diagram output beyond its bound stops that member only, with the time,
  the signal and the value recorded; everything logged before stays.

How a sampled block relates to the continuous run: with ``T_s = dt`` the
sampled block is evaluated once per step, at the step's start, and its
state takes an Euler step, while in continuous mode RK4 evaluates it at
its four stages. The two schemes therefore differ by O(dt) (the hold
delays the block's output by dt/2 on average); they are not equal, and the
tests check that first-order convergence rather than an identity. The
multirate scheme itself is checked exactly against an independent
implementation built from python-control's own interconnection.

Compilation takes tens of seconds the first time: numba compiles every
kernel (when its own cache is empty), then LLVM optimises them once more
inside the fused loop; a cached diagram loads in well under a second. The
``flexforce`` command compiles at LLVM level 1 (``NUMBA_OPT=1`` unless
set), which on the paper's diagram shortened a first, uncached
compilation by about a tenth (31.5 s to 28.3 s) and left the run's speed
the same within 3 %; from Python, numba's default level 3 applies unless
NUMBA_OPT is set.

Examples
--------
>>> compiled = compile_diagram(diagram)                     # doctest: +SKIP
>>> result = compiled.simulate(0.5, x0=x0, params=[{"stc_alpha": 300},
...                                                {"stc_alpha": 600}])
>>> result.output("tau[0]", member=1)                       # doctest: +SKIP
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import difflib
import hashlib
import importlib
import importlib.util
import inspect
import os
import platform
import sys
import threading
import time
from pathlib import Path

import control as ct
import numba
import numpy as np

__all__ = ["compile_diagram", "simulate", "simulate_compiled",
           "CompiledDiagram",
           "SimulationResult", "StabilityReport",
           "cache_directory"]

DEFAULT_DT = 1e-4
"""Default integration step, s."""

DEFAULT_STATE_BOUND = 1e6
"""Default bound on the magnitude of every state (SI units)."""

# Member status codes written by the compiled loop.
(_RUNNING, _BAD_STATE, _STATE_BOUND, _BAD_SIGNAL, _OUTPUT_BOUND,
 _UNSETTLED) = range(6)
_REPORT_SIZE = 6   # code, time, index, value, evaluations, steps done


def cache_directory():
    """Directory of the generated sources and their machine code.

    ``$FLEXFORCE_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/flexforce/
    engine`` (``~/.cache/flexforce/engine``).
    """
    if os.environ.get("FLEXFORCE_CACHE_DIR"):
        return Path(os.environ["FLEXFORCE_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "flexforce" / "engine"


# --------------------------------------------------------------------------
# The diagram as index arrays
# --------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class _Block:
    """One subsystem: its kernels and where its signals sit."""
    index: int
    name: str
    system: object
    state_start: int
    state_stop: int
    input_start: int
    input_stop: int
    output_start: int
    output_stop: int


def _kernel_reference(kernel, block, role):
    """Return (module, qualname) by which generated code imports `kernel`."""
    function = getattr(kernel, "py_func", None)
    if function is None or not hasattr(kernel, "signatures"):
        raise TypeError(
            f"block {block!r}: its {role} kernel {kernel!r} is not a "
            f"numba-compiled function (decorate it with @njit(cache=True))")
    module, qualname = function.__module__, function.__qualname__
    found = sys.modules.get(module)
    if "<locals>" in qualname or found is None or \
            getattr(found, qualname, None) is not kernel:
        raise TypeError(
            f"block {block!r}: its {role} kernel {qualname} must be a "
            f"module-level function importable as {module}.{qualname}, so "
            f"that generated code can import it")
    return module, qualname


def _code_names(code):
    names = set(code.co_names)
    for constant in code.co_consts:
        if inspect.iscode(constant):
            names |= _code_names(constant)
    return names


def _source_digests(kernels):
    """SHA-256 prefixes of the files that define `kernels` and what they call.

    The compiled functions that a kernel refers to, directly or through a
    module attribute, are followed recursively, so that editing a kernel or
    a helper it calls (robot.py for the plant) makes a new cache entry.
    """
    files, seen, pending = set(), set(), list(kernels)
    while pending:
        kernel = pending.pop()
        if id(kernel) in seen:
            continue
        seen.add(id(kernel))
        function = kernel.py_func
        source = inspect.getsourcefile(function)
        if source:
            files.add(Path(source).resolve())
        names = _code_names(function.__code__)
        for name in names:
            target = function.__globals__.get(name)
            if inspect.ismodule(target):
                pending += [getattr(target, attribute) for attribute in names
                            if hasattr(getattr(target, attribute, None),
                                       "py_func")]
            elif hasattr(target, "py_func"):
                pending.append(target)
    return {str(f): hashlib.sha256(f.read_bytes()).hexdigest()[:16]
            for f in sorted(files)}


def _blocks_of(system):
    if not isinstance(system, ct.InterconnectedSystem):
        raise TypeError(f"expected a control.InterconnectedSystem, got "
                        f"{type(system).__name__}")
    if not system.isctime():
        raise ValueError(
            f"{system.name}: the engine simulates continuous-time "
            f"diagrams (dt = {system.dt}); mark blocks as sampled with "
            f"sample_periods= instead of giving them a discrete timebase")
    blocks = []
    for i, sub in enumerate(system.syslist):
        for attribute in ("update_kernel", "output_kernel", "feedthrough",
                          "block_params"):
            if not hasattr(sub, attribute):
                raise TypeError(
                    f"block {sub.name!r} is a {type(sub).__name__}, not a "
                    f"flexforce KernelSystem (it has no {attribute})")
        if not sub.isctime():
            raise ValueError(f"block {sub.name!r} has the discrete timebase "
                             f"dt = {sub.dt}; use sample_periods= instead")
        blocks.append(_Block(
            i, sub.name, sub,
            system.state_offset[i], system.state_offset[i] + sub.nstates,
            system.input_offset[i], system.input_offset[i] + sub.ninputs,
            system.output_offset[i], system.output_offset[i] + sub.noutputs))
    return blocks


def _evaluation_order(system, blocks):
    """Blocks in evaluation order, grouped where feedthrough forms cycles.

    Returns a list of groups (lists of block indices): first every block
    without feedthrough, alone, then the strongly connected components of
    the feedthrough graph in topological order. A group of several blocks
    (or of one that feeds itself) is a block-level cycle: the paper
    diagram's controller and switching block are one (tau needs sgn, sgn
    needs S, S does not need sgn), so such a group is evaluated repeatedly
    until its inputs repeat, which is how python-control's sweep settles
    it; see :func:`_generate_source`.
    """
    owner = np.empty(system.connect_map.shape[1], dtype=int)
    for block in blocks:
        owner[block.output_start:block.output_stop] = block.index
    through = [b.index for b in blocks if b.system.feedthrough]
    feeds = {i: set() for i in through}
    for i in through:
        block = blocks[i]
        rows = system.connect_map[block.input_start:block.input_stop]
        for source in owner[np.flatnonzero(np.any(rows != 0, axis=0))]:
            if blocks[source].system.feedthrough:
                feeds[int(source)].add(i)
    reach = {}
    for i in through:
        seen, pending = set(), list(feeds[i])
        while pending:
            j = pending.pop()
            if j not in seen:
                seen.add(j)
                pending += feeds[j]
        reach[i] = seen
    components, placed = [], set()
    for i in through:
        if i not in placed:
            component = sorted({i} | {j for j in reach[i] if i in reach[j]})
            placed.update(component)
            components.append(component)
    groups = [[b.index] for b in blocks if not b.system.feedthrough]
    remaining = list(components)
    while remaining:
        # The first component that no other remaining one feeds.
        for component in remaining:
            if not any(set(component) & reach[j] for other in remaining
                       if other is not component for j in other):
                break
        groups.append(_cycle_order(component, blocks, system))
        remaining.remove(component)
    return groups


def _is_loop(group, blocks, system):
    if len(group) > 1:
        return True
    block = blocks[group[0]]
    rows = system.connect_map[block.input_start:block.input_stop,
                              block.output_start:block.output_stop]
    return block.system.feedthrough and bool(np.any(rows != 0))


def _cycle_order(component, blocks, system):
    """Blocks of a cycle, those with the fewest inputs from it first.

    Any order settles to the same values; this one tends to need fewer
    evaluations, because a block fed mostly from outside the cycle (the
    controller, whose S ignores sgn) computes right outputs on its first
    pass.
    """
    inside = np.zeros(system.connect_map.shape[1], dtype=bool)
    for i in component:
        inside[blocks[i].output_start:blocks[i].output_stop] = True

    def share(i):
        rows = system.connect_map[blocks[i].input_start:blocks[i].input_stop]
        fed = np.any(rows[:, inside] != 0, axis=1)
        return fed.mean() if fed.size else 0.0, i

    return sorted(component, key=share)


def _csr(matrix):
    """Row pointer, column index and value arrays of a dense matrix."""
    rows, cols = np.nonzero(matrix)
    indptr = np.zeros(matrix.shape[0] + 1, dtype=np.int64)
    np.add.at(indptr, rows + 1, 1)
    return (np.cumsum(indptr), cols.astype(np.int64),
            np.ascontiguousarray(matrix[rows, cols], dtype=float))


def _check_block(block):
    """Kernel output sizes and the absence of undeclared feedthrough."""
    sub = block.system
    packed = sub.block_params.pack()
    x = np.zeros(sub.nstates)
    u = np.zeros(sub.ninputs)
    y = np.asarray(sub.output_kernel(0.0, x, u, packed))
    if y.shape != (sub.noutputs,):
        raise ValueError(
            f"block {block.name!r}: its output kernel returns shape "
            f"{y.shape}, the block declares {sub.noutputs} outputs")
    if sub.nstates:
        dx = np.asarray(sub.update_kernel(0.0, x, u, packed))
        if dx.shape != (sub.nstates,):
            raise ValueError(
                f"block {block.name!r}: its update kernel returns shape "
                f"{dx.shape}, the block declares {sub.nstates} states")
    if not sub.feedthrough and sub.ninputs:
        probe = np.linspace(0.3, 0.7, sub.ninputs)
        moved = np.asarray(sub.output_kernel(0.0, x, probe, packed))
        if not np.array_equal(y, moved, equal_nan=True):
            raise ValueError(
                f"block {block.name!r} is declared without feedthrough but "
                f"its output changes with its input; create it with "
                f"feedthrough=True")


# --------------------------------------------------------------------------
# Code generation
# --------------------------------------------------------------------------

_HEADER = '''\
"""Fused evaluation and RK4 loop of the diagram {name!r}.

Generated by flexforce.analysis.engine; do not edit. Evaluation order
(parentheses: a cycle, repeated until it settles):
{order}.
"""
# numba {numba}, numpy {numpy}, python {python}
# kernel sources (sha256 prefixes):
{digests}
import math

import numpy as np
from numba import njit

{imports}
'''

_HELPERS = """

@njit(cache=True)
def combine(signals, indptr, index, gain, out):
    \"\"\"Diagram outputs (rows of the output map) from the signals.\"\"\"
    for row in range(out.shape[0]):
        total = 0.0
        for k in range(indptr[row], indptr[row + 1]):
            total += gain[k] * signals[index[k]]
        out[row] = total
"""

# The evaluation code is pasted into the loop rather than called: numba
# re-optimises every kernel a function links in, once per level of calls,
# and the kernels dominate the compile time.
_MEMBER = """

@njit(cache=True, nogil=True)
def simulate_member(t0, dt, nsteps, x0, params, const, indptr, index, gain,
                    sample_every, sample_period, out_start, out_stop,
                    state_start, state_stop, log_every, log_indptr,
                    log_index, log_gain, log_states, state_bound,
                    bound_indptr, bound_index, bound_gain, bound_value,
                    log_y, log_x, report, derivative):
    \"\"\"RK4 of one member; sampled blocks are held and stepped by Euler.

    `derivative` receives the state derivative at t0 (every block live).
    \"\"\"
    nx = x0.shape[0]
    nblocks = sample_every.shape[0]
    x = x0.copy()
    xs = x0.copy()
    stages = np.zeros((4, nx))
    # Euler steps of the sampled blocks wait here for their next instant.
    sampled_next = x0.copy()
    signals = np.zeros(N_SIGNALS)
    held = np.zeros(N_SIGNALS)
    used = np.zeros(N_SIGNALS)
    zero_input = np.zeros(N_SIGNALS)
    bounded = np.zeros(bound_value.shape[0])
    logged = np.zeros(log_y.shape[1])
    live = np.ones(nblocks, dtype=np.bool_)
    stage_live = np.empty(nblocks, dtype=np.bool_)
    mask = np.ones(nblocks, dtype=np.bool_)
    for b in range(nblocks):
        stage_live[b] = sample_every[b] == 0
    half = 0.5 * dt
    evaluations = 0
    code = RUNNING
    where = -1
    value = 0.0
    t = t0
    step = 0
    while True:
        t = t0 + step * dt
        for b in range(nblocks):
            live[b] = sample_every[b] == 0 or step % sample_every[b] == 0
            if sample_every[b] > 0 and live[b]:
                for i in range(state_start[b], state_stop[b]):
                    x[i] = sampled_next[i]
        for i in range(nx):
            if not math.isfinite(x[i]):
                code, where, value = BAD_STATE, i, x[i]
                break
            if abs(x[i]) > state_bound[i]:
                code, where, value = STATE_BOUND, i, x[i]
                break
        if code != RUNNING:
            break
        for stage in range(4):
            if stage == 0:
                ts = t
                for i in range(nx):
                    xs[i] = x[i]
                for b in range(nblocks):
                    mask[b] = live[b]
            else:
                advance = dt if stage == 3 else half
                ts = t + advance
                for i in range(nx):
                    xs[i] = x[i] + advance * stages[stage - 1, i]
                for b in range(nblocks):
                    mask[b] = stage_live[b]
            deriv = stages[stage]
{evaluation}
            evaluations += 1
            if unsettled >= 0:
                code, where, value = UNSETTLED, unsettled, ts
                break
            if stage > 0:
                continue
            if step == 0:
                for i in range(nx):
                    derivative[i] = deriv[i]
            for b in range(nblocks):
                if sample_every[b] > 0 and live[b]:
                    for i in range(out_start[b], out_stop[b]):
                        held[i] = signals[i]
            if step % log_every == 0:
                row = step // log_every
                combine(signals, log_indptr, log_index, log_gain, logged)
                for i in range(logged.shape[0]):
                    log_y[row, i] = logged[i]
                for i in range(log_states.shape[0]):
                    log_x[row, i] = x[log_states[i]]
            for i in range(N_SIGNALS):
                if not math.isfinite(signals[i]):
                    code, where, value = BAD_SIGNAL, i, signals[i]
                    break
            combine(signals, bound_indptr, bound_index, bound_gain, bounded)
            for i in range(bounded.shape[0]):
                if code == RUNNING and abs(bounded[i]) > bound_value[i]:
                    code, where, value = OUTPUT_BOUND, i, bounded[i]
            if code != RUNNING or step == nsteps:
                break
            for b in range(nblocks):
                if sample_every[b] > 0 and live[b]:
                    for i in range(state_start[b], state_stop[b]):
                        sampled_next[i] = x[i] + sample_period[b] * deriv[i]
                        deriv[i] = 0.0
        if code != RUNNING or step == nsteps:
            break
        sixth = dt / 6.0
        for i in range(nx):
            x[i] += sixth * (stages[0, i] + 2.0 * (stages[1, i] + stages[2, i])
                             + stages[3, i])
        step += 1
    report[0] = code
    report[1] = t
    report[2] = where
    report[3] = value
    report[4] = evaluations
    report[5] = step
"""


def _generate_source(system, blocks, groups, digests):
    """Python source of the fused loop of `system`.

    The evaluation calls each block's kernels in the order of `groups`.
    A block without feedthrough gets a zero input vector (its output must
    not depend on it, which :func:`_check_block` verifies). A feedthrough
    block first gathers its inputs from the outputs computed before it. A
    cycle group sweeps over its blocks, evaluating a block again only when
    its gathered inputs differ, bit for bit, from the ones its outputs came
    from, until a sweep evaluates nothing: its outputs are then consistent
    (for the controller and the switching block: controller, sign,
    controller). A group that still changes after as many sweeps as it has
    outputs is a genuine algebraic loop; it stops the member with that
    reason.
    """
    n_outputs = system.connect_map.shape[1]
    imports, lines = [], []
    for b in blocks:
        module, name = _kernel_reference(b.system.output_kernel, b.name,
                                         "output")
        imports.append(f"from {module} import {name} as output_{b.index}")
        if b.system.nstates:
            module, name = _kernel_reference(b.system.update_kernel, b.name,
                                             "update")
            imports.append(f"from {module} import {name} as update_{b.index}")

    def inputs(b):
        return n_outputs + b.input_start, n_outputs + b.input_stop

    # Loops are written out rather than called: numba compiles a helper
    # once per call site here, which costs more than the loops.
    def gather(b, pad=""):
        if b.system.ninputs:
            lines.extend(pad + line for line in (
                f"for row in range({b.input_start}, {b.input_stop}):",
                "    total = const[row]",
                "    for k in range(indptr[row], indptr[row + 1]):",
                "        total += gain[k] * signals[index[k]]",
                f"    signals[{n_outputs} + row] = total"))

    def copy(target, source, start, stop, pad):
        lines.extend(pad + line for line in (
            f"for i in range({start}, {stop}):",
            f"    {target}[i] = {source}[i]"))

    def call(kind, b, u):
        return (f"{kind}_{b.index}(ts, xs[{b.state_start}:{b.state_stop}], "
                f"{u}, params[{b.index}])")

    def output(b, pad=""):
        if b.system.feedthrough:
            start, stop = inputs(b)
            u = f"signals[{start}:{stop}]"
        else:
            u = f"zero_input[0:{b.system.ninputs}]"
        lines.extend(pad + line for line in (
            f"if mask[{b.index}]:",
            f"    values = {call('output', b, u)}",
            f"    for i in range({b.system.noutputs}):",
            f"        signals[{b.output_start} + i] = values[i]",
            "else:"))
        copy("signals", "held", b.output_start, b.output_stop, pad + "    ")

    loops = []
    lines.append("unsettled = -1")
    for group in groups:
        members = [blocks[i] for i in group]
        if not _is_loop(group, blocks, system):
            b = members[0]
            kind = "feedthrough" if b.system.feedthrough else \
                "no feedthrough"
            lines.append(f"# {b.name} ({kind})")
            if b.system.feedthrough:
                gather(b)
            output(b)
            continue
        passes = sum(b.system.noutputs for b in members) + 2
        names = ", ".join(repr(b.name) for b in members)
        lines += [f"# cycle {len(loops)}: {names}; a block runs again only "
                  f"when its inputs changed",
                  f"for sweep in range({passes}):",
                  "    settled = True"]
        for b in members:
            start, stop = inputs(b)
            gather(b, "    ")
            # Bit for bit, with NaN equal to NaN.
            lines += ["    fresh = sweep == 0",
                      f"    for i in range({start}, {stop}):",
                      "        if signals[i] != used[i] and not ("
                      "signals[i] != signals[i] and used[i] != used[i]):",
                      "            fresh = True",
                      "    if fresh:",
                      "        settled = False"]
            copy("used", "signals", start, stop, "        ")
            output(b, "        ")
        lines += ["    if settled:",
                  "        break",
                  f"    if sweep == {passes - 1}:",
                  f"        unsettled = {len(loops)}"]
        loops.append([b.name for b in members])
    lines.append("# inputs of the blocks without feedthrough")
    for group in groups:
        b = blocks[group[0]]
        if not b.system.feedthrough:
            gather(b)
    lines.append("# state derivatives")
    for b in blocks:
        if not b.system.nstates:
            continue
        start, stop = inputs(b)
        lines += [f"if mask[{b.index}]:",
                  f"    values = "
                  f"{call('update', b, f'signals[{start}:{stop}]')}",
                  f"    for i in range({b.system.nstates}):",
                  f"        deriv[{b.state_start} + i] = values[i]",
                  "else:",
                  f"    for i in range({b.state_start}, {b.state_stop}):",
                  "        deriv[i] = 0.0"]

    constants = (
        f"\nN_SIGNALS = {n_outputs + system.connect_map.shape[0]}\n"
        f"RUNNING, BAD_STATE, STATE_BOUND, BAD_SIGNAL, OUTPUT_BOUND, "
        f"UNSETTLED = {_RUNNING}, {_BAD_STATE}, {_STATE_BOUND}, "
        f"{_BAD_SIGNAL}, {_OUTPUT_BOUND}, {_UNSETTLED}\n")
    order = [", ".join(repr(blocks[i].name) for i in group)
             if len(group) == 1 else
             "(" + ", ".join(repr(blocks[i].name) for i in group) + ")"
             for group in groups]
    header = _HEADER.format(
        name=system.name, order=", ".join(order),
        numba=numba.__version__, numpy=np.__version__,
        python=platform.python_version(),
        digests="\n".join(f"#   {k}: {v}" for k, v in digests.items()),
        imports="\n".join(imports))
    evaluation = "\n".join(" " * 12 + line for line in lines)
    return (header + constants + _HELPERS
            + _MEMBER.replace("{evaluation}", evaluation)), loops


_MODULES = {}


def _load_module(source, cache_dir, announce, check):
    """Write `source` under its hash in `cache_dir` and import it.

    `check` runs before a source is written the first time; the hash
    covers everything it checks, so a cached source has passed it.
    """
    digest = hashlib.sha256(source.encode()).hexdigest()[:20]
    if digest in _MODULES:
        return _MODULES[digest], True
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    path = cache_dir / f"diagram_{digest}.py"
    seen = path.exists()
    if not seen and announce:
        # Before the check, which compiles every kernel that is not cached.
        print(f"flexforce engine: compiling the diagram (first use; this "
              f"takes up to a minute, later runs load it from {cache_dir})",
              file=sys.stderr, flush=True)
    if not seen:
        check()
        # Written once and never touched again: numba's cache index keys
        # on the file's timestamp.
        partial = path.with_suffix(f".{os.getpid()}.tmp")
        partial.write_text(source)
        os.replace(partial, path)
    name = f"flexforce_engine_{digest}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _MODULES[digest] = module
    return module, False


# --------------------------------------------------------------------------
# Public interface
# --------------------------------------------------------------------------

def compile_diagram(system, *, cache_dir=None, announce=True):
    """Compile a diagram of KernelSystem blocks for the engine.

    Parameters
    ----------
    system : control.InterconnectedSystem
        A continuous-time diagram built with :func:`control.interconnect`
        whose subsystems are :class:`~flexforce.blocks.system.KernelSystem`.
    cache_dir : str or Path, optional
        Where the generated source and numba's machine code are kept;
        :func:`cache_directory` by default.
    announce : bool, optional
        Print a message on stderr when the diagram is compiled for the
        first time (it takes tens of seconds).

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
    blocks = _blocks_of(system)
    groups = _evaluation_order(system, blocks)
    kernels = [b.system.output_kernel for b in blocks] + [
        b.system.update_kernel for b in blocks if b.system.nstates]
    source, loops = _generate_source(system, blocks, groups,
                                     _source_digests(kernels))
    module, in_process = _load_module(
        source, cache_dir or cache_directory(), announce,
        check=lambda: [_check_block(block) for block in blocks])
    compiled = CompiledDiagram(system, blocks, groups, loops, module, source)
    if not in_process:
        compiled._warm_up()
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
        Keywords of :meth:`CompiledDiagram.simulate`, plus ``cache_dir``
        and ``announce`` of :func:`compile_diagram`.

    Returns
    -------
    SimulationResult
    """
    compile_options = {k: options.pop(k) for k in ("cache_dir", "announce")
                       if k in options}
    return compile_diagram(system, **compile_options).simulate(
        duration, **options)


def simulate_compiled(diagram, scenario, *, horizon, params=None,
                      initial=None, progress=False):
    """Run a diagram on a scenario's task with the engine.

    The compiled path of :func:`flexforce.analysis.simulate.simulate`: the
    scenario's ``solver.dt`` is the step and ``solver.log_rate`` the
    logging rate (a whole number of steps per sample), blocks with a
    ``sample_period`` attribute are sampled, and a state beyond
    :data:`~flexforce.analysis.simulate.DIVERGENCE_BOUND` stops the run.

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
        Signals on the uniform log grid; ``meta`` adds ``compile_time_s``
        and ``sample_periods`` to the usual keys.

    Raises
    ------
    SimulationDiverged
        If the run stopped; its ``result`` holds the run up to the stop.
    """
    from .errors import SimulationDiverged
    from .simulate import (DIVERGENCE_BOUND, _steps_per_log, engine_outputs,
                           initial_state, member_result)

    solver = scenario.solver
    compiled = compile_diagram(diagram, announce=True)
    if initial is None:
        initial = initial_state(diagram, scenario, params,
                                engine_outputs(compiled))
    result = compiled.simulate(
        horizon, dt=solver.dt, x0=initial, params=params or {},
        log_every=_steps_per_log(solver), state_bound=DIVERGENCE_BOUND)
    meta = {"engine": "compiled", "solver": f"RK4, dt = {solver.dt:g} s",
            "wall_time_s": result.wall_time,
            "compile_time_s": compiled.compile_time,
            "rhs_evaluations": int(result.rhs_evaluations[0]),
            "sample_periods": result.sample_periods,
            "status": "ok" if result.finished[0] else "diverged"}
    if progress:
        print(f"  simulated {horizon:g} s in {result.wall_time:.2f} s "
              f"(compiled engine)", file=sys.stderr, flush=True)
    if not result.finished[0]:
        meta["reason"] = result.reasons[0]
    run = member_result(result, 0, meta)
    if not result.finished[0]:
        raise SimulationDiverged(f"simulation diverged: {result.reasons[0]}",
                                 run)
    return run


@dataclasses.dataclass
class StabilityReport:
    """Linear stability of RK4 about one state; see :meth:`rk4_stability`.

    Attributes
    ----------
    eigenvalues : ndarray
        Eigenvalues of the diagram's Jacobian, 1/s, fastest first.
    dt : float
        The step examined, s.
    amplification : float
        Largest ``|R(lambda dt)|`` over the eigenvalues with ``Re <= 0``,
        with ``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``; <= 1 is stable.
    dt_limit : float
        Largest step for which every eigenvalue with ``Re <= 0`` lies in
        RK4's stability region, s.
    unstable : ndarray
        Eigenvalues with positive real part: the linearised diagram itself
        grows there, whatever the step.
    """

    eigenvalues: np.ndarray
    dt: float
    amplification: float
    dt_limit: float
    unstable: np.ndarray

    @property
    def stable(self):
        """True when the step is inside RK4's region for every stable mode."""
        return self.amplification <= 1.0


def _rk4_factor(z):
    return np.abs(1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24)


def _rk4_step_limit(eigenvalue):
    """Largest h with |R(eigenvalue h)| <= 1 (eigenvalue with Re <= 0)."""
    size = abs(eigenvalue)
    if size == 0.0:
        return np.inf
    # RK4's region lies inside |z| < 2.8; bisect on the first exit.
    low, high = 0.0, 3.0 / size
    grid = np.linspace(0.0, high, 600)[1:]
    outside = np.flatnonzero(_rk4_factor(eigenvalue * grid) > 1.0 + 1e-12)
    if outside.size == 0:
        return high
    high = grid[outside[0]]
    low = grid[outside[0] - 1] if outside[0] > 0 else 0.0
    for _ in range(60):
        middle = 0.5 * (low + high)
        if _rk4_factor(eigenvalue * middle) > 1.0 + 1e-12:
            high = middle
        else:
            low = middle
    return low


class CompiledDiagram:
    """A diagram compiled by :func:`compile_diagram`.

    Attributes
    ----------
    system : control.InterconnectedSystem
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

    def __init__(self, system, blocks, groups, cycles, module, source):
        self.system = system
        self._blocks = blocks
        self._module = module
        self.order = [blocks[i].name for group in groups for i in group]
        self.cycles = cycles
        self.source = source
        self.state_labels = list(system.state_labels)
        self.output_labels = list(system.output_labels)
        self.input_labels = list(system.input_labels)
        n_outputs = system.connect_map.shape[1]
        self._n_signals = n_outputs + system.connect_map.shape[0]
        self._wiring = _csr(system.connect_map)
        self._output_map = np.zeros((system.noutputs, self._n_signals))
        self._output_map[:, :system.output_map.shape[1]] = system.output_map
        self._signal_labels = (
            [f"{b.name}.{label}" for b in blocks
             for label in b.system.output_labels]
            + [f"{b.name}.{label}" for b in blocks
               for label in b.system.input_labels])
        self._keys = set(system.params)
        for b in blocks:
            self._keys.update(b.system.params)
        self.compile_time = 0.0
        self.from_cache = False

    # -- argument preparation ------------------------------------------------

    def _packed_params(self, members):
        """Per block, the (N, P) matrix of packed parameters of the members.

        A member's flat dict overrides the diagram's params, which override
        the block's own, as python-control merges them.
        """
        packed = []
        for b in self._blocks:
            base = {**b.system.params, **self.system.params}
            rows = [b.system.block_params.updated({**base, **flat}).pack()
                    for flat in members]
            packed.append(np.ascontiguousarray(np.array(rows, dtype=float)))
        return tuple(packed)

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
        if len(param_list) == 1:
            param_list = param_list * count
        for flat in param_list:
            for key in flat:
                if key not in self._keys:
                    close = difflib.get_close_matches(key, self._keys, 3)
                    hint = f"; did you mean {close}?" if close else \
                        f"; the diagram's keys are {sorted(self._keys)}"
                    raise ValueError(f"params: unknown key {key!r}{hint}")
        nx = len(self.state_labels)
        if x0.shape not in ((nx,), (count, nx)):
            raise ValueError(f"x0: must have shape ({nx},) or ({count}, "
                             f"{nx}) for the states {self.state_labels}, "
                             f"got {x0.shape}")
        x0 = np.array(np.broadcast_to(x0, (count, nx)), order="C")
        inputs = np.broadcast_to(inputs, (count, len(self.input_labels)))
        const = np.ascontiguousarray(inputs @ self.system.input_map.T)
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
    def _select(labels, wanted, what):
        """Indices of `wanted` labels; a base name selects name[0], ..."""
        if wanted is None:
            return list(range(len(labels)))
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
        names = [b.name for b in self._blocks]
        every = np.zeros(len(names), dtype=np.int64)
        period = np.zeros(len(names))
        for name in sample_periods or {}:
            if name not in names:
                raise ValueError(f"sample_periods: no block named {name!r} "
                                 f"in the diagram (blocks: {names})")
        chosen = {b.name: b.system.sample_period for b in self._blocks
                  if getattr(b.system, "sample_period", None)}
        chosen.update(sample_periods or {})
        for name, value in chosen.items():
            if not value:
                continue
            ratio = float(value) / dt
            if not value > 0 or abs(ratio - round(ratio)) > 1e-6 * ratio:
                raise ValueError(
                    f"sample_periods[{name!r}]: the period {value!r} s must "
                    f"be a positive whole multiple of dt = {dt!r} s")
            every[names.index(name)] = round(ratio)
            period[names.index(name)] = float(value)
        return every, period

    def _ranges(self):
        return [np.array([getattr(b, field) for b in self._blocks],
                         dtype=np.int64)
                for field in ("output_start", "output_stop", "state_start",
                              "state_stop")]

    # -- simulation ----------------------------------------------------------

    def simulate(self, duration, *, dt=DEFAULT_DT, x0=None, params=None,
                 inputs=None, sample_periods=None, log_every=1,
                 log_outputs=None, log_states=None,
                 state_bound=DEFAULT_STATE_BOUND, output_bounds=None,
                 t0=0.0, threads=None, max_log_bytes=4 * 2 ** 30):
        """Simulate one member or a batch with fixed-step RK4.

        Parameters
        ----------
        duration : float
            Simulated time, s; a whole number of steps `dt`.
        dt : float, optional
            Integration step, s (1e-4 by default).
        x0 : array_like, shape (nstates,) or (N, nstates), optional
            Initial states in :attr:`state_labels` order; zeros by default.
        params : dict or sequence of dict, optional
            Flat parameter dicts as python-control's ``params=`` takes
            them (``{"stc_alpha": 300}``); a sequence makes a batch, one
            member per dict. Keys override the blocks' defaults.
        inputs : array_like or dict, optional
            Constant values of the diagram's external inputs, shape
            (ninputs,) or (N, ninputs), or ``{label: value}``; 0 by default.
        sample_periods : dict, optional
            ``{block name: T_s}`` for blocks sampled with a zero-order
            hold; each T_s a whole multiple of `dt`. A block's attribute
            ``sample_period`` (which the diagram builder sets for a digital
            controller) is the default; None or 0 makes a block continuous.
        log_every : int, optional
            Log every this many steps (1: every step).
        log_outputs : list of str, optional
            Diagram outputs to log (a base name such as ``"tau"`` selects
            ``tau[0..2]``); all by default.
        log_states : list of str or False, optional
            States to log; all by default, none with False.
        state_bound : float, optional
            Stop a member when a state's magnitude exceeds this.
        output_bounds : dict, optional
            ``{output label or base name: bound}``: stop a member when the
            magnitude of that diagram output exceeds the bound.
        t0 : float, optional
            Initial time, s.
        threads : int, optional
            Members run in parallel on this many threads (the compiled loop
            releases the GIL); numba's thread count (the cores) by default.
        max_log_bytes : int, optional
            Refuse to allocate logs larger than this.

        Returns
        -------
        SimulationResult
        """
        return self._run(
            duration, dt=dt, x0=x0, params=params, inputs=inputs,
            sample_periods=sample_periods, log_every=log_every,
            log_outputs=log_outputs, log_states=log_states,
            state_bound=state_bound, output_bounds=output_bounds, t0=t0,
            threads=threads, max_log_bytes=max_log_bytes)[0]

    def _run(self, duration, *, dt, x0, params, inputs, sample_periods,
             log_every, log_outputs, log_states, state_bound, output_bounds,
             t0, threads, max_log_bytes):
        """simulate(), also returning the state derivatives at t0."""
        module = self._module
        dt = float(dt)
        if not dt > 0:
            raise ValueError(f"dt: must be > 0, got {dt!r}")
        steps = float(duration) / dt
        if duration < 0 or abs(steps - round(steps)) > 1e-6 * max(steps, 1):
            raise ValueError(f"duration: {duration!r} s must be a "
                             f"non-negative whole number of steps dt = {dt!r}")
        nsteps = int(round(steps))
        log_every = int(log_every)
        if log_every < 1:
            raise ValueError(f"log_every: must be >= 1, got {log_every!r}")
        param_list, x0, const = self._members(params, x0, inputs)
        count = x0.shape[0]
        packed = self._packed_params(param_list)
        every, period = self._sampling(sample_periods, dt)

        out_rows = self._select(self.output_labels, log_outputs, "log_outputs")
        state_rows = [] if log_states is False else self._select(
            self.state_labels, log_states, "log_states")
        n_log = nsteps // log_every + 1
        size = count * n_log * (len(out_rows) + len(state_rows)) * 8
        if size > max_log_bytes:
            raise ValueError(
                f"the logs would take {size / 2 ** 30:.1f} GiB (> "
                f"max_log_bytes); raise log_every or log fewer signals with "
                f"log_outputs= and log_states=")
        bound_rows, bound_values = [], []
        for name, bound in (output_bounds or {}).items():
            rows = self._select(self.output_labels, [name], "output_bounds")
            bound_rows += rows
            bound_values += [float(bound)] * len(rows)
        log_y = np.full((count, n_log, len(out_rows)), np.nan)
        log_x = np.full((count, n_log, len(state_rows)), np.nan)
        report = np.zeros((count, _REPORT_SIZE))
        derivative = np.full(x0.shape, np.nan)
        state_bounds = np.full(len(self.state_labels), float(state_bound))
        shared = (
            *self._wiring, every, period, *self._ranges(),
            np.int64(log_every), *_csr(self._output_map[out_rows]),
            np.array(state_rows, dtype=np.int64), state_bounds,
            *_csr(self._output_map[bound_rows]),
            np.array(bound_values, dtype=float))

        def run(m):
            module.simulate_member(
                float(t0), dt, np.int64(nsteps), x0[m],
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
                dt=dt, sample_periods={
                    b.name: float(period[i])
                    for i, b in enumerate(self._blocks) if every[i]},
                wall_time=wall, compile_time=self.compile_time))
        return result, derivative

    def _warm_up(self):
        """Compile (or load) the loop for the argument types simulate uses."""
        self.simulate(0.0, state_bound=-1.0)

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
            sample_periods={b.name: None for b in self._blocks},
            log_every=1, log_outputs=None,
            log_states=False, state_bound=np.inf, output_bounds=None,
            t0=float(t), threads=1, max_log_bytes=np.inf)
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
        paper task the joints ring at 600 to 1200 rad/s, but the fastest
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
            amplification=float(_rk4_factor(modes * dt).max(initial=0.0)),
            dt_limit=float(min((_rk4_step_limit(z) for z in modes),
                               default=np.inf)),
            unstable=eigenvalues[~decaying])


def _run_members(run, count, threads):
    """Call run(m) for every member, spread over threads as they free up.

    Members are handed out one at a time, so a member that stops early
    frees its thread for the next one.
    """
    threads = min(count, threads or numba.config.NUMBA_NUM_THREADS)
    if threads <= 1:
        for m in range(count):
            run(m)
        return
    members = iter(range(count))
    lock = threading.Lock()

    def worker():
        while True:
            with lock:
                m = next(members, None)
            if m is None:
                return
            run(m)

    with concurrent.futures.ThreadPoolExecutor(threads) as pool:
        for future in [pool.submit(worker) for _ in range(threads)]:
            future.result()


_REASONS = {
    _BAD_STATE: "state {label} is not finite ({value:g})",
    _STATE_BOUND: "state {label} = {value:.6g} exceeds the bound {bound:g}",
    _BAD_SIGNAL: "signal {label} is not finite ({value:g})",
    _OUTPUT_BOUND: "output {label} = {value:.6g} exceeds the bound {bound:g}",
    _UNSETTLED: "algebraic loop: the outputs of the blocks {label} did not "
                "settle (their outputs depend on each other instantly)",
}


class SimulationResult:
    """Logged trajectories of a batch of engine runs.

    Attributes
    ----------
    time : ndarray, shape (n_log,)
        Log instants, s.
    outputs : ndarray, shape (N, n_log, n_outputs)
        Logged diagram outputs (NaN after a member stopped).
    states : ndarray, shape (N, n_log, n_states)
        Logged states (NaN after a member stopped).
    output_labels, state_labels : list of str
        Names of the logged columns.
    status : list of str
        ``"finished"`` or ``"stopped"`` per member.
    reasons : list of str or None
        Why a member stopped, with the time, the signal and its value.
    stop_time : ndarray, shape (N,)
        Time of the stop, NaN for finished members.
    rhs_evaluations : ndarray, shape (N,)
        Evaluations of the fused right-hand side per member.
    params : list of dict
        The parameter overrides of each member.
    dt : float
    sample_periods : dict
        The sampled blocks and their periods, s.
    wall_time : float
        Seconds in the compiled loop (the whole batch).
    compile_time : float
        One-off seconds of :func:`compile_diagram`.
    """

    def __init__(self, time, outputs, states, output_labels, state_labels,
                 status, reasons, stop_time, rhs_evaluations, params, dt,
                 sample_periods, wall_time, compile_time, system_name):
        self.time = time
        self.outputs = outputs
        self.states = states
        self.output_labels = output_labels
        self.state_labels = state_labels
        self.status = status
        self.reasons = reasons
        self.stop_time = stop_time
        self.rhs_evaluations = rhs_evaluations
        self.params = params
        self.dt = dt
        self.sample_periods = sample_periods
        self.wall_time = wall_time
        self.compile_time = compile_time
        self.system_name = system_name

    @classmethod
    def _from_report(cls, compiled, report, time_grid, log_y, log_x,
                     output_labels, state_labels, bound_rows, bound_values,
                     state_bound, params, extra):
        status, reasons = [], []
        stop_time = np.full(report.shape[0], np.nan)
        for m, (code, when, where, value, _, _) in enumerate(report):
            code, where = int(code), int(where)
            if code == _RUNNING:
                status.append("finished")
                reasons.append(None)
                continue
            if code in (_BAD_STATE, _STATE_BOUND):
                label, bound = compiled.state_labels[where], state_bound
            elif code == _BAD_SIGNAL:
                label, bound = compiled._signal_labels[where], None
            elif code == _UNSETTLED:
                label = ", ".join(repr(n) for n in compiled.cycles[where])
                bound, value = None, 0.0
            else:
                label = compiled.output_labels[bound_rows[where]]
                bound = bound_values[where]
            status.append("stopped")
            stop_time[m] = when
            reasons.append(f"t = {when:.6g} s: " + _REASONS[code].format(
                label=label, value=value, bound=bound))
        return cls(time_grid, log_y, log_x, output_labels, state_labels,
                   status, reasons, stop_time,
                   report[:, 4].astype(np.int64), params,
                   extra["dt"], extra["sample_periods"], extra["wall_time"],
                   extra["compile_time"], compiled.system.name)

    def __len__(self):
        return self.outputs.shape[0]

    @property
    def finished(self):
        """Boolean array: which members ran to the end."""
        return np.array([s == "finished" for s in self.status])

    def output(self, label, member=0):
        """Logged diagram output `label` of `member`, shape (n_log,)."""
        return self.outputs[member, :, self._column(self.output_labels,
                                                    label)]

    def state(self, label, member=0):
        """Logged state `label` of `member`, shape (n_log,)."""
        return self.states[member, :, self._column(self.state_labels, label)]

    @staticmethod
    def _column(labels, label):
        try:
            return labels.index(label)
        except ValueError:
            raise KeyError(f"{label!r} was not logged; logged: "
                           f"{labels}") from None

    def response(self, member=0):
        """`member` as a :class:`control.TimeResponseData`.

        Its ``outputs`` and ``states`` are python-control's named signals,
        so ``response.outputs["q[0]"]`` works as for
        :func:`control.input_output_response`.
        """
        return ct.TimeResponseData(
            self.time, self.outputs[member].T,
            states=self.states[member].T if self.state_labels else None,
            output_labels=self.output_labels,
            state_labels=self.state_labels or None, issiso=False,
            sysname=self.system_name, params=self.params[member],
            success=self.status[member] == "finished",
            message=self.reasons[member])
