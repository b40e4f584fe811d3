"""Analysis of a stored sweep: heatmaps, Pareto fronts, best points.

Everything reads ``DIR/sweep.sqlite`` (no pandas needed) and takes metrics
as expressions of :mod:`~flexforce.analysis.sweep_expr`, so that
``max(chattering_index)`` or ``force_error_rms_N_post + 0.01 *
tau_peak_Nm[1]`` work wherever a metric does. Heatmaps, Pareto fronts and
best points consider the points whose status is ``ok``.
"""

from __future__ import annotations

import collections
import math
import re
from pathlib import Path

import numpy as np

from .errors import FlexforceError
from .metrics import HF_CUTOFF_HZ, METRIC_KEYS, empty_metric_reasons
from .sweep_expr import parse_expression
from .sweep_space import parse_param
from .sweep_store import read_points

__all__ = ["SweepTable", "pareto_front", "write_heatmap", "write_pareto",
           "best_points", "format_rows", "summary_lines", "DEFAULT_HEATMAPS",
           "DEFAULT_PARETO_Y"]

DEFAULT_HEATMAPS = ("force_error_rms_N_post", "position_error_rms_m",
                    "max(chattering_index)")
"""Metrics drawn by ``flexforce sweep-report`` when none is asked for."""

DEFAULT_PARETO_Y = "max(chattering_index)"

_TEXT = {"params", "status", "reason", "scenario_hash", "space_hash",
         "engine", "solver"}


class SweepTable:
    """The stored points of a sweep, as arrays.

    Parameters
    ----------
    directory : path

    Attributes
    ----------
    directory : Path
    meta : dict
        The ``sweep`` table.
    parameters : list of str
        The swept columns, in spec order.
    columns : dict
        Column name to a float array (NaN for NULL), or None for a text
        column; what expressions read.
    raw : dict
        Column name to its stored values.
    status : ndarray of str
    """

    def __init__(self, directory):
        self.directory = Path(directory)
        self.raw, self.meta = read_points(directory)
        self.parameters = self.meta["parameters"]
        self.status = np.array(self.raw["status"], dtype=object)
        self.columns = {}
        for name, values in self.raw.items():
            numeric = name not in _TEXT and all(
                v is None or isinstance(v, (int, float)) for v in values)
            self.columns[name] = np.array(
                [np.nan if v is None else v for v in values],
                dtype=float) if numeric else None
        self.specs = {}
        for text in self.meta["space"]["params"]:
            spec = parse_param(text)
            self.specs[spec.name] = spec

    def __len__(self):
        return len(self.status)

    @property
    def is_grid(self):
        """True for a full grid, False for samples."""
        return self.meta["space"]["samples"] is None

    def expression(self, text, want="value"):
        """Parse `text` against this table's columns."""
        return parse_expression(text, self.columns, want)

    def values(self, text):
        """The values of expression `text`, one per point."""
        return self.expression(text)(self.numeric())

    def numeric(self):
        """The numeric columns only."""
        return {k: v for k, v in self.columns.items() if v is not None}

    def ok(self):
        """Boolean mask of the points with status ``ok``."""
        return self.status == "ok"

    def parameter(self, name):
        """Stored values of swept parameter `name` (floats or strings)."""
        if name not in self.parameters:
            raise FlexforceError(f"{name!r} is not a swept parameter; the "
                                 f"sweep's are {', '.join(self.parameters)}")
        values = self.columns.get(name)
        return values if values is not None else np.array(self.raw[name],
                                                          dtype=object)


