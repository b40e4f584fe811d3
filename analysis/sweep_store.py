"""Sweep results in SQLite: ``DIR/sweep.sqlite``.

Table ``points``, one row per point:

* ``point``: the point's index in the space (primary key);
* one column per swept parameter, named as in the spec (``stc_beta``,
  ``stc_alpha[1]``), and ``params``: the same values as a JSON object;
* every metric of design.md section 11
  (:data:`~flexforce.analysis.metrics.METRIC_KEYS`): a scalar metric in a
  column of its name, a per-joint metric in three columns ``name[0]``,
  ``name[1]``, ``name[2]`` (the names of
  :meth:`~flexforce.analysis.results.SimulationResult.columns`); NULL where
  the run cannot define the value;
* ``status`` (``ok``, ``unstable`` or ``diverged``) and ``reason``;
* ``scenario_hash`` (``Scenario.digest()``) and ``space_hash``
  (:meth:`~flexforce.analysis.sweep_space.Space.digest`).

``wall_time_s`` is one of the metrics: the point's share of its batch.
Table ``sweep`` holds key/value text: both hashes, the scenario as TOML,
the space as JSON, the parameter columns, the diagram factory
(``diagram``: its ``module:qualname``, :data:`DEFAULT_DIAGRAM` unless the
sweep was given one), the creation time.

Each chunk of points is written in one transaction, in WAL mode with full
synchronisation: a process killed at any moment (SIGKILL included) leaves
every committed chunk and a consistent file.
"""

from __future__ import annotations

import contextlib
import csv
import datetime
import json
import math
import os
import sqlite3
from pathlib import Path

from .errors import FlexforceError
from .metrics import METRIC_KEYS

__all__ = ["SweepStore", "load_sweep", "read_points", "write_csv",
           "DATABASE", "DEFAULT_DIAGRAM", "JOINT_METRIC_KEYS",
           "TEXT_METRIC_KEYS", "metric_columns"]

DATABASE = "sweep.sqlite"

DEFAULT_DIAGRAM = "flexforce.diagrams.hybrid:hybrid_force_position"
"""The diagram factory of a sweep given none (and of a folder that records
none, from before sweeps took one)."""

JOINT_METRIC_KEYS = (
    "joint_error_rms_rad", "motor_error_rms_rad", "observer_error_max_rad",
    "flex_max_rad", "chattering_index", "tau_hf_rms_Nm", "tau_peak_Nm",
    "sliding_max_steady",
)
"""The metrics that have one value per joint."""

TEXT_METRIC_KEYS = ("engine", "solver")

JOINTS = 3


def metric_columns():
    """Column names of the metrics.

    In :data:`~flexforce.analysis.metrics.METRIC_KEYS` order, a per-joint
    metric as three columns.
    """
    columns = []
    for key in METRIC_KEYS:
        if key in JOINT_METRIC_KEYS:
            columns += [f"{key}[{j}]" for j in range(JOINTS)]
        else:
            columns.append(key)
    return columns


def _quote(name):
    return '"' + name.replace('"', '""') + '"'


def _json_value(value):
    """A parameter value as JSON and SQLite take it."""
    if isinstance(value, str):
        return value
    number = float(value)
    return int(number) if isinstance(value, int) else number


def _space_text(description):
    """The specs and how they are covered, from ``Space.describe()``."""
    how = (f"{description['samples']} {description['sampler']} samples, "
           f"seed {description['seed']}" if description.get("samples")
           else "full grid")
    return f"{' '.join(description.get('params', []))}; {how}"


