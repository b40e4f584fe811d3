"""The fuzzy sign of paper section 3.3.3 (design.md section 10) and the
switching block that feeds the super-twisting controller.

Inside a boundary layer ``|S| < phi_S`` the switching function is a
two-input Mamdani system on the normalised sliding variable and its rate::

    S_n = clip(S / phi_S, -1, 1),      S'_n = clip(S' / phi_dS, -1, 1)
    sgn = sign(S)           where |S| >= phi_S
    sgn = f(S_n, S'_n)      inside the layer

f is MIN-MAX inference (AND = min, rule activation clips its output set,
accumulation = max) with centroid defuzzification, exactly as
:mod:`skfuzzy.control` computes it. scikit-fuzzy's ``compute()`` takes
tens of milliseconds a point; :func:`fuzzy_surface_pose` repeats the same
arithmetic in a few tenths of a microsecond. It fuzzifies by linear
interpolation of the sampled input sets (what ``interp_membership``
does) and fires only the rules whose two input sets are nonzero on the
inputs' cells. scikit-fuzzy then takes the max of the clipped output sets
at the universe samples and at the points where each sampled set crosses
its clip level, and integrates that piecewise-linear aggregate by
trapezoids. The kernel integrates the same aggregate without walking the
samples: a sampled triangle's interpolant is a polyline of a few vertices
(found once, in :meth:`FuzzyRules.as_array`), clipped it stays one with
the crossings added, and between two vertices of any of them the
aggregate is one set's line, one trapezoid, except in the one cell of
samples around each point where the max passes from one set to another,
where scikit-fuzzy's chord between the samples is integrated instead.

S' is not measured. The switching block estimates it with a first-order
filtered derivative of S per joint::

    xi' = w_c (S - xi),    dS = w_c (S - xi),    i.e. dS = w_c s / (s + w_c) S

At w_c = 1000 rad/s this is S' delayed by about 1 / w_c = 1 ms at low
frequency: the phase lag is atan(w / w_c), 5.7 degrees at 16 Hz and 32
degrees at the joints' 100 Hz ringing, and a ramp's slope is reached with
a 1 ms time constant. The filter needs nothing but S, so the switching
block does not depend on the observer or the motor model; it adds one
fast pole per joint at -w_c.

Sampled every T_s (a digital controller, see
:func:`~flexforce.diagrams.hybrid.realism_blocks`), the compiled engine
holds the outputs and steps the state by forward Euler::

    dS_k = w_c (S_k - xi_k),    xi_{k+1} = xi_k + w_c T_s (S_k - xi_k)

that is ``dS = w_c (z - 1) / (z - 1 + w_c T_s) S``, python-control's
``sample_system(..., method="euler")`` of the filter. Its pole 1 - w_c T_s
is stable for w_c T_s < 2, alternates in sign above 1, and at w_c T_s = 1
the estimate is the backward difference ``(S_k - S_{k-1}) / T_s``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np
from numba import njit

from .params import BlockParams, Layout, as_vector, check_choice, signals

__all__ = ["FuzzyRules", "DEFAULT", "INPUT_LABELS", "OUTPUT_LABELS",
           "fuzzy_surface", "fuzzy_sign", "fuzzy_surface_pose",
           "fuzzy_sign_pose", "skfuzzy_system", "SwitchingParams",
           "SWITCHING_MODES", "switching", "switching_update",
           "switching_output", "switching_initial_state"]

INPUT_LABELS = ("BN", "MN", "SN", "ZE", "SP", "MP", "BP")
"""Labels of the default input sets, big negative to big positive."""

OUTPUT_LABELS = ("MN", "SN", "ZE", "SP", "MP")
"""Labels of the default output sets, levels -2 to 2."""


def _default_input_sets():
    # Triangles centred at k/3 with half-width 1/3; BN and BP are shoulders
    # (peak at the universe's edge), as design.md section 10 specifies.
    sets = {}
    for k, label in zip(range(-3, 4), INPUT_LABELS):
        centre = k / 3.0
        sets[label] = (max(centre - 1.0 / 3.0, -1.0), centre,
                       min(centre + 1.0 / 3.0, 1.0))
    return sets


def _default_output_sets():
    # Full triangles (MN and MP included): a clipped symmetric triangle
    # defuzzifies to its centre, so a saturated output is exactly +/-1.
    return {label: (0.5 * k - 0.5, 0.5 * k, 0.5 * k + 0.5)
            for k, label in zip(range(-2, 3), OUTPUT_LABELS)}


def _default_table():
    # level = clip(i + clip(j, -1, 1), -2, 2), i the S set and j the S' set.
    return tuple(
        tuple(OUTPUT_LABELS[2 + min(max(i + min(max(j, -1), 1), -2), 2)]
              for j in range(-3, 4))
        for i in range(-3, 4))


# Header of the packed rules vector: set counts, universe sizes and the
# offsets of the blocks that follow, so that one flat vector carries any
# user-defined system into the compiled kernels.
_N_S, _N_DS, _N_OUT = 0, 1, 2
_COUNT_S, _COUNT_DS, _COUNT_OUT = 3, 4, 5
_TABLE, _GRID_S, _MF_S, _GRID_DS, _MF_DS, _GRID_OUT, _VERTICES, \
    _NONZERO_S, _NONZERO_DS = range(6, 15)
# (count - 1) / (high - low) of each universe, to find a value's cell.
_SCALE_S, _SCALE_DS, _SCALE_OUT = 15, 16, 17
# Room per clipped output set in the kernel's scratch: its polyline of at
# most twice the most vertices of any output set less one (a crossing per
# segment), the zero before it and the +inf after it.
_CLIPPED = 18
# Row lengths of the nonzero blocks: per cell of an input universe, the
# count and the indices of the sets nonzero at either of its samples.
_WIDTH_S, _WIDTH_DS = 19, 20
_HEADER = 21
_EPS = float(np.finfo(np.float64).eps)   # scikit-fuzzy's guard
# A sampled triangle's interpolant bends at most at 6 samples: either side
# of each end of its support and of its peak (_polyline_vertices). Per
# output set the vertex block holds their count, their abscissae, their
# memberships, and per segment between them its slope and inverse slope.
_MAX_VERTICES = 6
_AT, _HEIGHT = 1, 1 + _MAX_VERTICES
_SLOPES = 1 + 2 * _MAX_VERTICES
_RUNS = _SLOPES + _MAX_VERTICES - 1
_VERTEX_STRIDE = _RUNS + _MAX_VERTICES - 1
# How far a sample may lie from the chord between the vertices kept around
# it: a few rounding errors of trimf and linspace, far below the 1e-14 at
# which the centroid would notice.
_CHORD_TOLERANCE = 2e-15


@dataclasses.dataclass(frozen=True, eq=False)
class FuzzyRules:
    """Sets, universes and rule table of the fuzzy sign.

    The defaults are design.md section 10. Every set is a triangle
    ``(a, b, c)`` (``a <= b <= c``, a shoulder when ``a == b`` or
    ``b == c``) sampled with :func:`skfuzzy.trimf` on its universe; a
    universe ``(low, high, count)`` is ``numpy.linspace(low, high, count)``,
    as a scikit-fuzzy variable would be built.

    Parameters
    ----------
    surface_sets : dict of str to (float, float, float)
        Input sets of S_n, in table-row order (default: :data:`INPUT_LABELS`,
        triangles centred at k/3 of half-width 1/3, shoulders at +/-1).
    derivative_sets : dict of str to (float, float, float)
        Input sets of S'_n, in table-column order (default as for S_n).
    output_sets : dict of str to (float, float, float)
        Output sets (default: :data:`OUTPUT_LABELS`, triangles centred at
        -1, -0.5, 0, 0.5, 1 of half-width 0.5).
    table : sequence of sequences of str
        ``table[i][j]`` is the output label of the rule "S_n is set i and
        S'_n is set j"; one row per surface set, one column per derivative
        set.
    surface_universe, derivative_universe : (float, float, int)
        Sampling of the input universes, default ``(-1, 1, 301)``: its step
        1/150 puts every default breakpoint k/3 on a sample, so the
        interpolated sets are exact triangles. :func:`fuzzy_sign` and the
        switching block feed the surface S_n inside (-1, 1) and S'_n
        clipped to [-1, 1] (design.md section 10), whatever the universes:
        the parts of a universe beyond +/-1 are reached only through
        :func:`fuzzy_surface`.
    output_universe : (float, float, int)
        Sampling of the output universe, default ``(-1.5, 1.5, 121)``. Its
        step 0.025 holds every breakpoint of the default sets and the
        points c +/- 0.25 where neighbouring sets cross. scikit-fuzzy adds
        the points where each set crosses its own clip level but not those
        where one set's edge meets another's clip level, and interpolates
        linearly across them; with this step that moves the output by at
        most about 4e-4 from the continuous min-max centroid (5e-5 with 301
        samples, at the same kernel cost: it walks the sets' few vertices,
        not the samples).

    Raises
    ------
    ValueError
        If a set is not a triangle, misses every sample of its universe, a
        universe is malformed, the table has the wrong shape or names an
        unknown output label.

    Notes
    -----
    Two instances are equal when they pack to the same vector: the same
    sets in the same order, the same universes and the same table.

    Examples
    --------
    >>> rules = FuzzyRules()
    >>> rules.table[3]
    ('SN', 'SN', 'SN', 'ZE', 'SP', 'SP', 'SP')
    >>> rules.as_array().dtype
    dtype('float64')
    """

    surface_sets: object = dataclasses.field(
        default_factory=_default_input_sets)
    derivative_sets: object = dataclasses.field(
        default_factory=_default_input_sets)
    output_sets: object = dataclasses.field(
        default_factory=_default_output_sets)
    table: object = dataclasses.field(default_factory=_default_table)
    surface_universe: tuple = (-1.0, 1.0, 301)
    derivative_universe: tuple = (-1.0, 1.0, 301)
    output_universe: tuple = (-1.5, 1.5, 121)

    def __post_init__(self):
        for name in ("surface_universe", "derivative_universe",
                     "output_universe"):
            object.__setattr__(self, name,
                               _check_universe(name, getattr(self, name)))
        for name, universe in (("surface_sets", self.surface_universe),
                               ("derivative_sets", self.derivative_universe),
                               ("output_sets", self.output_universe)):
            object.__setattr__(self, name, _check_sets(
                name, getattr(self, name), universe))
        object.__setattr__(self, "table", self._check_table())
        packed = self._pack()
        packed.setflags(write=False)
        object.__setattr__(self, "_packed", packed)

    def __eq__(self, other):
        if not isinstance(other, FuzzyRules):
            return NotImplemented
        return np.array_equal(self._packed, other._packed)

    def __hash__(self):
        return hash(self._packed.tobytes())

    def universe(self, name):
        """Return the samples of universe `name` (``'surface'``,
        ``'derivative'`` or ``'output'``)."""
        low, high, count = getattr(self, f"{name}_universe")
        return np.linspace(low, high, count)

    def memberships(self, name):
        """Return the sets of `name` sampled on their universe.

        Returns
        -------
        dict of str to ndarray
            :func:`skfuzzy.trimf` of each set on :meth:`universe`.
        """
        import skfuzzy
        universe = self.universe(name)
        return {label: skfuzzy.trimf(universe, abc)
                for label, abc in getattr(self, f"{name}_sets").items()}

    def as_array(self):
        """Return the system as one read-only float vector for the kernels.

        The vector holds a header (set counts, universe sizes and scales,
        offsets), the table as output-set indices, the universe samples,
        every input set sampled on its universe, each output set's sampled
        interpolant as a polyline (the few samples where it bends, with the
        slopes of its segments) and, per cell of each input universe, the
        sets nonzero on it.
        """
        return self._packed

    def _check_table(self):
        surface = tuple(self.surface_sets)
        derivative = tuple(self.derivative_sets)
        try:
            rows = [list(row) for row in self.table
                    if not isinstance(row, str)]
            shape_ok = (len(rows) == len(self.table) == len(surface)
                        and all(len(row) == len(derivative) for row in rows))
        except TypeError:
            shape_ok = False
        if not shape_ok:
            shape = np.shape(np.asarray(self.table, dtype=object))
            raise ValueError(
                f"FuzzyRules.table: must have {len(surface)} rows (one per "
                f"surface set {', '.join(surface)}) of {len(derivative)} "
                f"output labels (one per derivative set), got shape "
                f"{shape}: {self.table!r}")
        accepted = tuple(self.output_sets)
        for i, row in enumerate(rows):
            for j, label in enumerate(row):
                if label not in accepted:
                    raise ValueError(
                        f"FuzzyRules.table[{i}][{j}] ({surface[i]}, "
                        f"{derivative[j]}): unknown output label {label!r}, "
                        f"must be one of "
                        f"{', '.join(repr(a) for a in accepted)}")
        return tuple(tuple(str(label) for label in row) for row in rows)

    def _pack(self):
        surface = np.array(list(self.memberships("surface").values()))
        derivative = np.array(list(self.memberships("derivative").values()))
        output = np.array(list(self.memberships("output").values()))
        levels = {label: k for k, label in enumerate(self.output_sets)}
        table = np.array([[levels[label] for label in row]
                          for row in self.table], dtype=float)
        grid = self.universe("output")
        vertices = np.zeros((len(output), _VERTEX_STRIDE))
        most = 0
        for t, (mf, (_, peak, _)) in enumerate(zip(
                output, self.output_sets.values())):
            kept = _polyline_vertices(grid, mf, peak)
            rise, run = np.diff(mf[kept]), np.diff(grid[kept])
            vertices[t, 0] = len(kept)
            most = max(most, len(kept))
            vertices[t, _AT:_AT + len(kept)] = grid[kept]
            vertices[t, _HEIGHT:_HEIGHT + len(kept)] = mf[kept]
            vertices[t, _SLOPES:_SLOPES + len(kept) - 1] = rise / run
            # Inverse slopes are used only where a segment crosses a
            # level, never on a flat one.
            with np.errstate(divide="ignore"):
                vertices[t, _RUNS:_RUNS + len(kept) - 1] = run / rise
        nonzero = [_nonzero_sets(mfs) for mfs in (surface, derivative)]
        blocks = [table, self.universe("surface"), surface,
                  self.universe("derivative"), derivative,
                  grid, vertices] + nonzero
        header = np.zeros(_HEADER)
        header[[_N_S, _N_DS, _N_OUT]] = (len(surface), len(derivative),
                                         len(output))
        header[[_COUNT_S, _COUNT_DS, _COUNT_OUT]] = (
            self.surface_universe[2], self.derivative_universe[2],
            self.output_universe[2])
        header[[_SCALE_S, _SCALE_DS, _SCALE_OUT]] = [
            (count - 1) / (high - low) for low, high, count in (
                self.surface_universe, self.derivative_universe,
                self.output_universe)]
        header[_CLIPPED] = 2 * most + 1
        header[[_WIDTH_S, _WIDTH_DS]] = [block.shape[1] for block in nonzero]
        offset = _HEADER
        for slot, block in zip(range(_TABLE, _NONZERO_DS + 1), blocks):
            header[slot] = offset
            offset += block.size
        return np.concatenate([header] + [b.ravel() for b in blocks])


def _check_universe(name, value):
    try:
        low, high, count = value
        low, high = float(low), float(high)
        valid = (math.isfinite(low) and math.isfinite(high) and low < high
                 and int(count) == count and count >= 2)
    except (TypeError, ValueError):
        valid = False
    if not valid:
        raise ValueError(
            f"FuzzyRules.{name}: must be (low, high, count) with finite "
            f"low < high and an integer count >= 2, got {value!r}")
    return (low, high, int(count))


def _check_sets(name, value, universe):
    import skfuzzy
    if not hasattr(value, "items") or len(value) == 0:
        raise ValueError(
            f"FuzzyRules.{name}: must be a non-empty dict of label to "
            f"triangle (a, b, c), got {value!r}")
    samples = np.linspace(*universe)
    sets = {}
    for label, abc in value.items():
        key = f"FuzzyRules.{name}[{label!r}]"
        if not isinstance(label, str) or not label:
            raise ValueError(f"FuzzyRules.{name}: labels must be non-empty "
                             f"strings, got {label!r}")
        try:
            a, b, c = (float(v) for v in abc)
            valid = (all(math.isfinite(v) for v in (a, b, c))
                     and a <= b <= c and a < c)
        except (TypeError, ValueError):
            valid = False
        if not valid:
            raise ValueError(
                f"{key}: must be a triangle (a, b, c) of finite numbers with "
                f"a <= b <= c and a < c, got {abc!r}")
        if not np.any(skfuzzy.trimf(samples, (a, b, c)) > 0):
            raise ValueError(
                f"{key}: the triangle {(a, b, c)} is zero at every sample of "
                f"the universe {universe}; move it into the universe or "
                f"sample the universe finer")
        sets[label] = (a, b, c)
    return _ReadOnlyDict(sets)


def _nonzero_sets(mfs):
    """Per cell of a universe, the sets nonzero at either of its samples.

    Parameters
    ----------
    mfs : ndarray, shape (sets, samples)

    Returns
    -------
    ndarray, shape (samples - 1, 1 + most)
        Row k: how many sets are nonzero at sample k or k + 1, then their
        indices (padded with -1).
    """
    nonzero = (mfs[:, :-1] != 0) | (mfs[:, 1:] != 0)
    counts = nonzero.sum(axis=0)
    rows = np.full((nonzero.shape[1], 1 + counts.max()), -1.0)
    rows[:, 0] = counts
    for k, column in enumerate(nonzero.T):
        rows[k, 1:1 + counts[k]] = np.flatnonzero(column)
    return rows


def _polyline_vertices(grid, mf, peak):
    """Samples at which the interpolant of a sampled output set bends.

    :func:`skfuzzy.trimf` is 0 outside the support, ``(x - a) / (b - a)``
    on the rising side, 1 at b and ``(c - x) / (c - b)`` on the falling
    side, so its interpolant can bend only at the last zero before the
    support and the first sample in it, at the samples either side of the
    peak b, and at the last sample of the support and the first zero after
    it. A candidate is dropped where the chord between its neighbours
    passes within ``_CHORD_TOLERANCE`` of every sample in between (as it
    does where a breakpoint lies on a sample).

    Parameters
    ----------
    grid, mf : ndarray
        Universe samples and the set sampled on them.
    peak : float
        The set's peak b.

    Returns
    -------
    list of int
        Ascending sample indices, from the zero sample before the support
        to the zero sample after it (or the universe's ends); the samples
        between two of them lie on their chord.
    """
    nonzero = np.flatnonzero(mf)
    first, last = max(nonzero[0] - 1, 0), min(nonzero[-1] + 1, grid.size - 1)
    candidates = {first, nonzero[0], nonzero[-1], last,
                  np.flatnonzero(grid <= peak)[-1] if grid[0] <= peak
                  else first,
                  np.flatnonzero(grid >= peak)[0] if grid[-1] >= peak
                  else last}
    candidates = sorted(int(k) for k in candidates if first <= k <= last)
    kept = [candidates[0]]
    for k, end in zip(candidates[1:-1], candidates[2:]):
        start = kept[-1]
        span = slice(start, end + 1)
        chord = mf[start] + (mf[end] - mf[start]) * (
            (grid[span] - grid[start]) / (grid[end] - grid[start]))
        if np.max(np.abs(chord - mf[span])) > _CHORD_TOLERANCE:
            kept.append(k)
    kept.append(candidates[-1])
    return kept


class _ReadOnlyDict(dict):
    """A dict that refuses changes: FuzzyRules packs its sets once.

    A dict rather than a mapping proxy so that code that walks plain
    containers (TOML writers, pickling) sees an ordinary table.
    """

    def _refuse(self, *args, **kwargs):
        raise TypeError("FuzzyRules sets are read-only; build a new "
                        "FuzzyRules with dataclasses.replace")

    __setitem__ = __delitem__ = __ior__ = _refuse
    clear = pop = popitem = setdefault = update = _refuse

    def __reduce__(self):
        return (_ReadOnlyDict, (dict(self),))


DEFAULT = FuzzyRules()
"""The fuzzy system of design.md section 10."""


@njit(cache=True)
def _cell(grid, count, scale, value):
    """Index k with grid[k] <= value < grid[k+1] (value inside the grid;
    `scale` is (count - 1) / (grid[-1] - grid[0]))."""
    k = min(max(int((value - grid[0]) * scale), 0), count - 2)
    # The estimate can land one cell off near a sample; np.interp's
    # bracket is the reference.
    if value < grid[k] and k > 0:
        k -= 1
    elif value >= grid[k + 1] and k < count - 2:
        k += 1
    return k


@njit(cache=True, inline="always")
def _sweep_to(at, qx, qy, qs, clipped, passed, n_active, lines):
    """Move the sweep of the clipped polylines to the next vertex `at`.

    ``passed[a]`` counts polyline a's entries at or before the sweep (its
    zero from the universe's start included). ``lines[a]`` becomes
    polyline a's value at `at` and ``lines[n_active + a]`` its slope
    after `at`.
    Returns the largest value and the next vertex after `at` (+inf after
    the last).
    """
    largest, following = 0.0, np.inf
    for a in range(n_active):
        q = a * clipped
        p = int(passed[a])
        while qx[q + p] <= at:
            p += 1
        passed[a] = p
        following = min(following, qx[q + p])
        value = qy[q + p - 1] + qs[q + p - 1] * (at - qx[q + p - 1])
        lines[a] = value
        lines[n_active + a] = qs[q + p - 1]
        largest = max(largest, value)
    return largest, following


@njit(cache=True, inline="always", error_model="numpy")
def _switching_interval(x0, y0, x1, y1, lines, n_active, x, count, scale):
    """Twice the area and six times the first moment of the aggregate on
    [x0, x1], where the max passes from one set's line to another's.

    Every set is linear on [x0, x1]: ``lines[a]`` at x0 with slope
    ``lines[n_active + a]``. The max of the lines bends where it switches
    lines; scikit-fuzzy has nodes there only at the universe samples, so
    across the sample cell around each switch (cut to [x0, x1]) it
    integrates the chord between the max at the cell's ends. Elsewhere the
    max is one line.
    """
    line = 0
    for a in range(1, n_active):
        if lines[a] > lines[line] or (
                lines[a] == lines[line]
                and lines[n_active + a] > lines[n_active + line]):
            line = a
    xa, ya = x0, y0
    area, moment = 0.0, 0.0
    at = x0
    while True:
        # The next switch: the steeper line that overtakes this one first.
        slope = lines[n_active + line]
        switch, after = x1, line
        for b in range(n_active):
            gain = lines[n_active + b] - slope
            if gain > 0.0:
                meet = x0 + (lines[line] - lines[b]) / gain
                if meet < switch:
                    switch, after = meet, b
        if after == line:
            break
        line = after
        at = max(at, switch)
        if at < xa:
            continue            # in the cell already integrated as a chord
        # A switch within rounding of a sample may land in the cell on
        # either side of it: the chords there differ by rounding only.
        k = min(max(int((at - x[0]) * scale), 0), count - 2)
        u, v = max(x0, x[k]), min(x1, x[k + 1])
        yu, yv = 0.0, 0.0
        for a in range(n_active):
            yu = max(yu, lines[a] + lines[n_active + a] * (u - x0))
            yv = max(yv, lines[a] + lines[n_active + a] * (v - x0))
        area += (u - xa) * (ya + yu) + (v - u) * (yu + yv)
        moment += ((u - xa) * (xa * (2.0 * ya + yu) + u * (ya + 2.0 * yu))
                   + (v - u) * (u * (2.0 * yu + yv) + v * (yu + 2.0 * yv)))
        xa, ya = v, yv
    area += (x1 - xa) * (ya + y1)
    moment += (x1 - xa) * (xa * (2.0 * ya + y1) + x1 * (ya + 2.0 * y1))
    return area, moment


# error_model="numpy": no division in the kernel can have a zero divisor
# (cell widths, gains > 0, the guarded area), so numba's checks only cost.
@njit(cache=True, error_model="numpy")
def fuzzy_surface_pose(s_n, ds_n, rules):
    """MIN-MAX Mamdani inference with centroid defuzzification at a point.

    Fuzzification interpolates the sampled input sets linearly (as
    ``interp_membership`` does) and fires only the rules whose two input
    sets are nonzero on the inputs' sample cells. Defuzzification
    integrates, by trapezoids, scikit-fuzzy's aggregate: the max of the
    clipped output sets at the universe samples and at the points where
    each sampled set crosses its clip level, interpolated linearly between
    them. Each clipped set is a polyline of a few vertices (the samples
    where the sampled set bends, and the crossings); a sweep over all their
    vertices integrates each stretch on which one set is the max as one
    trapezoid, and only where the max switches sets does it integrate the
    chord across the cell of samples around the switch. The cost grows with
    the number of vertices, not of samples.

    Parameters
    ----------
    s_n, ds_n : float
        Normalised S and S'; clipped to their universes as scikit-fuzzy
        clips its inputs.
    rules : ndarray
        :meth:`FuzzyRules.as_array`.

    Returns
    -------
    float
        The crisp output, equal to :mod:`skfuzzy.control`'s centroid (to
        rounding); NaN if an input is NaN, 0 if no rule fires (where
        scikit-fuzzy gives no output). Where every clip level l is tiny,
        scikit-fuzzy's rounding of the crossings moves its centroid by up
        to ~eps * span / l (1e-5 at l = 2e-13); the kernel puts each
        crossing exactly at its level.
    """
    if s_n != s_n or ds_n != ds_n:
        return np.nan
    n_ds, n_out = int(rules[_N_DS]), int(rules[_N_OUT])
    count_s, count_ds = int(rules[_COUNT_S]), int(rules[_COUNT_DS])
    count = int(rules[_COUNT_OUT])
    table = int(rules[_TABLE])
    grid_s, mf_s = int(rules[_GRID_S]), int(rules[_MF_S])
    grid_ds, mf_ds = int(rules[_GRID_DS]), int(rules[_MF_DS])
    grid, vertices = int(rules[_GRID_OUT]), int(rules[_VERTICES])

    # Fuzzification: linear interpolation of the sampled input sets, with
    # one weight per input for all its sets.
    xs = rules[grid_s:grid_s + count_s]
    s_n = min(max(s_n, xs[0]), xs[count_s - 1])
    ks = _cell(xs, count_s, rules[_SCALE_S], s_n)
    weight_s = (s_n - xs[ks]) / (xs[ks + 1] - xs[ks])
    xd = rules[grid_ds:grid_ds + count_ds]
    ds_n = min(max(ds_n, xd[0]), xd[count_ds - 1])
    kd = _cell(xd, count_ds, rules[_SCALE_DS], ds_n)
    weight_ds = (ds_n - xd[kd]) / (xd[kd + 1] - xd[kd])
    clipped = int(rules[_CLIPPED])
    stride = n_out * clipped
    needed = n_ds + 6 * n_out + 3 * stride
    scratch = np.empty(needed)
    # Only the sets nonzero on the inputs' cells can fire, and only rules
    # with both memberships nonzero can raise a clip level above zero.
    mu_ds = scratch[:n_ds]
    nonzero_ds = int(rules[_NONZERO_DS]) + kd * int(rules[_WIDTH_DS])
    for n in range(int(rules[nonzero_ds])):
        j = int(rules[nonzero_ds + 1 + n])
        row = mf_ds + j * count_ds + kd
        mu_ds[j] = rules[row] + (rules[row + 1] - rules[row]) * weight_ds

    # Inference: AND = min, accumulation = max.
    cut = scratch[n_ds:n_ds + n_out]
    for t in range(n_out):
        cut[t] = 0.0
    nonzero_s = int(rules[_NONZERO_S]) + ks * int(rules[_WIDTH_S])
    for n in range(int(rules[nonzero_s])):
        i = int(rules[nonzero_s + 1 + n])
        row = mf_s + i * count_s + ks
        mu = rules[row] + (rules[row + 1] - rules[row]) * weight_s
        for m in range(int(rules[nonzero_ds])):
            j = int(rules[nonzero_ds + 1 + m])
            out_set = int(rules[table + i * n_ds + j])
            cut[out_set] = max(cut[out_set], min(mu, mu_ds[j]))

    # Each active set clipped at its level, as a polyline: its vertices
    # (but those inside a stretch clipped flat) and the points where a
    # segment crosses the level (scikit-fuzzy adds them to the universe),
    # each with the slope of the piece that follows it; before them a
    # zero from the universe's start, after them +inf.
    x = rules[grid:grid + count]
    start = n_ds + n_out
    qx = scratch[start:start + stride]
    qy = scratch[start + stride:start + 2 * stride]
    qs = scratch[start + 2 * stride:start + 3 * stride]
    start += 3 * stride
    left = scratch[start:start + 2 * n_out]
    right = scratch[start + 2 * n_out:start + 4 * n_out]
    passed = scratch[start + 4 * n_out:]
    n_active = 0
    x0 = np.inf
    for t in range(n_out):
        level = cut[t]
        if level <= 0.0:
            continue
        at, height = vertices + t * _VERTEX_STRIDE + _AT, \
            vertices + t * _VERTEX_STRIDE + _HEIGHT
        slopes, runs = vertices + t * _VERTEX_STRIDE + _SLOPES, \
            vertices + t * _VERTEX_STRIDE + _RUNS
        n_vertices = int(rules[vertices + t * _VERTEX_STRIDE])
        q = n_active * clipped
        qx[q], qy[q], qs[q] = x[0], 0.0, 0.0
        xk, m = rules[at], rules[height]
        qx[q + 1], qy[q + 1] = xk, min(level, m)
        x0 = min(x0, xk)
        n = 2
        for i in range(1, n_vertices):
            xk0, m0 = xk, m
            xk, m = rules[at + i], rules[height + i]
            slope = rules[slopes + i - 1]
            if (m >= level) != (m0 >= level):
                # The samples between two vertices lie on their chord.
                # Where rounding puts the crossing on a vertex, the level
                # is that vertex's value to within rounding too.
                xc = xk0 + (level - m0) * rules[runs + i - 1]
                qs[q + n - 1] = slope if m0 < level else 0.0
                qx[q + n] = min(max(xc, xk0), xk)
                qy[q + n] = level
                n += 1
            if m >= level and qy[q + n - 1] == level and i + 1 < n_vertices:
                continue    # inside a stretch clipped flat
            qs[q + n - 1] = 0.0 if m >= level else slope
            qx[q + n], qy[q + n] = xk, min(level, m)
            n += 1
        # After its last vertex a polyline stays zero (that vertex is a
        # zero but at the universe's end, where the sweep stops).
        qs[q + n - 1] = 0.0
        qx[q + n] = np.inf
        passed[n_active] = 1.0
        n_active += 1
    if n_active == 0:
        return 0.0

    # Sweep the vertices of all polylines in order. Between two of them
    # every clipped set is linear, so the aggregate is one set's line
    # wherever one set is the max at both ends; elsewhere
    # _switching_interval integrates it.
    scale = rules[_SCALE_OUT]
    moment, area = 0.0, 0.0
    y0, x1 = _sweep_to(x0, qx, qy, qs, clipped, passed, n_active, left)
    while x1 < np.inf:
        y1, following = _sweep_to(x1, qx, qy, qs, clipped, passed,
                                  n_active, right)
        if x1 > x0:
            one_line = False
            for a in range(n_active):
                if left[a] == y0 and right[a] == y1:
                    one_line = True
                    break
            if one_line:
                area += (x1 - x0) * (y0 + y1)
                moment += (x1 - x0) * (x0 * (2.0 * y0 + y1)
                                       + x1 * (y0 + 2.0 * y1))
            else:
                twice_area, six_moment = _switching_interval(
                    x0, y0, x1, y1, left, n_active, x, count, scale)
                area += twice_area
                moment += six_moment
        x0, y0, x1 = x1, y1, following
        left, right = right, left
    # Trapezoid area = width (ya + yb) / 2, first moment = width (...) / 6.
    return (moment / 6.0) / max(0.5 * area, _EPS)


@njit(cache=True)
def fuzzy_sign_pose(S, dS, phi_s, phi_ds, rules):
    """The fuzzy sign of one sliding variable.

    Parameters
    ----------
    S, dS : float
        Sliding variable and its rate.
    phi_s, phi_ds : float
        Boundary-layer width and rate scale, > 0.
    rules : ndarray
        :meth:`FuzzyRules.as_array`.

    Returns
    -------
    float
        ``sign(S)`` where ``|S| >= phi_s``, else
        ``fuzzy_surface_pose(S / phi_s, clip(dS / phi_ds, -1, 1))``.
    """
    if S >= phi_s:
        return 1.0
    if S <= -phi_s:
        return -1.0
    return fuzzy_surface_pose(S / phi_s, min(max(dS / phi_ds, -1.0), 1.0),
                              rules)


@njit(cache=True)
def _surface_batch(s_n, ds_n, rules):
    out = np.empty(s_n.size)
    for i in range(s_n.size):
        out[i] = fuzzy_surface_pose(s_n[i], ds_n[i], rules)
    return out


@njit(cache=True)
def _sign_batch(S, dS, phi_s, phi_ds, rules):
    out = np.empty(S.size)
    for i in range(S.size):
        out[i] = fuzzy_sign_pose(S[i], dS[i], phi_s[i], phi_ds[i], rules)
    return out


def _check_rules(rules):
    if not isinstance(rules, FuzzyRules):
        raise ValueError(f"rules: must be a FuzzyRules, got {rules!r}")
    return rules.as_array()


def _flat(arrays, names):
    arrays = [np.asarray(a, dtype=float) for a in arrays]
    try:
        arrays = np.broadcast_arrays(*arrays)
    except ValueError:
        shapes = ", ".join(f"{name} {a.shape}"
                           for name, a in zip(names, arrays))
        raise ValueError(f"{', '.join(names)}: must broadcast together, "
                         f"got shapes {shapes}") from None
    # Copies, writable whatever the caller gave: numba compiles a batch
    # loop once per read-only flag of its arguments, and numpy 1.26 warns
    # (FutureWarning) when numba reads the flag of a broadcast view.
    return arrays[0].shape, [np.array(a, order="C").ravel()
                             for a in arrays]


def fuzzy_surface(s_n, ds_n, rules=DEFAULT):
    """Evaluate the fuzzy surface on normalised inputs.

    Parameters
    ----------
    s_n, ds_n : array_like
        Normalised S and S' (broadcast together); clipped to the input
        universes.
    rules : FuzzyRules, optional
        Sets and table; design.md section 10 by default.

    Returns
    -------
    ndarray or float
        MIN-MAX inference with centroid defuzzification, the broadcast
        shape of the inputs.

    Raises
    ------
    ValueError
        If `s_n` and `ds_n` do not broadcast together.

    Examples
    --------
    >>> abs(float(fuzzy_surface(0.0, 0.0))) < 1e-15
    True
    >>> round(float(fuzzy_surface(1.0, -1.0)), 12)
    1.0
    >>> fuzzy_surface([0.0, 1 / 3], 1 / 3).round(12)
    array([0.5, 1. ])
    """
    packed = _check_rules(rules)
    shape, (s, ds) = _flat((s_n, ds_n), ("s_n", "ds_n"))
    return _surface_batch(s, ds, packed).reshape(shape)[()]


def fuzzy_sign(S, dS, phi_s, phi_ds, rules=DEFAULT):
    """Fuzzy sign: sign(S) outside the boundary layer, the surface inside.

    Parameters
    ----------
    S, dS : array_like
        Sliding variable and its rate.
    phi_s : float or array_like
        Boundary-layer width phi_S (finite, > 0): S_n = S / phi_s.
    phi_ds : float or array_like
        Rate scale phi_dS (finite, > 0): S'_n = clip(dS / phi_ds, -1, 1).
    rules : FuzzyRules, optional

    Returns
    -------
    ndarray or float
        The broadcast shape of the inputs; exactly +/-1 where
        ``|S| >= phi_s``.

    Raises
    ------
    ValueError
        If `phi_s` or `phi_ds` is not a finite number > 0 everywhere, or
        the arguments do not broadcast together.
    """
    packed = _check_rules(rules)
    for name, value in (("phi_s", phi_s), ("phi_ds", phi_ds)):
        # What SwitchingParams accepts: an infinite phi_s would make S_n
        # zero for every S.
        try:
            widths = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            widths = np.array(np.nan)
        if not np.all(np.isfinite(widths) & (widths > 0)):
            raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
    shape, flat = _flat((S, dS, phi_s, phi_ds), ("S", "dS", "phi_s", "phi_ds"))
    return _sign_batch(*flat, packed).reshape(shape)[()]


def skfuzzy_system(rules=DEFAULT):
    """Build the same fuzzy system with :mod:`skfuzzy.control`.

    The reference for tests and benchmarks: never call it in a simulation
    (one ``compute()`` costs tens of milliseconds).

    Parameters
    ----------
    rules : FuzzyRules, optional

    Returns
    -------
    skfuzzy.control.ControlSystemSimulation
        Inputs ``'S_n'`` and ``'dS_n'``, output ``'sgn'``; AND = fmin,
        accumulation = max, centroid defuzzification, scikit-fuzzy's
        default settings otherwise (inputs clipped to the universes).

    Examples
    --------
    >>> sim = skfuzzy_system()
    >>> sim.input['S_n'] = 0.2
    >>> sim.input['dS_n'] = 0.1
    >>> sim.compute()
    >>> bool(abs(sim.output['sgn'] - fuzzy_surface(0.2, 0.1)) < 1e-12)
    True
    """
    from skfuzzy import control as ctrl
    _check_rules(rules)
    surface = ctrl.Antecedent(rules.universe("surface"), "S_n")
    derivative = ctrl.Antecedent(rules.universe("derivative"), "dS_n")
    output = ctrl.Consequent(rules.universe("output"), "sgn",
                             defuzzify_method="centroid")
    for variable, name in ((surface, "surface"), (derivative, "derivative"),
                           (output, "output")):
        for label, membership in rules.memberships(name).items():
            variable[label] = membership
    fired = []
    for row, s_label in zip(rules.table, rules.surface_sets):
        for out_label, ds_label in zip(row, rules.derivative_sets):
            fired.append(ctrl.Rule(surface[s_label] & derivative[ds_label],
                                   output[out_label], and_func=np.fmin,
                                   or_func=np.fmax))
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(fired))


SWITCHING_MODES = ("sign", "sat", "fuzzy")
"""Switching functions of the switching block, packed as codes 0, 1, 2."""


@dataclasses.dataclass(frozen=True)
class SwitchingParams(BlockParams):
    """Parameters of the switching block (keys as the field names).

    Parameters
    ----------
    stc_sign : str
        Switching function: ``"sign"`` (plain sign, 0 at S = 0), ``"sat"``
        (boundary layer ``clip(S / stc_phi, -1, 1)``) or ``"fuzzy"``
        (:func:`fuzzy_sign`).
    stc_phi : float or array_like of 3
        Width of the sat boundary layer in units of S (rad/s for the
        super-twisting controller's S = beta e + e'), finite, > 0.
    fuzzy_phi_s : float or array_like of 3
        Boundary-layer width phi_S of the fuzzy sign, units of S, finite,
        > 0.
    fuzzy_phi_ds : float or array_like of 3
        Rate scale phi_dS of the fuzzy sign, units of S per second
        (rad/s^2), finite, > 0.
    fuzzy_derivative_bandwidth : float or array_like of 3
        w_c of the filtered derivative that estimates S', rad/s, finite,
        > 0 (sampled every T_s, stable only for w_c T_s < 2).
    fuzzy_rules : FuzzyRules
        Sets and rule table.

    Notes
    -----
    :meth:`pack` appends ``fuzzy_rules.as_array()``, whose length depends
    on the sets, after the fixed ``layout``.
    """

    prefix: ClassVar[str] = ""
    layout: ClassVar[Layout] = Layout(
        ("stc_sign", 1), ("stc_phi", 3), ("fuzzy_phi_s", 3),
        ("fuzzy_phi_ds", 3), ("fuzzy_derivative_bandwidth", 3))

    stc_sign: str = "fuzzy"
    stc_phi: object = 2e-3
    fuzzy_phi_s: object = 2e-3
    fuzzy_phi_ds: object = 0.12
    fuzzy_derivative_bandwidth: object = 1000.0
    fuzzy_rules: FuzzyRules = DEFAULT

    def __post_init__(self):
        check_choice(self.key("stc_sign"), self.stc_sign, SWITCHING_MODES)
        for name in ("stc_phi", "fuzzy_phi_s", "fuzzy_phi_ds",
                     "fuzzy_derivative_bandwidth"):
            object.__setattr__(self, name, as_vector(
                self.key(name), getattr(self, name), 3, positive=True))
        if not isinstance(self.fuzzy_rules, FuzzyRules):
            raise ValueError(f"{self.key('fuzzy_rules')}: must be a "
                             f"FuzzyRules, got {self.fuzzy_rules!r}")

    def check_sampled(self, period):
        """Refuse a period at which the sampled S' filter is unstable.

        Sampled, ``xi' = w_c (S - xi)`` takes forward-Euler steps ``xi <-
        xi + w_c T_s (S - xi)``: its pole ``1 - w_c T_s`` leaves the unit
        circle at ``w_c T_s = 2``, and its state then grows without bound
        while S stays small. ``w_c T_s = 1`` is the backward difference.
        """
        widest = float(np.max(self.fuzzy_derivative_bandwidth))
        ratio = widest * period
        if ratio >= 2.0:
            raise ValueError(
                f"{self.key('fuzzy_derivative_bandwidth')}: {widest:g} rad/s "
                f"is too wide for a sample period of {period:g} s ("
                f"{1.0 / period:g} Hz): the sampled S' filter is stable only "
                f"for w_c T_s < 2 (got {ratio:.3g}); use w_c <= "
                f"{1.0 / period:g} rad/s (w_c T_s = 1 is a backward "
                f"difference) or a shorter period")

    def packed_field(self, name):
        if name == "stc_sign":
            return np.array([float(SWITCHING_MODES.index(self.stc_sign))])
        return super().packed_field(name)

    def pack(self):
        return np.concatenate([super().pack(), self.fuzzy_rules.as_array()])


_L = SwitchingParams.layout
_MODE, _PHI, _PHI_S, _PHI_DS, _WC = (
    _L.start["stc_sign"], _L.start["stc_phi"], _L.start["fuzzy_phi_s"],
    _L.start["fuzzy_phi_ds"], _L.start["fuzzy_derivative_bandwidth"])
_RULES = _L.size


@njit(cache=True)
def switching_update(t, x, u, p):
    """Derivative of the filter states: ``xi' = w_c (S - xi)``."""
    dx = np.empty(3)
    for i in range(3):
        dx[i] = p[_WC + i] * (u[i] - x[i])
    return dx


