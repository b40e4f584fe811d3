"""The diagram as index arrays: its blocks, their evaluation order, checks.

What :func:`~flexforce.analysis.engine.compile_diagram` knows of a diagram
before it generates code: where each block's states and signals sit in the
diagram's vectors, which kernels to import and from which source files, and
in which order the blocks are evaluated (blocks without feedthrough first,
then the feedthrough graph in topological order, with its cycles).
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import sys
from pathlib import Path

import numpy as np


@dataclasses.dataclass(frozen=True)
class Block:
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


def kernel_reference(kernel, block, role):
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
    source = inspect.getsourcefile(function)
    if source is None or not Path(source).is_file():
        # exec(), python -c and notebook cells: no file to import from or
        # to hash, so a changed kernel could not be told from the old one.
        raise TypeError(
            f"block {block!r}: its {role} kernel {qualname} is defined in "
            f"{function.__code__.co_filename!r}, not in a source file; put "
            f"it in a .py module on sys.path")
    return module, qualname


def _code_names(code):
    names = set(code.co_names)
    for constant in code.co_consts:
        if inspect.iscode(constant):
            names |= _code_names(constant)
    return names


def source_digests(kernels):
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
                # The module's namespace, not getattr(): a module's
                # __getattr__ may warn (numpy 1.25 and 1.26 of np.math,
                # read here for a kernel that names math and np) or import.
                namespace = vars(target)
                pending += [namespace[attribute] for attribute in names
                            if hasattr(namespace.get(attribute), "py_func")]
            elif hasattr(target, "py_func"):
                pending.append(target)
    return {str(f): hashlib.sha256(f.read_bytes()).hexdigest()[:16]
            for f in sorted(files)}


def blocks_of(system):
    # Imported here: a cached flexforce run loads the engine without
    # python-control (flexforce.analysis.run_cache).
    import control as ct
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
                    f"flexforce KernelSystem (it has no {attribute}); "
                    f"simulate the diagram with engine=\"python-control\"")
        if not sub.isctime():
            raise ValueError(f"block {sub.name!r} has the discrete timebase "
                             f"dt = {sub.dt}; use sample_periods= instead")
        # Before anything reads the kernels' sources: a plain Python kernel
        # gets its own message, not an AttributeError.
        kernel_reference(sub.output_kernel, sub.name, "output")
        if sub.nstates:
            kernel_reference(sub.update_kernel, sub.name, "update")
        blocks.append(Block(
            i, sub.name, sub,
            system.state_offset[i], system.state_offset[i] + sub.nstates,
            system.input_offset[i], system.input_offset[i] + sub.ninputs,
            system.output_offset[i], system.output_offset[i] + sub.noutputs))
    return blocks


def evaluation_order(system, blocks):
    """Blocks in evaluation order, grouped where feedthrough forms cycles.

    Returns a list of groups (lists of block indices): first every block
    without feedthrough, alone, then the strongly connected components of
    the feedthrough graph in topological order. A group of several blocks
    (or of one that feeds itself) is a block-level cycle: the paper
    diagram's controller and switching block are one (tau needs sgn, sgn
    needs S, S does not need sgn), so such a group is evaluated repeatedly
    until its inputs repeat, which is how python-control's sweep settles
    it; see :func:`~flexforce.analysis.engine.codegen.generate_source`.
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


def is_loop(group, blocks, system):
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


def csr(matrix):
    """Row pointer, column index and value arrays of a dense matrix."""
    rows, cols = np.nonzero(matrix)
    indptr = np.zeros(matrix.shape[0] + 1, dtype=np.int64)
    np.add.at(indptr, rows + 1, 1)
    return (np.cumsum(indptr), cols.astype(np.int64),
            np.ascontiguousarray(matrix[rows, cols], dtype=float))


def _check_float(block, role, value):
    # An integer array truncates what the kernel stores in it.
    if value.dtype != np.float64:
        raise ValueError(
            f"block {block.name!r}: its {role} kernel returns dtype "
            f"{value.dtype}; kernels return float64 arrays")


def check_block(block):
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
    _check_float(block, "output", y)
    if sub.nstates:
        dx = np.asarray(sub.update_kernel(0.0, x, u, packed))
        if dx.shape != (sub.nstates,):
            raise ValueError(
                f"block {block.name!r}: its update kernel returns shape "
                f"{dx.shape}, the block declares {sub.nstates} states")
        _check_float(block, "update", dx)
    if not sub.feedthrough and sub.ninputs:
        probe = np.linspace(0.3, 0.7, sub.ninputs)
        moved = np.asarray(sub.output_kernel(0.0, x, probe, packed))
        if not np.array_equal(y, moved, equal_nan=True):
            raise ValueError(
                f"block {block.name!r} is declared without feedthrough but "
                f"its output changes with its input; create it with "
                f"feedthrough=True")
