"""Blocks of the hybrid force/position loop, one module each.

Every block module holds a frozen, validated parameters dataclass, compiled
numpy kernels that serve one run or a batch, and a factory that returns a
:class:`control.NonlinearIOSystem` with named signals.
"""

# Before any block module compiles: numba's cache of flexforce's functions
# then notices an edit to any of them (see kernel_cache).
from . import kernel_cache

kernel_cache.register()