class SweepStore:
    """The database of one sweep, open for writing.

    Parameters
    ----------
    directory : path
        The sweep's folder; created if missing.
    scenario : Scenario
        The base scenario (its horizon included).
    space : Space
    resume : bool, optional
        Continue a sweep of the same scenario and space.
    overwrite : bool, optional
        Delete a database that holds anything else, and start again.
    diagram : str, optional
        The ``module:qualname`` of the sweep's diagram factory;
        :data:`DEFAULT_DIAGRAM` by default.

    Raises
    ------
    FlexforceError
        When the folder holds a sweep of another scenario, space or
        diagram factory, or the
        same sweep without `resume`, or another process is writing it; for
        `resume` and `overwrite` together.
    """

    def __init__(self, directory, scenario, space, resume=False,
                 overwrite=False, diagram=None):
        if resume and overwrite:
            raise FlexforceError("--resume and --overwrite (resume=, "
                                 "overwrite=): choose one; the first "
                                 "continues the sweep in the folder, the "
                                 "second replaces it")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path = self.directory / DATABASE
        self._lock = _lock_folder(self.directory)
        try:
            self.scenario_hash = scenario.digest()
            self.horizon = scenario.task.horizon
            self.space_hash = space.digest()
            self.diagram = diagram or DEFAULT_DIAGRAM
            self.space_description = space.describe()
            self.names = space.names
            clashes = set(self.names) & set(metric_columns()) | (
                set(self.names) & {"point", "params", "status", "reason",
                                   "scenario_hash", "space_hash"})
            if clashes:
                raise FlexforceError(f"parameter columns clash with the "
                                     f"table's: {sorted(clashes)}")
            if overwrite:
                for suffix in ("", "-wal", "-shm"):
                    with contextlib.suppress(FileNotFoundError):
                        os.remove(f"{self.path}{suffix}")
            self.connection = _connect(self.path)
            meta = _meta(self.connection)
            if meta is None:
                self._create(scenario, space)
            else:
                self._check(meta, resume)
        except BaseException:
            self._lock.close()
            raise

    def _create(self, scenario, space):
        parameter_types = {}
        for spec in space.specs:
            values = spec.values if spec.kind == "list" else [0.0]
            parameter_types[spec.name] = (
                "TEXT" if any(isinstance(v, str) for v in values) else "REAL")
        columns = ["point INTEGER PRIMARY KEY"]
        columns += [f"{_quote(n)} {parameter_types[n]}" for n in self.names]
        columns.append("params TEXT NOT NULL")
        for column in metric_columns():
            kind = ("TEXT" if column in TEXT_METRIC_KEYS else
                    "INTEGER" if column == "rhs_evaluations" else "REAL")
            columns.append(f"{_quote(column)} {kind}")
        columns += ["status TEXT NOT NULL", "reason TEXT",
                    "scenario_hash TEXT NOT NULL", "space_hash TEXT NOT NULL"]
        from importlib.metadata import PackageNotFoundError, version
        try:
            flexforce_version = version("flexforce")
        except PackageNotFoundError:
            flexforce_version = "unknown"
        meta = {
            "scenario_hash": self.scenario_hash,
            "space_hash": self.space_hash,
            "scenario_name": scenario.name,
            "scenario": scenario.to_toml(),
            "space": json.dumps(space.describe()),
            "parameters": json.dumps(self.names),
            "diagram": self.diagram,
            "point_count": str(len(space)),
            "horizon_s": repr(scenario.task.horizon),
            "created": datetime.datetime.now(datetime.timezone.utc)
            .isoformat(timespec="seconds"),
            "flexforce_version": flexforce_version,
        }
        with self.transaction() as db:
            db.execute("CREATE TABLE sweep (key TEXT PRIMARY KEY, "
                       "value TEXT NOT NULL)")
            db.executemany("INSERT INTO sweep VALUES (?, ?)", meta.items())
            db.execute(f"CREATE TABLE points ({', '.join(columns)})")

    def _check(self, meta, resume):
        differences = []
        if meta.get("scenario_hash") != self.scenario_hash:
            stored = float(meta.get("horizon_s", self.horizon))
            horizon = (f", horizon {stored:g} s where this one has "
                       f"{self.horizon:g} s" if stored != self.horizon
                       else "")
            differences.append(
                f"another scenario ('{meta.get('scenario_name')}', hash "
                f"{meta.get('scenario_hash')}{horizon}; this one is "
                f"{self.scenario_hash})")
        if meta.get("space_hash") != self.space_hash:
            space = json.loads(meta.get("space", "{}"))
            differences.append(
                f"another space ({_space_text(space)}, hash "
                f"{meta.get('space_hash')}; this one is "
                f"{_space_text(self.space_description)}, hash "
                f"{self.space_hash})")
        stored_diagram = meta.get("diagram", DEFAULT_DIAGRAM)
        if stored_diagram != self.diagram:
            differences.append(
                f"another diagram factory ({stored_diagram}; this one is "
                f"{self.diagram})")
        if differences:
            raise FlexforceError(
                f"{self.path} holds a sweep of {' and of '.join(differences)}"
                f"; choose another output folder, or overwrite it (--overwrite"
                f", overwrite=True)")
        stored = len(self.stored_points())
        if not resume and stored:
            raise FlexforceError(
                f"{self.path} already holds {stored} of the "
                f"{meta.get('point_count')} points of this sweep; continue it "
                f"with --resume (resume=True), or start again with "
                f"--overwrite")

    @contextlib.contextmanager
    def transaction(self):
        """One write transaction: committed at the end, or rolled back."""
        db = self.connection
        db.execute("BEGIN IMMEDIATE")
        try:
            yield db
        except BaseException:
            db.execute("ROLLBACK")
            raise
        db.execute("COMMIT")

    def stored_points(self):
        """The indices of the points already stored."""
        return {row[0] for row in
                self.connection.execute("SELECT point FROM points")}

    def write_chunk(self, rows):
        """Store the rows of one chunk in one transaction.

        Parameters
        ----------
        rows : list of dict
            ``point``, ``values`` (name to value), ``metrics`` (as
            :func:`.metrics.compute_metrics` returns them, or None),
            ``status``, ``reason``.
        """
        columns = (["point"] + self.names + ["params"] + metric_columns()
                   + ["status", "reason", "scenario_hash", "space_hash"])
        records = []
        for row in rows:
            values = {name: _json_value(row["values"][name])
                      for name in self.names}
            record = [int(row["point"])] + [values[n] for n in self.names]
            record.append(json.dumps(values))
            record += _metric_values(row["metrics"])
            record += [row["status"], row["reason"], self.scenario_hash,
                       self.space_hash]
            records.append(record)
        sql = (f"INSERT INTO points ({', '.join(map(_quote, columns))}) "
               f"VALUES ({', '.join('?' * len(columns))})")
        with self.transaction() as db:
            db.executemany(sql, records)

    def close(self):
        """Close the database and release the folder."""
        self.connection.close()
        self._lock.close()