@njit(cache=True)
def switching_output(t, x, u, p):
    """Outputs ``sgn[0..2], dS[0..2]`` from states xi and inputs ``S``."""
    mode = int(p[_MODE])
    rules = p[_RULES:]
    y = np.empty(6)
    for i in range(3):
        S = u[i]
        dS = p[_WC + i] * (S - x[i])
        y[3 + i] = dS
        if mode == 0:
            # np.sign, NaN and zero kept, without its ufunc machinery
            y[i] = 1.0 if S > 0.0 else -1.0 if S < 0.0 else S
        elif mode == 1:
            y[i] = min(max(S / p[_PHI + i], -1.0), 1.0)
        else:
            y[i] = fuzzy_sign_pose(S, dS, p[_PHI_S + i], p[_PHI_DS + i],
                                   rules)
    return y


def switching_initial_state(S0):
    """Filter state at which the estimated S' starts at zero.

    Parameters
    ----------
    S0 : float or array_like of 3
        Sliding variables at the initial time.

    Returns
    -------
    ndarray, shape (3,)
        ``xi(0) = S(0)``, so that ``dS(0) = w_c (S(0) - xi(0)) = 0``.
    """
    return np.array(as_vector("S0", S0, 3))


def switching(params=None, name="sign", **overrides):
    """Create the switching block as a NonlinearIOSystem.

    Parameters
    ----------
    params : SwitchingParams, optional
        The fuzzy sign of design.md section 10 with the defaults of section
        12 (phi_S = 2e-3, phi_dS = 0.12, w_c = 1000 rad/s).
    name : str, optional
    **overrides
        Fields of :class:`SwitchingParams` to change, e.g.
        ``stc_sign="sat"``.

    Returns
    -------
    KernelSystem
        Inputs ``S[0..2]``; outputs ``sgn[0..2]`` (the switching function
        of each joint) and ``dS[0..2]`` (the filtered-derivative estimate
        of S'); states ``S_lowpass[0..2]``, the filter states xi (start
        them at :func:`switching_initial_state`).

    Examples
    --------
    >>> block = switching(stc_sign="sat")
    >>> block.ninputs, block.noutputs, block.nstates
    (3, 6, 3)
    """
    params = SwitchingParams.replaced(params, **overrides)
    from .system import KernelSystem
    return KernelSystem(params, update=switching_update,
                        output=switching_output, inputs=signals("S"),
                        outputs=signals("sgn") + signals("dS"),
                        states=signals("S_lowpass"), name=name,
                        feedthrough=True)
