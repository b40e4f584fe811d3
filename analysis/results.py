"""Simulation results: named signals on a uniform time grid, and their files."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np

__all__ = ["SimulationResult", "group_signals"]

_INDEXED = re.compile(r"^(?P<name>.+)\[(?P<index>\d+)\]$")
_CSV_BLOCK = 4096       # rows formatted at once


def group_signals(labels, values):
    """Group columns ``name[i]`` into arrays ``name`` of shape (T, n).

    Parameters
    ----------
    labels : list of str
        Column names, e.g. python-control's output labels.
    values : ndarray, shape (T, len(labels))

    Returns
    -------
    dict
        Scalar signals as (T,) arrays, vector signals as (T, n).
    """
    groups = {}
    for column, label in enumerate(labels):
        match = _INDEXED.match(label)
        if match:
            groups.setdefault(match["name"], {})[int(match["index"])] = column
        else:
            groups[label] = column
    out = {}
    for name, where in groups.items():
        if isinstance(where, dict):
            out[name] = values[:, [where[i] for i in sorted(where)]]
        else:
            out[name] = values[:, where]
    return out


class SimulationResult:
    """One simulated run.

    Parameters
    ----------
    time : ndarray, shape (T,)
        Uniform time grid, s.
    signals : dict of str to ndarray
        Named signals, (T,) or (T, n).
    states : ndarray, shape (T, nstates), optional
        The diagram's state trajectory.
    state_labels : list of str, optional
    meta : dict, optional
        ``engine``, ``solver``, ``wall_time_s``, ``rhs_evaluations``,
        ``status`` ("ok" or "diverged") and ``reason``.
    """

    def __init__(self, time, signals, states=None, state_labels=None,
                 meta=None):
        self.time = np.asarray(time, dtype=float)
        self.signals = dict(signals)
        self.states = states
        self.state_labels = list(state_labels or [])
        self.meta = dict(meta or {})

    @property
    def ok(self):
        """True unless the run diverged."""
        return self.meta.get("status", "ok") == "ok"

    def response(self):
        """The run as a :class:`control.TimeResponseData`.

        Its outputs are the signals under python-control's labels (``q[0]``,
        ``F``, ...), so ``response.outputs["F"]`` and ``to_pandas()`` work as
        on the result of :func:`control.input_output_response`; for a run
        that diverged, ``success`` is False and ``message`` its reason.
        """
        import control as ct
        labels, matrix = self.columns()
        states = (None if self.states is None or not self.state_labels
                  else np.asarray(self.states).T)
        return ct.TimeResponseData(
            self.time, matrix[:, 1:].T, states=states,
            output_labels=labels[1:],
            state_labels=self.state_labels if states is not None else None,
            issiso=False, success=self.ok, message=self.meta.get("reason"))

    def columns(self):
        """Return ``(labels, matrix)`` of every signal, one column each."""
        labels, columns = ["t"], [self.time]
        for name, values in self.signals.items():
            if values.ndim == 1:
                labels.append(name)
                columns.append(values)
            else:
                for i in range(values.shape[1]):
                    labels.append(f"{name}[{i}]")
                    columns.append(values[:, i])
        return labels, np.column_stack(columns)

    def save(self, directory, metrics=None, stride=1):
        """Write ``signals.csv``, ``signals.npz`` and ``metrics.json``.

        ``signals.npz`` holds every signal as computed; ``signals.csv``
        one column per signal element, to ten significant digits.

        Parameters
        ----------
        directory : path
        metrics : dict, optional
            Written as ``metrics.json`` when given.
        stride : int, optional
            Keep every `stride`-th sample in the CSV (the npz keeps all).
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        labels, matrix = self.columns()
        # Uncompressed: zlib takes 2 s on the paper's task and saves a
        # quarter of the 41 MB.
        np.savez(directory / "signals.npz", t=self.time, **self.signals)
        rows = matrix[::stride]
        line = ",".join(["%.10g"] * len(labels)) + "\n"
        with open(directory / "signals.csv", "w", newline="") as handle:
            csv.writer(handle, lineterminator="\n").writerow(labels)
            # One %-format per block of rows takes half the time of
            # csv.writer's float repr of every value.
            for start in range(0, rows.shape[0], _CSV_BLOCK):
                block = rows[start:start + _CSV_BLOCK]
                handle.write((line * block.shape[0])
                             % tuple(block.ravel().tolist()))
        if metrics is not None:
            with open(directory / "metrics.json", "w") as handle:
                json.dump(metrics, handle, indent=2)
                handle.write("\n")
