"""The NonlinearIOSystem that every flexforce block is.

A block declares its ports (named inputs and outputs), its state, its
parameters (a :class:`~flexforce.blocks.params.BlockParams` dataclass) and
two compiled kernels on a packed parameter vector::

    dx = update(t, x, u, p)      y = output(t, x, u, p)

python-control calls the kernels through ``updfcn`` and ``outfcn``; the
engine of :mod:`flexforce.analysis.engine` calls the very same kernels from
compiled code, so each equation is written once.

This is the one block module that imports python-control, and the block
modules import it inside their factories: their parameters and kernels load
without python-control, which a repeated ``flexforce run`` simulates before
importing (:mod:`flexforce.analysis.run_cache`).

Kernels are written component by component, as loops over the three
joints, rather than as numpy array expressions on slices: numba compiles an
array expression into a broadcasting loop of its own, which made the first
compilation of the paper's diagram about a sixth longer (42.6 s against
36.4 s, mean of three runs from empty caches made two at a time, old and
new side by side), and each one allocates a temporary on every call.
"""

from __future__ import annotations

import control as ct
import numpy as np

__all__ = ["KernelSystem"]


def _no_state(t, x, u, p):
    return np.zeros(0)


class KernelSystem(ct.NonlinearIOSystem):
    """A NonlinearIOSystem whose dynamics are compiled kernels.

    Parameters
    ----------
    params : BlockParams
        Default parameters; their prefixed keys become the system's
        ``params`` and can be changed per simulation through ``params=``.
    update : callable or None
        Compiled ``update(t, x, u, p) -> dx``; None for a static block.
    output : callable
        Compiled ``output(t, x, u, p) -> y``.
    inputs, outputs, states : list of str
        Signal and state names, in kernel order.
    name : str
        Block name in the diagram.
    feedthrough : bool
        True when the output depends on the input at the same instant;
        the engine orders the blocks by this.
    """

    def __init__(self, params, *, update, output, inputs, outputs,
                 states=(), name, feedthrough):
        self.block_params = params
        self.update_kernel = update if update is not None else _no_state
        self.output_kernel = output
        self.feedthrough = bool(feedthrough)
        keys = tuple(params.flat())
        cache = {"dict": None, "values": None, "packed": None}

        def packed(flat):
            # python-control hands the same dict to every evaluation until
            # the params change, so its identity is the fast check.
            if flat is cache["dict"]:
                return cache["packed"]
            cache["dict"] = flat
            values = tuple(flat.get(key) for key in keys)
            previous = cache["values"]
            if previous is None or any(
                    a is not b for a, b in zip(values, previous)):
                changes = {k: v for k, v in zip(keys, values)
                           if v is not None}
                cache["packed"] = params.updated(changes).pack()
                cache["values"] = values
            return cache["packed"]

        self.packed_params = packed
        states = list(states)

        def updfcn(t, x, u, flat):
            return self.update_kernel(float(t), _vec(x), _vec(u),
                                      packed(flat))

        def outfcn(t, x, u, flat):
            return self.output_kernel(float(t), _vec(x), _vec(u),
                                      packed(flat))

        kwargs = {"states": states} if states else {}
        super().__init__(
            updfcn if states else None, outfcn, inputs=list(inputs),
            outputs=list(outputs), name=name, params=params.flat(), **kwargs)


def _vec(a):
    return np.ascontiguousarray(a, dtype=float).reshape(-1)
