"""Reading dataclasses from TOML tables and writing them back.

Only what scenario files need: tables of numbers, booleans, strings and
(nested) lists of numbers or strings, keyed by dataclass field (or by the
field's params-key suffix, e.g. ``lambda`` for ``lam``). A complex number
(an observer pole) is written as a string, ``"-40+30j"``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

__all__ = ["tomllib", "table_to_dataclass", "dataclass_to_table", "dumps",
           "ScenarioError"]


class ScenarioError(ValueError):
    """A scenario file or table that does not fit; the message has the key path."""


def _toml_key(instance, field_name):
    return getattr(instance, "renamed", {}).get(field_name, field_name)


def table_to_dataclass(default, table, path, skip=()):
    """Return `default` with the fields that `table` sets.

    Parameters
    ----------
    default : dataclass instance
    table : dict
        The TOML table.
    path : str
        Its key path, e.g. ``"controller.stc"``, for messages.
    skip : iterable of str
        Fields that the scenario sets elsewhere; naming them is an error.

    Raises
    ------
    ScenarioError
        One line: an unknown key, a wrong type, or the dataclass's own
        validation message, prefixed with the key path.
    """
    if not isinstance(table, dict):
        raise ScenarioError(f"{path}: must be a table, got {table!r}")
    by_key = {_toml_key(default, f.name): f.name
              for f in dataclasses.fields(default) if f.name not in skip}
    changes = {}
    for key, value in table.items():
        if key not in by_key:
            accepted = ", ".join(sorted(by_key))
            raise ScenarioError(f"{path}.{key}: unknown key; accepted: "
                                f"{accepted}")
        field = by_key[key]
        current = getattr(default, field)
        if dataclasses.is_dataclass(current):
            changes[field] = table_to_dataclass(current, value,
                                                f"{path}.{key}")
            continue
        _check_type(current, value, f"{path}.{key}")
        changes[field] = value
    try:
        return dataclasses.replace(default, **changes)
    except ValueError as error:
        raise ScenarioError(_with_path(str(error), default, path)) from None


def _check_type(current, value, where):
    expected = _kind(current)
    got = _kind(value)
    if expected == "number" and got == "bool" or (
            expected in ("number", "bool", "string") and got != expected
            and not (expected == "number" and got == "list")):
        raise ScenarioError(f"{where}: must be a {expected}, got "
                            f"{type(value).__name__} {value!r}")
    if expected == "list" and got not in ("list", "number"):
        raise ScenarioError(f"{where}: must be a list, got "
                            f"{type(value).__name__} {value!r}")


def _kind(value):
    if isinstance(value, (bool, np.bool_)):
        return "bool"
    if isinstance(value, (int, float, np.integer, np.floating)):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, (list, tuple, np.ndarray)):
        return "list"
    return type(value).__name__


def _with_path(message, default, path):
    """Turn ``stc_alpha: must ...`` into ``controller.stc.alpha: must ...``.

    A message that names its key already (``robot.com: ...``) is kept,
    and one that names a class's field (``FuzzyRules.output_universe:
    ...``, from a table nested in `path`) gets `path` in the class's place.
    """
    head, sep, rest = message.partition(": ")
    if head == path or head.startswith((path + ".", path + "[")):
        return message
    owner, dot, field = head.partition(".")
    if sep and dot and owner[:1].isupper() and owner.isidentifier():
        return f"{path}.{field}: {rest}"
    if sep:
        prefix = getattr(default, "prefix", "")
        for f in dataclasses.fields(default):
            flat = prefix + _toml_key(default, f.name)
            if head in (flat, f.name) or head.startswith(flat + "["):
                return f"{path}.{_toml_key(default, f.name)}" \
                       f"{head[len(flat):] if head.startswith(flat) else ''}" \
                       f": {rest}"
    return f"{path}: {message}"


def dataclass_to_table(instance, skip=()):
    """Return the fields of `instance` as a TOML-ready dict."""
    table = {}
    for f in dataclasses.fields(instance):
        if f.name in skip:
            continue
        value = getattr(instance, f.name)
        if dataclasses.is_dataclass(value):
            table[_toml_key(instance, f.name)] = dataclass_to_table(value)
        else:
            table[_toml_key(instance, f.name)] = _plain(value)
    return table


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, (complex, np.complexfloating)):
        # TOML has no complex numbers; numpy and complex() read this back.
        return str(complex(value)).strip("()")
    return value


def _format(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_format(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def dumps(document, comments=None):
    """Write nested dicts of plain values as TOML text.

    Parameters
    ----------
    document : dict
        Top-level tables (dicts); nested dicts become sub-tables.
    comments : dict, optional
        Table path to a comment line written above that table.
    """
    comments = comments or {}
    lines = []

    def emit(path, table):
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        tables = {k: v for k, v in table.items() if isinstance(v, dict)}
        if path and (scalars or not tables):
            if lines:
                lines.append("")
            if path in comments:
                lines.append(f"# {comments[path]}")
            lines.append(f"[{path}]")
        for key, value in scalars.items():
            lines.append(f"{key} = {_format(value)}")
        for key, sub in tables.items():
            emit(f"{path}.{key}" if path else key, sub)

    emit("", document)
    return "\n".join(lines) + "\n"