def _metric_values(metrics):
    out = []
    metrics = metrics or {}
    for key in METRIC_KEYS:
        value = metrics.get(key)
        if key in JOINT_METRIC_KEYS:
            entries = [None] * JOINTS if value is None else list(value)
            if len(entries) != JOINTS:
                raise ValueError(f"metric {key}: expected {JOINTS} values, "
                                 f"got {value!r}")
            out += [_finite(v) for v in entries]
        elif isinstance(value, (list, tuple)):
            raise ValueError(f"metric {key} has one value per joint; add it "
                             f"to JOINT_METRIC_KEYS")
        else:
            out.append(value if key in TEXT_METRIC_KEYS else _finite(value))
    return out


def _finite(value):
    if value is None:
        return None
    number = float(value)
    if not math.isfinite(number):
        return None
    return int(number) if isinstance(value, int) else number


def _connect(path, reading=False):
    try:
        connection = sqlite3.connect(path, isolation_level=None, timeout=30)
        connection.execute("PRAGMA journal_mode=WAL")
        # FULL: a committed chunk also survives a power cut, not only a
        # killed process; one fsync per chunk costs nothing beside a run.
        connection.execute("PRAGMA synchronous=FULL")
    except sqlite3.OperationalError as error:
        if not (reading and "readonly" in str(error)):
            raise FlexforceError(f"{path}: cannot open the sweep database "
                                 f"({error})") from None
        # A folder this user cannot write, so no writer is at work in it
        # either: read the file as it stands (SQLite's WAL mode would
        # otherwise need to create its shared-memory file beside it).
        connection = sqlite3.connect(
            f"{Path(path).resolve().as_uri()}?immutable=1", uri=True,
            isolation_level=None)
    except sqlite3.DatabaseError as error:
        raise FlexforceError(f"{path}: not a sweep database "
                             f"({error})") from None
    return connection