def pareto_front(x, y):
    """Indices of the points that no other point beats on both x and y.

    Both are minimised; a point is on the front when no other point has
    ``x' <= x`` and ``y' <= y`` with one strict. Non-finite points are
    left out. Sorted by increasing x.

    Parameters
    ----------
    x, y : array_like

    Returns
    -------
    ndarray of int
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    candidates = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    order = candidates[np.lexsort((y[candidates], x[candidates]))]
    front, best = [], math.inf
    for i in order:
        # Within equal x the smallest y comes first and beats the rest,
        # but an exact duplicate of a front point is not beaten.
        if y[i] < best or (front and y[i] == best and x[i] == x[front[-1]]):
            front.append(i)
            best = y[i]
    return np.array(front, dtype=int)


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _slug(text):
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_")


def _norm(values):
    from matplotlib.colors import LogNorm
    finite = values[np.isfinite(values)]
    if finite.size and finite.min() > 0 and finite.max() > 100 * finite.min():
        return LogNorm(finite.min(), finite.max())
    return None


def _label(value):
    return value if isinstance(value, str) else f"{value:.4g}"


def write_heatmap(table, metric, x=None, y=None, path=None):
    """Draw `metric` over two swept parameters.

    On a grid each cell shows the best (smallest) value among the ``ok``
    points of the cell (the other parameters vary within a cell when the
    sweep has more than two); cells without an ``ok`` point that has the
    metric are grey, marked by their commonest status: ``u`` (unstable),
    ``d`` (diverged) or ``o`` (ok, without the metric: a run too short for
    its window). Samples are drawn as points coloured by the metric.

    Parameters
    ----------
    table : SweepTable
    metric : str
        An expression, e.g. ``max(chattering_index)``.
    x, y : str, optional
        Swept parameters; the first two by default.
    path : path, optional
        ``DIR/heatmap_<metric>__<x>__<y>.png`` by default.

    Returns
    -------
    Path
    """
    if x is None or y is None:
        if len(table.parameters) < 2:
            raise FlexforceError("a heatmap needs two swept parameters; "
                                 "this sweep has one")
        x = x or table.parameters[0]
        y = y or next(p for p in table.parameters if p != x)
    if x == y:
        raise FlexforceError(f"heatmap: x and y are both {x}")
    values = table.values(metric)
    xs, ys = table.parameter(x), table.parameter(y)
    ok = table.ok() & np.isfinite(values)
    path = Path(path) if path else table.directory / (
        f"heatmap_{_slug(metric)}__{_slug(x)}__{_slug(y)}.png")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 5.5))
    others = [p for p in table.parameters if p not in (x, y)]
    if table.is_grid:
        x_levels = sorted(set(xs.tolist()), key=_sort_key)
        y_levels = sorted(set(ys.tolist()), key=_sort_key)
        grid = np.full((len(y_levels), len(x_levels)), np.nan)
        marks = {}
        x_index = {v: i for i, v in enumerate(x_levels)}
        y_index = {v: i for i, v in enumerate(y_levels)}
        for k in range(len(table)):
            cell = (y_index[ys[k]], x_index[xs[k]])
            if ok[k]:
                grid[cell] = np.fmin(grid[cell], values[k])
            else:
                marks.setdefault(cell, collections.Counter())[
                    table.status[k]] += 1
        shown = np.ma.masked_invalid(grid)
        cmap = plt.get_cmap("viridis").with_extremes(bad="0.8")
        image = ax.imshow(shown, origin="lower", aspect="auto", cmap=cmap,
                          norm=_norm(grid))
        for (row, column), counts in marks.items():
            if np.isnan(grid[row, column]):
                status = counts.most_common(1)[0][0]
                ax.text(column, row, status[0], ha="center", va="center",
                        color="0.2")
        ax.set_xticks(range(len(x_levels)),
                      [_label(v) for v in x_levels], rotation=45)
        ax.set_yticks(range(len(y_levels)), [_label(v) for v in y_levels])
    else:
        bad = ~ok
        ax.scatter(xs[bad], ys[bad], marker="x", color="0.6",
                   label="not ok")
        image = ax.scatter(xs[ok], ys[ok], c=values[ok], cmap="viridis",
                           norm=_norm(values[ok]), s=25)
        for name, axis in ((x, "x"), (y, "y")):
            spec = table.specs.get(name)
            if spec is not None and spec.kind == "log":
                getattr(ax, f"set_{axis}scale")("log")
        if bad.any():
            ax.legend(loc="best", fontsize=8)
    fig.colorbar(image, ax=ax, label=metric)
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    title = f"{metric}"
    if others and table.is_grid:
        title += f"\n(best over {', '.join(others)})"
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _sort_key(value):
    return (0, value, "") if not isinstance(value, str) else (1, 0, value)


def write_pareto(table, x_metric, y_metric, path=None):
    """Draw the ``ok`` points on two metrics and their Pareto front.

    Parameters
    ----------
    table : SweepTable
    x_metric, y_metric : str
        Expressions, both minimised.
    path : path, optional
        ``DIR/pareto.png`` by default.

    Returns
    -------
    (Path, ndarray of int)
        The figure and the row numbers of the front, by increasing x.
    """
    xs, ys = table.values(x_metric), table.values(y_metric)
    ok = table.ok()
    masked_x = np.where(ok, xs, np.nan)
    front = pareto_front(masked_x, ys)
    path = Path(path) if path else table.directory / "pareto.png"
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    shown = ok & np.isfinite(xs) & np.isfinite(ys)
    ax.scatter(xs[shown], ys[shown], s=12, color="0.6", label="ok points")
    if front.size:
        ax.plot(xs[front], ys[front], "o-", color="tab:red", ms=5,
                drawstyle="steps-post", label="Pareto front")
        for i in front:
            ax.annotate(str(table.raw["point"][i]), (xs[i], ys[i]),
                        textcoords="offset points", xytext=(4, 4),
                        fontsize=7)
    for values, setter in ((xs[shown], ax.set_xscale),
                           (ys[shown], ax.set_yscale)):
        if values.size and values.min() > 0 and \
                values.max() > 100 * values.min():
            setter("log")
    ax.set_xlabel(x_metric)
    ax.set_ylabel(y_metric)
    ax.set_title(f"Pareto front ({front.size} of {int(shown.sum())} ok "
                 f"points; labels: point)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path, front


def best_points(table, where=None, objective=None, maximise=False, top=5):
    """The ``ok`` points that meet `where`, best first by `objective`.

    Parameters
    ----------
    table : SweepTable
    where : str, optional
        A condition, e.g. ``"force_error_rms_N_post < 0.5 and
        max(chattering_index) < 500"``.
    objective : str, optional
        A value to minimise (or maximise); points in point order without
        one.
    maximise : bool, optional
    top : int or None, optional
        How many to return; all with None.

    Returns
    -------
    (ndarray of int, ndarray)
        Row numbers and the objective's values (NaN without one).
    """
    columns = table.numeric()
    keep = table.ok()
    if where:
        keep &= table.expression(where, "condition")(columns)
    score = (table.expression(objective, "value")(columns) if objective
             else np.full(len(table), np.nan))
    if objective:
        keep &= np.isfinite(score)
    rows = np.flatnonzero(keep)
    if objective:
        rows = rows[np.argsort(-score[rows] if maximise else score[rows],
                               kind="stable")]
    if top is not None:
        rows = rows[:top]
    return rows, score[rows]


def format_rows(table, rows, extra=()):
    """A text table of `rows`: point, parameters, status and `extra`.

    Parameters
    ----------
    table : SweepTable
    rows : array_like of int
    extra : sequence of (str, ndarray)
        More columns: a heading and one value per row of the table.

    Returns
    -------
    list of str
    """
    headings = ["point", *table.parameters, *(h for h, _ in extra)]
    lines = []
    for i in rows:
        cells = [str(table.raw["point"][i])]
        cells += [_label(table.raw[p][i]) for p in table.parameters]
        cells += [_label(float(v[i])) for _, v in extra]
        lines.append(cells)
    widths = [max([len(h)] + [len(line[k]) for line in lines])
              for k, h in enumerate(headings)]
    out = ["  ".join(h.rjust(w) for h, w in zip(headings, widths))]
    out += ["  ".join(c.rjust(w) for c, w in zip(line, widths))
            for line in lines]
    return out


_EMPTY_FALLBACK = {
    "convergence_s": "no ok run's joint errors stay below 1e-3 rad to its "
                     "end",
    "force_recovery_s": "no ok run's force error is back within 1 N at its "
                        "end",
    "tau_hf_rms_Nm": f"it needs the torque logged faster than "
                     f"{4 * HF_CUTOFF_HZ:g} Hz (four times its "
                     f"{HF_CUTOFF_HZ:g} Hz cut-off)",
}
"""Why a metric can be empty on runs long enough for its window."""


def _base_scenario(meta):
    """The sweep's base scenario, from its stored TOML; None if unreadable."""
    from flexforce.diagrams.scenario import ScenarioError, scenario_from_dict
    from flexforce.diagrams.toml_io import tomllib
    try:
        return scenario_from_dict(tomllib.loads(meta["scenario"]))
    except (KeyError, ValueError, ScenarioError):
        return None


