"""Sweep spaces: parameter specs, grids and samples, and each point's run.

A space is a list of parameter specs, each addressing one block parameter
by its flat params key (the keys of ``Scenario.flat_params()``, such as
``stc_beta`` or ``force_kp``), optionally one joint of a per-joint
parameter (``stc_alpha[1]``):

``stc_beta=10:200:20``
    20 values from 10 to 200, evenly spaced (START < STOP, COUNT >= 2);
``stc_alpha=log:60:6000:12``
    12 values from 60 to 6000, evenly spaced in log;
``stc_beta=60,80,100``
    these values (``stc_sign=sat,fuzzy`` for a choice);
``stc_beta=60``
    one value.

Without ``samples`` the points are the full grid, the product of every
spec's values (the last spec varies fastest). With ``samples=N`` they are N
random or Latin-hypercube samples over the specs' ranges (``start:stop``,
the count of a grid spec is then unused; log ranges are sampled uniformly
in log; a list is sampled among its values).

A scalar value of a per-joint parameter is broadcast to every joint. A
point's value goes to the scenario's own table when it has one, so that
values the scenario shares reach every block that uses them (sweeping
``env_stiffness`` also changes the force PI's ``force_env_stiffness``,
sweeping ``plant_joint_stiffness`` also changes the controller's model);
a key that the scenario fills from shared values (``force_env_stiffness``,
``stc_joint_stiffness``, ...) overrides that block alone, for model
mismatch.

A sweep of a diagram of your own (``sweep(..., diagram=factory)``) also
takes the keys of that diagram's blocks that the scenario does not have (a
sensor's ``lpf_time_constant``): such a value changes the point's flat
params only, and the block's ``block_params`` check it, as the scenario's
blocks check theirs.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import itertools
import json
import math
import re

import numpy as np

from flexforce.diagrams.scenario import Scenario

from .errors import FlexforceError

__all__ = ["ParamSpec", "Space", "PointBuilder", "parse_param",
           "SAMPLERS", "MAX_POINTS"]

SAMPLERS = ("lhs", "random")

MAX_POINTS = 1_000_000
"""Most points in one sweep: the space and every point's row are held in
memory, and at a second or so per point on two cores a million points is
already weeks of work; split a larger study into sweeps."""

_KEY = re.compile(r"^(?P<key>[A-Za-z_][A-Za-z0-9_]*)(?:\[(?P<index>\d+)\])?$")


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One swept parameter.

    Attributes
    ----------
    name : str
        The column name: the key, with ``[i]`` for one joint.
    key : str
        The flat params key.
    index : int or None
        The joint, for one entry of a per-joint parameter.
    kind : {"linear", "log", "list"}
    start, stop : float or None
        The range of a linear or log spec.
    count : int or None
        Grid size of a linear or log spec; None for a range
        (``start:stop``) that only samples can use.
    values : tuple
        The values of a list spec.
    text : str
        The spec as written.
    """

    name: str
    key: str
    index: object
    kind: str
    start: object = None
    stop: object = None
    count: object = None
    values: tuple = ()
    text: str = ""

    def grid(self):
        """The values of the full grid."""
        if self.kind == "list":
            return list(self.values)
        if self.count is None:
            raise FlexforceError(
                f"--param {self.text}: a grid needs a count, "
                f"{self.name}=START:STOP:COUNT (a range START:STOP alone is "
                f"for --samples)")
        if self.kind == "log":
            grid = np.geomspace(self.start, self.stop, self.count)
        else:
            grid = np.linspace(self.start, self.stop, self.count)
        # 12 digits: 600 rather than 599.9999999999997 in the table.
        return [float(f"{v:.12g}") for v in grid]

    def at(self, unit):
        """Values at quantiles `unit` (array in [0, 1)) of the spec."""
        unit = np.asarray(unit, dtype=float)
        if self.kind == "list":
            index = np.minimum((unit * len(self.values)).astype(int),
                               len(self.values) - 1)
            return [self.values[i] for i in index]
        if self.kind == "log":
            low, high = math.log(self.start), math.log(self.stop)
            return [float(v) for v in np.exp(low + unit * (high - low))]
        return [float(v) for v in self.start + unit * (self.stop - self.start)]


def _number(text, spec, what):
    try:
        value = float(text)
    except ValueError:
        raise FlexforceError(f"--param {spec}: {what} must be a number, got "
                             f"{text!r}") from None
    if not math.isfinite(value):
        raise FlexforceError(f"--param {spec}: {what} must be finite, got "
                             f"{text!r}")
    return value