def _meta(connection):
    """The ``sweep`` table as a dict, or None for an empty database."""
    try:
        tables = {row[0] for row in connection.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table'")}
    except sqlite3.DatabaseError as error:
        raise FlexforceError(f"not a sweep database ({error})") from None
    if not tables:
        return None
    if not {"sweep", "points"} <= tables:
        raise FlexforceError(f"not a sweep database: tables "
                             f"{sorted(tables)}")
    return dict(connection.execute("SELECT key, value FROM sweep"))


class _Lock:
    def __init__(self, handle):
        self.handle = handle

    def close(self):
        if self.handle is not None:
            self.handle.close()
            self.handle = None


def _lock_folder(directory):
    """Hold ``sweep.lock`` so that two processes never write one sweep."""
    try:
        import fcntl
    except ImportError:         # no flock (Windows): no guard
        return _Lock(None)
    handle = open(directory / "sweep.lock", "w")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        raise FlexforceError(f"another process is running a sweep in "
                             f"{directory} (it holds sweep.lock)") from None
    return _Lock(handle)


def _open_existing(directory):
    path = Path(directory) / DATABASE
    if not path.exists():
        raise FlexforceError(f"{path}: no sweep there (run flexforce sweep "
                             f"--out {directory} first)")
    connection = _connect(path, reading=True)
    if _meta(connection) is None:
        connection.close()
        raise FlexforceError(f"{path}: an empty sweep database")
    return connection


def read_points(directory):
    """Every stored row and the sweep's description, without pandas.

    Parameters
    ----------
    directory : path

    Returns
    -------
    columns : dict of str to list
        Column name to its values, rows in point order.
    meta : dict
        The ``sweep`` table (``parameters`` and ``space`` parsed from JSON).
    """
    connection = _open_existing(directory)
    try:
        meta = _meta(connection)
        cursor = connection.execute("SELECT * FROM points ORDER BY point")
        names = [d[0] for d in cursor.description]
        rows = cursor.fetchall()
    finally:
        connection.close()
    meta["parameters"] = json.loads(meta["parameters"])
    meta["space"] = json.loads(meta["space"])
    columns = {name: [row[i] for row in rows] for i, name in enumerate(names)}
    return columns, meta


def load_sweep(directory):
    """The table ``points`` of a sweep as a pandas DataFrame.

    Parameters
    ----------
    directory : path
        The sweep's folder (holding ``sweep.sqlite``).

    Returns
    -------
    pandas.DataFrame
        One row per stored point, in point order, indexed by ``point``;
        ``df.attrs`` holds the ``sweep`` table (hashes, scenario TOML,
        space, parameter names).

    Raises
    ------
    FlexforceError
        Without pandas, or without a sweep in `directory`.
    """
    try:
        import pandas as pd
    except ImportError:
        raise FlexforceError("load_sweep needs pandas: pip install "
                             "'flexforce[sweep]' (or pandas)") from None
    columns, meta = read_points(directory)
    frame = pd.DataFrame(columns).set_index("point")
    for column in frame.columns:
        # An all-NULL numeric column would come back as objects.
        if column not in ("params", "status", "reason", "scenario_hash",
                          "space_hash", *TEXT_METRIC_KEYS) and \
                frame[column].dtype == object and \
                all(isinstance(v, (int, float)) or v is None
                    for v in frame[column]):
            frame[column] = pd.to_numeric(frame[column])
    frame.attrs.update(meta)
    return frame


def write_csv(directory, path=None):
    """Export the table ``points`` to CSV.

    Parameters
    ----------
    directory : path
    path : path, optional
        ``DIR/points.csv`` by default.

    Returns
    -------
    Path
        The file written. NULL values are empty fields.
    """
    columns, _ = read_points(directory)
    path = Path(path) if path else Path(directory) / "points.csv"
    names = list(columns)
    count = len(columns["point"])
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(names)
        for i in range(count):
            writer.writerow(["" if columns[n][i] is None else columns[n][i]
                             for n in names])
    return path