def _empty_metrics(table):
    """The metrics that every ``ok`` point leaves empty, and why.

    Parameters
    ----------
    table : SweepTable

    Returns
    -------
    list of (str, list of str)
        A reason and the metrics it empties, in METRIC_KEYS order; the
        reason is None when the stored scenario cannot be read.
    """
    from .sweep_store import JOINT_METRIC_KEYS, TEXT_METRIC_KEYS
    ok = table.ok()
    if not ok.any():
        return []
    empty = []
    for key in METRIC_KEYS:
        if key in TEXT_METRIC_KEYS:
            continue
        names = ([f"{key}[{j}]" for j in range(3)]
                 if key in JOINT_METRIC_KEYS else [key])
        columns = [table.columns.get(name) for name in names]
        # A column missing or read as text holds no numbers either.
        if all(c is None or np.isnan(c[ok]).all() for c in columns):
            empty.append(key)
    if not empty:
        return []
    base = _base_scenario(table.meta)
    if base is None:
        return [(None, empty)]
    horizon = float(table.meta["horizon_s"])
    # The payload may be swept: each ok point's own payload sets its
    # windows. Only those columns are rebuilt, once per distinct value.
    from .sweep_space import PointBuilder
    payload = [p for p in table.parameters
               if p.split("[")[0] in ("plant_payload_mass",
                                      "plant_payload_time")]
    builder = PointBuilder(base) if payload else None
    by_values = {}
    for i in np.flatnonzero(ok):
        values = tuple(table.raw[p][i] for p in payload)
        if values not in by_values:
            point = (builder.build(dict(zip(payload, values)))[0]
                     if payload else base)
            by_values[values] = empty_metric_reasons(
                horizon, point.task.settling_time, point.disturbance_time)
    grouped = {}
    for key in empty:
        found = [reasons.get(key) for reasons in by_values.values()]
        if all(found):
            unique = list(dict.fromkeys(found))
            reason = "; ".join(unique[:2]) + (
                f" (and {len(unique) - 2} more)" if len(unique) > 2 else "")
        else:
            reason = _EMPTY_FALLBACK.get(key, "the runs leave it undefined")
        grouped.setdefault(reason, []).append(key)
    return list(grouped.items())


