"""Validated block parameters and their packing into flat vectors.

python-control hands every block of a diagram one flat ``params`` dict, so
each block prefixes its keys (``stc_beta``, ``obs_gain``, ...). The compiled
kernels, in turn, take one float vector per block. :class:`BlockParams` links
the two: a frozen dataclass whose fields are validated once, that exports
its prefixed keys, rebuilds itself from an updated flat dict, and packs
itself into the vector layout that its kernels index with constant offsets.
:func:`signals` names the elements of a vector signal, :func:`check_keys`
refuses a flat key no block has, and :func:`whole_steps` checks that a
time span fits a fixed step.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from typing import ClassVar

import numpy as np

__all__ = ["BlockParams", "as_vector", "as_trailing", "check_choice",
           "check_flag", "check_keys", "Layout", "signals", "whole_steps"]


class Layout:
    """Offsets of named fields in a packed parameter vector.

    Parameters
    ----------
    *fields : tuple of (str, int)
        Field name and number of floats, in packing order.

    Examples
    --------
    >>> layout = Layout(("beta", 3), ("mode", 1))
    >>> layout.slice("mode")
    slice(3, 4, None)
    >>> layout.size
    4
    """

    def __init__(self, *fields):
        self.fields = tuple(fields)
        self.start = {}
        offset = 0
        for name, size in self.fields:
            self.start[name] = offset
            offset += size
        self.size = offset

    def slice(self, name):
        """Return the slice of field `name` in the packed vector."""
        start = self.start[name]
        return slice(start, start + dict(self.fields)[name])


def as_vector(name, value, size, *, positive=False, nonnegative=False,
              minimum=None):
    """Convert `value` to a read-only float vector of length `size`.

    A scalar is broadcast to every entry (one gain for all joints).

    Parameters
    ----------
    name : str
        Parameter key used in the error message.
    value : float or array_like
        Scalar or sequence of `size` numbers.
    size : int
        Required length.
    positive, nonnegative : bool, optional
        Require every entry to be > 0 (or >= 0).
    minimum : float, optional
        Require every entry to be >= `minimum`.

    Raises
    ------
    ValueError
        If `value` is not numeric, has the wrong shape, is not finite, or
        breaks a bound; the message names the parameter, the value and what
        is accepted.
    """
    try:
        # A flag (true in a scenario file) would pass for 1.0.
        if np.asarray(value).dtype == bool:
            raise TypeError
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name}: must be a number or a list of {size} numbers, "
            f"got {value!r}") from None
    if array.ndim == 0:
        array = np.full(size, float(array))
    if array.shape != (size,):
        raise ValueError(
            f"{name}: must be a number or a list of {size} numbers, "
            f"got shape {array.shape}: {value!r}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    if positive and np.any(array <= 0):
        raise ValueError(f"{name}: must be > 0, got {_show(value)}")
    if nonnegative and np.any(array < 0):
        raise ValueError(f"{name}: must be >= 0, got {_show(value)}")
    if minimum is not None and np.any(array < minimum):
        raise ValueError(
            f"{name}: must be >= {minimum:g}, got {_show(value)}")
    array = array.copy()
    array.setflags(write=False)
    return array


def check_flag(name, value):
    """Return `value` as a bool if it is one (numpy's too), else raise.

    ``1`` and ``0`` are refused: a flag given as a number is more likely a
    misplaced value than a choice.
    """
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}: must be True or False, got {value!r}")
    return bool(value)


def check_choice(name, value, choices):
    """Return `value` if it is one of `choices`, else raise ValueError."""
    if value not in choices:
        accepted = ", ".join(repr(c) for c in choices)
        raise ValueError(f"{name}: must be one of {accepted}, got {value!r}")
    return value


def _show(value):
    if isinstance(value, np.ndarray):
        return np.array2string(value, separator=", ")
    return repr(value)


class BlockParams:
    """Mixin for a block's frozen parameter dataclass.

    Subclasses set ``prefix`` (the key prefix in python-control's flat
    params dict) and ``layout`` (how :meth:`pack` lays the fields out for
    the compiled kernels), validate in ``__post_init__`` and may override
    :meth:`packed_field` for fields that are not plain numbers.
    """

    prefix: ClassVar[str] = ""
    layout: ClassVar[Layout] = Layout()
    # Field names that are not their key's suffix (``lam`` -> ``lambda``).
    renamed: ClassVar[dict] = {}

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # In the subclass's own namespace, @dataclass keeps this __eq__
        # instead of writing one that compares array fields with ==, whose
        # truth value numpy refuses.
        cls.__eq__ = BlockParams._equal

    def _equal(self, other):
        """Equal type and equal fields, arrays compared element by element."""
        if type(other) is not type(self):
            return NotImplemented
        for f in dataclasses.fields(self):
            mine, theirs = getattr(self, f.name), getattr(other, f.name)
            if isinstance(mine, np.ndarray) or isinstance(theirs, np.ndarray):
                if not np.array_equal(mine, theirs):
                    return False
            elif mine != theirs:
                return False
        return True

    @classmethod
    def replaced(cls, params=None, **overrides):
        """Return `params` (by default ``cls()``) with fields changed.

        The block factories take their parameters this way.

        Parameters
        ----------
        params : instance of this class, optional
        **overrides
            Field names and their new values.

        Raises
        ------
        ValueError
            If `params` is not an instance of this class, or an override
            names no field of it (the message lists the fields).
        """
        if params is None:
            params = cls()
        elif not isinstance(params, cls):
            raise ValueError(f"params: must be a {cls.__name__}, got "
                             f"{params!r}")
        names = [f.name for f in dataclasses.fields(cls)]
        for name in overrides:
            if name not in names:
                close = difflib.get_close_matches(name, names, 3)
                hint = f"; did you mean {close}?" if close else ""
                raise ValueError(
                    f"{name}: not a field of {cls.__name__}{hint} (its "
                    f"fields are {', '.join(names)})")
        return dataclasses.replace(params, **overrides)

    def check_sampled(self, period):
        """Refuse a sample period at which the block's held steps fail.

        A sampled block's state takes forward-Euler steps of `period`; a
        block whose parameters make that step unstable overrides this.
        The engine calls it for every sampled block of a run, with the
        parameters of each member.

        Parameters
        ----------
        period : float
            Sample period, s, > 0.

        Raises
        ------
        ValueError
            Naming the parameter and the largest value accepted.
        """

    def key(self, field):
        """Return the flat params key of `field`, e.g. ``'stc_beta'``."""
        return self.prefix + self.renamed.get(field, field)

    def flat(self):
        """Return the parameters as a flat dict with prefixed keys."""
        return {self.key(f.name): getattr(self, f.name)
                for f in dataclasses.fields(self)}

    def updated(self, params):
        """Return a copy with the fields whose prefixed keys are in `params`.

        Parameters
        ----------
        params : dict
            Flat params dict, as python-control passes it; keys of other
            blocks are ignored.
        """
        changes = {f.name: params[self.key(f.name)]
                   for f in dataclasses.fields(self)
                   if self.key(f.name) in params
                   and params[self.key(f.name)] is not getattr(self, f.name)}
        return dataclasses.replace(self, **changes) if changes else self

    def packed_field(self, name):
        """Return field `name` as floats for the packed vector."""
        return np.atleast_1d(np.asarray(getattr(self, name), dtype=float))

    def pack(self):
        """Return the parameters as one float vector in ``layout`` order."""
        parts = []
        for name, size in self.layout.fields:
            part = self.packed_field(name).ravel()
            if part.size != size:
                raise RuntimeError(
                    f"{type(self).__name__}.{name} packs to {part.size} "
                    f"floats, layout says {size}")
            parts.append(part)
        return np.concatenate(parts) if parts else np.zeros(0)


def signals(name, n=3):
    """Return the names ``name[0]`` ... ``name[n-1]`` of a vector signal."""
    return [f"{name}[{i}]" for i in range(n)]


def as_trailing(name, value, size):
    """`value` as a float array whose last axis has `size` entries.

    Parameters
    ----------
    name : str
        Named in the error.
    value : array_like, shape (..., size)
    size : int

    Returns
    -------
    ndarray

    Raises
    ------
    ValueError
        If the last axis is missing or of another length.
    """
    array = np.asarray(value, dtype=float)
    if array.ndim == 0 or array.shape[-1] != size:
        raise ValueError(f"{name}: must have shape (..., {size}), got shape "
                         f"{array.shape}")
    return array


def check_keys(flat, keys):
    """Refuse a flat params key that no block of a diagram has.

    Parameters
    ----------
    flat : dict
        Flat params, e.g. ``{"stc_alpha": 300.0}``.
    keys : collection of str
        The diagram's keys (every block's ``params``).

    Raises
    ------
    ValueError
        Naming the key and the closest accepted ones.
    """
    for key in flat:
        if key not in keys:
            close = difflib.get_close_matches(key, keys, 3)
            hint = f"; did you mean {close}?" if close else \
                f"; the diagram's keys are {sorted(keys)}"
            raise ValueError(f"params: unknown key {key!r}{hint}")


def whole_steps(span, step):
    """How many steps of `step` make `span`, if a whole number of them do.

    Parameters
    ----------
    span, step : float
        A horizon or a sample period, and the integration step, s.

    Returns
    -------
    int or None
        ``round(span / step)`` when it is within a millionth of the ratio
        (of 1, for a ratio below 1); None otherwise, and for a ratio that
        is not finite.
    """
    ratio = span / step
    if not math.isfinite(ratio):
        return None
    count = round(ratio)
    return count if abs(ratio - count) <= 1e-6 * max(ratio, 1.0) else None