def _list_value(text):
    try:
        value = float(text)
    except ValueError:
        return text
    return value if math.isfinite(value) else text


def parse_param(text):
    """Parse one ``KEY=SPEC`` parameter spec.

    Parameters
    ----------
    text : str
        ``KEY=START:STOP:COUNT``, ``KEY=log:START:STOP:COUNT``,
        ``KEY=START:STOP`` (a range, for samples), ``KEY=V1,V2,...`` or
        ``KEY=V``; KEY may be ``name[i]`` for joint i of a per-joint
        parameter.

    Returns
    -------
    ParamSpec

    Raises
    ------
    FlexforceError
        A malformed spec, a range that does not go up (START < STOP is
        required), a count below 2, a log range that does not start > 0.
    """
    if "=" not in text:
        raise FlexforceError(f"--param {text}: expected KEY=SPEC, e.g. "
                             f"stc_beta=10:200:20")
    name, spec = (part.strip() for part in text.split("=", 1))
    match = _KEY.match(name)
    if not match:
        raise FlexforceError(f"--param {text}: {name!r} is not a parameter "
                             f"key (a flat params key such as stc_beta, or "
                             f"stc_alpha[1] for one joint)")
    key = match["key"]
    index = None if match["index"] is None else int(match["index"])
    if not spec:
        raise FlexforceError(f"--param {text}: no values after '='")
    kind = "linear"
    if spec.startswith("log:"):
        kind, spec = "log", spec[4:]
    if ":" in spec or kind == "log":
        parts = spec.split(":")
        if len(parts) not in (2, 3):
            form = "log:START:STOP:COUNT" if kind == "log" else \
                "START:STOP:COUNT"
            raise FlexforceError(f"--param {text}: expected {name}={form}")
        start = _number(parts[0], text, "START")
        stop = _number(parts[1], text, "STOP")
        count = None
        if len(parts) == 3:
            try:
                count = int(parts[2])
            except ValueError:
                raise FlexforceError(f"--param {text}: COUNT must be a whole "
                                     f"number, got {parts[2]!r}") from None
            if count < 2:
                raise FlexforceError(
                    f"--param {text}: COUNT must be >= 2, got {count} (for "
                    f"one value write {name}={parts[0]})")
        if not start < stop:
            raise FlexforceError(f"--param {text}: START must be below STOP "
                                 f"(ranges go up), got {parts[0]} and "
                                 f"{parts[1]}")
        if kind == "log" and not start > 0:
            raise FlexforceError(f"--param {text}: a log range must start "
                                 f"> 0, got {parts[0]}")
        return ParamSpec(name, key, index, kind, start, stop, count,
                         text=text)
    items = [item.strip() for item in spec.split(",")]
    if any(not item for item in items):
        raise FlexforceError(f"--param {text}: an empty value in the list")
    values = tuple(_list_value(item) for item in items)
    for item, value in zip(items, values):
        if isinstance(value, str) and item.lower().lstrip("+-") in (
                "nan", "inf", "infinity"):
            raise FlexforceError(f"--param {text}: values must be finite, "
                                 f"got {item}")
    repeated = sorted({str(v) for v in values if values.count(v) > 1})
    if repeated:
        raise FlexforceError(f"--param {text}: repeated value(s) "
                             f"{', '.join(repeated)}")
    return ParamSpec(name, key, index, "list", values=values, text=text)