_NUMBER = re.compile(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?")


def summary_lines(table):
    """What the sweep holds: scenario, space, counts, the commonest reasons.

    Parameters
    ----------
    table : SweepTable

    Returns
    -------
    list of str
        The scenario and its horizon, the space, the counts by status, how
        many ``ok`` points could not be judged in full (and why), the three
        commonest reasons of the points that are not ``ok``, and the
        metrics that no ``ok`` point has, with why (e.g. a horizon that
        ends before the payload leaves every post-disturbance metric
        empty).
    """
    meta = table.meta
    space = meta["space"]
    how = (f"{space['samples']} {space['sampler']} samples (seed "
           f"{space['seed']})" if space["samples"] else "full grid")
    counts = collections.Counter(table.status.tolist())
    lines = [
        f"sweep of scenario '{meta['scenario_name']}' (hash "
        f"{meta['scenario_hash']}), horizon {float(meta['horizon_s']):g} s",
        f"space: {' '.join(space['params'])}; {how} (hash "
        f"{meta['space_hash']})",
        f"points stored: {len(table)} of {meta['point_count']}: "
        + ", ".join(f"{counts.get(s, 0)} {s}" for s in
                    ("ok", "unstable", "diverged")),
    ]
    # Reasons carry times and values: group them by their words.
    groups = collections.defaultdict(list)
    for status, reason in zip(table.status, table.raw["reason"]):
        if reason:
            groups[status, _NUMBER.sub("#", reason)].append(reason)
    ranked = sorted(groups.items(), key=lambda item: -len(item[1]))
    unjudged = [item for item in ranked if item[0][0] == "ok"]
    failed = [item for item in ranked if item[0][0] != "ok"][:3]
    for (status, _), found in unjudged + failed:
        what = "of the ok points" if status == "ok" else status
        lines.append(f"  {len(found)} {what}: {found[0]}"
                     + (" (or similar)" if len(set(found)) > 1 else ""))
    for reason, keys in _empty_metrics(table):
        # A heatmap or a condition on these would show nothing: say so and
        # why, instead of leaving NaN columns to puzzle over.
        lines.append(f"no ok point has {', '.join(keys)}"
                     + (f": {reason}" if reason else ""))
    return lines