class Space:
    """The points of a sweep.

    Parameters
    ----------
    params : list of ParamSpec or str, or dict
        Specs (``"stc_beta=10:200:20"``), or ``{name: spec}`` where a spec
        is a spec string after ``=`` or a sequence of values.
    samples : int, optional
        Draw this many samples over the specs' ranges instead of the grid.
    seed : int, optional
        Seed of the samples.
    sampler : {"lhs", "random"}, optional
        Latin hypercube (scipy.stats.qmc, the default) or independent
        uniform samples.

    Raises
    ------
    FlexforceError
        For a bad spec, no parameter, the same parameter twice, a bad
        sample count or sampler, or more than :data:`MAX_POINTS` points.
    """

    def __init__(self, params, samples=None, seed=0, sampler="lhs"):
        if isinstance(params, dict):
            params = [_spec_from_item(name, value)
                      for name, value in params.items()]
        specs = [p if isinstance(p, ParamSpec) else parse_param(str(p))
                 for p in params]
        if not specs:
            raise FlexforceError("no parameters to sweep: give at least one "
                                 "--param KEY=SPEC")
        names = [s.name for s in specs]
        for name in names:
            if names.count(name) > 1:
                raise FlexforceError(f"--param {name}: given twice")
        whole = {s.key for s in specs if s.index is None}
        for s in specs:
            if s.index is not None and s.key in whole:
                raise FlexforceError(f"--param {s.name}: {s.key} is swept "
                                     f"as a whole too; sweep one or the "
                                     f"other")
        if samples is not None:
            if isinstance(samples, bool) or not float(samples).is_integer() \
                    or samples < 1:
                raise FlexforceError(f"--samples: must be a whole number "
                                     f">= 1, got {samples!r}")
            samples = int(samples)
        if samples is None:
            for s in specs:
                if s.kind != "list" and s.count is None:
                    s.grid()
        if sampler not in SAMPLERS:
            raise FlexforceError(f"--sampler: must be one of "
                                 f"{', '.join(SAMPLERS)}, got {sampler!r}")
        size = samples if samples is not None else math.prod(
            len(s.values) if s.kind == "list" else s.count for s in specs)
        if size > MAX_POINTS:
            raise FlexforceError(f"the space has {size:,} points; a sweep "
                                 f"takes at most {MAX_POINTS:,} (split it)")
        self.specs = specs
        self.samples = samples
        self.seed = int(seed)
        self.sampler = sampler
        self._points = None

    @property
    def names(self):
        """Column names of the parameters, in spec order."""
        return [s.name for s in self.specs]

    @property
    def is_grid(self):
        """True for a full grid, False for samples."""
        return self.samples is None

    def points(self):
        """Every point, in order: a list of tuples of values (``names``)."""
        if self._points is None:
            if self.samples is None:
                self._points = list(itertools.product(
                    *(s.grid() for s in self.specs)))
            else:
                unit = self._unit_samples()
                columns = [s.at(unit[:, j]) for j, s in
                           enumerate(self.specs)]
                self._points = list(zip(*columns))
        return self._points

    def _unit_samples(self):
        dims = len(self.specs)
        if self.sampler == "lhs":
            from scipy.stats import qmc
            return qmc.LatinHypercube(d=dims, rng=self.seed).random(
                self.samples)
        return np.random.default_rng(self.seed).random((self.samples, dims))

    def describe(self):
        """A JSON-able description: the specs and the sampling."""
        return {"params": [s.text for s in self.specs],
                "names": self.names, "samples": self.samples,
                "seed": self.seed if self.samples else None,
                "sampler": self.sampler if self.samples else None}

    def digest(self):
        """A short hash of the parameter names and every point's values.

        Two spaces with the same points (``60,80`` and ``60:80:2``) have
        the same hash, so either resumes the other.
        """
        text = json.dumps({"names": self.names,
                           "points": [list(p) for p in self.points()]},
                          separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def __len__(self):
        return len(self.points())


def _spec_from_item(name, value):
    if isinstance(value, str):
        return parse_param(f"{name}={value}")
    values = list(np.atleast_1d(np.asarray(value, dtype=object)))
    return parse_param(f"{name}=" + ",".join(str(v) for v in values))


@dataclasses.dataclass(frozen=True)
class _Slot:
    block: str           # key of Scenario.block_params(), or a block's name
    field: str           # dataclass field of that block's params
    table: object        # the Scenario field holding it; None if derived
    value: object        # the scenario's value (the diagram's, if extra)
    extra: bool = False  # a key of the diagram's blocks, not the scenario's
    params: object = None   # the extra block's BlockParams, if it has them


def _numeric(value):
    return isinstance(value, (int, float, np.ndarray)) and \
        not isinstance(value, (bool, np.bool_))


def _grouped(keys):
    """``"ref: ref_radius, ref_period; env: env_stiffness"``: the keys by
    their prefix, the block's, in their order."""
    groups = {}
    for key in keys:
        groups.setdefault(key.split("_", 1)[0], []).append(key)
    return "; ".join(f"{prefix}: {', '.join(members)}"
                     for prefix, members in groups.items())


def _check_reachable(scenario):
    """Raise ValueError if the scenario's circle leaves the arm's reach.

    The circle's parameters change per point without rebuilding the
    diagram, so the reference's own check (at construction) does not see
    them; a member's initial state would then fail and stop its batch.
    """
    from flexforce.blocks.reference import circle_points
    from flexforce.blocks.robot import inverse_kinematics
    try:
        inverse_kinematics(circle_points(scenario.circle), scenario.robot,
                           scenario.ikm.right, scenario.ikm.elbow_up)
    except ValueError as error:
        raise ValueError(f"the circle of radius {scenario.circle.radius:g} m"
                         f" about {scenario.circle.centre.tolist()} m leaves "
                         f"the arm's reach: {error}") from None


class PointBuilder:
    """Turns a point's values into its scenario and its flat params.

    Parameters
    ----------
    scenario : Scenario
        The sweep's base scenario.
    diagram : control.InterconnectedSystem, optional
        The diagram the points run on, when it is not the scenario's own
        (:func:`~flexforce.diagrams.hybrid.hybrid_force_position`): the
        keys of its blocks that the scenario does not have become
        sweepable, a swept key goes to the params whenever its value
        differs from the diagram's (a replacement block may run with its
        own), and keys that no block of the diagram takes are left out of
        the params.
    source : str, optional
        How errors name the diagram (``"module:function"``).
    """

    def __init__(self, scenario, diagram=None, source=None):
        self.scenario = scenario
        self.diagram = diagram
        self.source = source or "the diagram"
        self.blocks = scenario.block_params()
        tables = {}
        for table in Scenario.TABLES:
            params = getattr(scenario, table)
            tables.setdefault(type(params), table)
        self.slots = {}
        for block, params in self.blocks.items():
            table = tables.get(type(params))
            derived = Scenario.TABLES[table][1] if table else ()
            for field in dataclasses.fields(params):
                self.slots[params.key(field.name)] = _Slot(
                    block, field.name,
                    None if table is None or field.name in derived else table,
                    getattr(params, field.name))
        if diagram is not None:
            self._add_diagram_slots(diagram)

    def _add_diagram_slots(self, diagram):
        from flexforce.blocks.params import BlockParams
        self.values = {}
        for system in diagram.syslist:
            self.values.update(system.params)
        self.values.update(diagram.params)
        self.keys = set(self.values)
        for system in diagram.syslist:
            params = getattr(system, "block_params", None)
            if isinstance(params, BlockParams):
                for field in dataclasses.fields(params):
                    key = params.key(field.name)
                    if key not in self.slots:
                        self.slots[key] = _Slot(
                            system.name, field.name, None,
                            self.values.get(key, getattr(params, field.name)),
                            extra=True, params=params)
            else:
                for key, value in system.params.items():
                    if key not in self.slots:
                        self.slots[key] = _Slot(
                            system.name, key, None,
                            self.values.get(key, value), extra=True)

    def check(self, space):
        """Check every spec of `space` against the scenario.

        Each key must be a numeric parameter of a block (or a choice, for
        a list of strings), each joint index in range, and each value (of a
        grid, a list or the samples) accepted by the block's parameters on
        its own, so that a negative gain is reported before any run; a
        value of the reference's must also keep the whole circle within
        the arm's reach.

        Raises
        ------
        FlexforceError
        """
        for column, spec in enumerate(space.specs):
            slot = self.slots.get(spec.key)
            if slot is None:
                keys = self.sweepable()
                close = difflib.get_close_matches(spec.key, keys, 3)
                hint = f"; did you mean {', '.join(close)}?" if close \
                    else "."
                where = "this scenario" if self.diagram is None else \
                    f"this scenario or of the blocks of {self.source}"
                raise FlexforceError(
                    f"--param {spec.text}: {spec.key} is not a parameter of "
                    f"{where}{hint} Keys (KEY[i] for joint i of a "
                    f"per-joint one): {_grouped(keys)}")
            if self.diagram is not None and spec.key not in self.keys:
                raise FlexforceError(
                    f"--param {spec.text}: no block of {self.source} takes "
                    f"{spec.key} (a parameter of the scenario): sweeping it "
                    f"would change nothing")
            value = slot.value
            numeric = _numeric(value)
            if isinstance(value, str):
                if spec.kind != "list":
                    raise FlexforceError(
                        f"--param {spec.text}: {spec.key} is a choice "
                        f"({value!r}); list its values, e.g. "
                        f"{spec.key}=a,b")
            elif not numeric:
                raise FlexforceError(
                    f"--param {spec.text}: {spec.key} is not a number "
                    f"({type(value).__name__}); sweeps take numeric "
                    f"parameters and choices")
            elif spec.kind == "list" and any(isinstance(v, str)
                                             for v in spec.values):
                bad = ", ".join(v for v in spec.values if isinstance(v, str))
                raise FlexforceError(f"--param {spec.text}: {spec.key} "
                                     f"takes finite numbers, got {bad}")
            if spec.index is not None:
                size = np.size(value) if isinstance(value, np.ndarray) else 0
                if not spec.index < size:
                    what = (f"has {size} entries" if size else
                            "is not a per-joint parameter")
                    raise FlexforceError(f"--param {spec.text}: {spec.key} "
                                         f"{what}")
            if spec.kind == "list":
                values = spec.values
            elif spec.count is None:
                # Sampled: every value drawn (a whole-number parameter
                # fails between its ends, not at them).
                values = dict.fromkeys(p[column] for p in space.points())
            else:
                values = spec.grid()
            for v in values:
                try:
                    point, _ = self.build({spec.name: v})
                    if slot.block == "reference" and not slot.extra:
                        _check_reachable(point)
                except ValueError as error:
                    raise FlexforceError(f"--param {spec.text}: "
                                         f"{error}") from None

    def sweepable(self):
        """The keys a spec can address: the numeric parameters and the
        choices (strings), in the order of the scenario's blocks.

        Returns
        -------
        list of str
        """
        return [key for key, slot in self.slots.items()
                if _numeric(slot.value) or isinstance(slot.value, str)]

    def build(self, values):
        """The scenario and the flat params of one point.

        Parameters
        ----------
        values : dict
            Column name (``stc_beta``, ``stc_alpha[1]``) to value.

        Returns
        -------
        scenario : Scenario
            The base scenario with the point's values in its tables;
            what the point's metrics are computed with.
        params : dict
            Flat params that turn the base diagram into the point's: every
            key whose block value differs from the base's. With a
            `diagram`, also every swept key whose value differs from the
            diagram's and every swept key of a block the scenario does not
            have, and only keys that a block of the diagram takes.

        Raises
        ------
        ValueError
            When a block's parameters refuse a value.
        """
        by_key = {}
        for name, value in values.items():
            match = _KEY.match(name)
            key, index = match["key"], match["index"]
            slot = self.slots[key]
            if isinstance(slot.value, int) and not isinstance(slot.value,
                                                              bool):
                if float(value) != int(value):
                    raise ValueError(f"{key}: must be a whole number, got "
                                     f"{value!r}")
                value = int(value)
            if index is not None:
                vector = np.array(by_key.get(key, slot.value), dtype=float)
                vector[int(index)] = value
                value = vector
            by_key[key] = value
        changes, overrides, extras = {}, {}, {}
        for key, value in by_key.items():
            slot = self.slots[key]
            if slot.extra:
                extras[key] = value if slot.params is None else getattr(
                    slot.params.updated({key: value}), slot.field)
            elif slot.table is None:
                block = self.blocks[slot.block]
                overrides[key] = getattr(block.updated({key: value}),
                                         slot.field)
            else:
                changes.setdefault(slot.table, {})[slot.field] = value
        scenario = self.scenario
        if changes:
            scenario = scenario.replace(**{
                table: dataclasses.replace(getattr(scenario, table), **fields)
                for table, fields in changes.items()})
        params = {}
        for block, point_params in scenario.block_params().items():
            base = self.blocks[block]
            if point_params is base:
                continue
            for field in dataclasses.fields(base):
                if _differs(base, point_params, field.name):
                    params[base.key(field.name)] = getattr(point_params,
                                                           field.name)
        params.update(overrides)
        if self.diagram is not None:
            blocks = scenario.block_params()
            for key in by_key:
                slot = self.slots[key]
                if key in params or slot.extra:
                    continue
                value = getattr(blocks[slot.block], slot.field)
                if _unequal(value, self.values.get(key)):
                    # The diagram runs another value (a replacement
                    # block's own): the point's must reach it.
                    params[key] = value
            params = {key: value for key, value in params.items()
                      if key in self.keys}
            params.update(extras)
        return scenario, params


def _unequal(a, b):
    if a is b:
        return False
    try:
        return not np.array_equal(np.asarray(a), np.asarray(b))
    except (TypeError, ValueError):
        return True


def _differs(base, other, field):
    a, b = getattr(base, field), getattr(other, field)
    if a is b:
        return False
    if field in dict(type(base).layout.fields):
        return not np.array_equal(base.packed_field(field),
                                  other.packed_field(field))
    try:
        return bool(a != b)
    except (TypeError, ValueError):
        return True
