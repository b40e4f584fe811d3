"""Draw an interconnected diagram as Graphviz DOT, from the system itself.

The picture is read off the :class:`control.InterconnectedSystem`, never
drawn by hand: one node per block of ``diagram.syslist`` (its name, type,
number of states and its input and output signals, vectors grouped as
``tau[0..2]``) and one edge per connected signal group, found in the
diagram's ``connect_map``. Blocks of the paper's outer (force) and inner
(position) loops are grouped in two clusters, as in the paper's Figures 1,
3 and 4; blocks that belong to neither (a sensor model, say) are drawn
outside them.

A ``.dot`` file is always written; Graphviz's ``dot`` program, where it is
installed, renders it to SVG or PNG.

Examples
--------
>>> from flexforce.diagrams.hybrid import hybrid_force_position
>>> diagram = hybrid_force_position()                        # doctest: +SKIP
>>> write_diagram(diagram, "diagram.svg")                    # doctest: +SKIP
DrawnDiagram(dot=PosixPath('diagram.dot'), rendered=PosixPath('diagram.svg'))
"""

from __future__ import annotations

import dataclasses
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from flexforce.diagrams.hybrid import INNER_LOOP, OUTER_LOOP

__all__ = ["Connection", "SignalEdge", "DrawnDiagram", "GraphvizMissing",
           "LOOP_CLUSTERS", "RENDERED_FORMATS", "group_signals",
           "connections", "signal_edges", "block_type", "diagram_dot",
           "render_dot", "write_diagram"]

LOOP_CLUSTERS = (("outer loop (force)", OUTER_LOOP),
                 ("inner loop (position)", INNER_LOOP))
"""Cluster titles and the names of the blocks each one holds."""

RENDERED_FORMATS = ("svg", "png")
"""Output formats that :func:`render_dot` produces with Graphviz."""

_INDEXED = re.compile(r"^(?P<base>.*)\[(?P<index>\d+)\]$")


class GraphvizMissing(RuntimeError):
    """Graphviz's ``dot`` program is not installed."""


@dataclasses.dataclass(frozen=True)
class Connection:
    """One scalar connection of a diagram: an output feeding an input.

    Parameters
    ----------
    source : str
        Name of the block whose output it is.
    output : str
        Output signal name, e.g. ``"tau[0]"``.
    destination : str
        Name of the block whose input it feeds.
    input : str
        Input signal name.
    gain : float
        Entry of ``connect_map`` (1 for python-control's implicit,
        by-name interconnection).
    """

    source: str
    output: str
    destination: str
    input: str
    gain: float


@dataclasses.dataclass(frozen=True)
class SignalEdge:
    """A group of scalar connections drawn as one edge.

    Parameters
    ----------
    source, destination : str
        Block names.
    label : str
        The signal group, e.g. ``"tau[0..2]"``; ``"out -> in"`` when the
        destination names the input differently, with the gain appended
        when it is not 1.
    connections : tuple of Connection
        The scalar connections in the group.
    """

    source: str
    destination: str
    label: str
    connections: tuple


@dataclasses.dataclass(frozen=True)
class DrawnDiagram:
    """Files written by :func:`write_diagram`.

    Parameters
    ----------
    dot : Path
        The DOT source, always written.
    rendered : Path or None
        The SVG or PNG picture; None when only DOT was asked for.
    """

    dot: Path
    rendered: Path | None


def _split(label):
    match = _INDEXED.match(label)
    if match is None:
        return label, None
    return match["base"], int(match["index"])


def _index_text(indices):
    """``0..2`` for a run of consecutive indices, ``0,2`` otherwise."""
    runs = []
    for index in indices:
        if runs and index == runs[-1][1] + 1:
            runs[-1][1] = index
        else:
            runs.append([index, index])
    return ",".join(str(a) if a == b else f"{a}..{b}" for a, b in runs)


def group_signals(labels):
    """Group signal names into vectors, in order of first appearance.

    Parameters
    ----------
    labels : iterable of str
        Signal names such as ``"tau[0]"``, ``"tau[1]"``, ``"F"``.

    Returns
    -------
    list of str
        One entry per base name: ``"tau[0..2]"`` for consecutive indices,
        ``"x[0,2]"`` otherwise, the plain name for a scalar.

    Examples
    --------
    >>> group_signals(["tau[0]", "tau[1]", "tau[2]", "F", "x[0]", "x[2]"])
    ['tau[0..2]', 'F', 'x[0,2]']
    """
    groups = {}
    for label in labels:
        base, index = _split(label)
        groups.setdefault(base, [])
        if index is not None:
            groups[base].append(index)
    return [f"{base}[{_index_text(sorted(indices))}]" if indices else base
            for base, indices in groups.items()]


def connections(diagram):
    """The scalar connections of an interconnected system.

    Parameters
    ----------
    diagram : control.InterconnectedSystem

    Returns
    -------
    list of Connection
        One per nonzero entry of ``diagram.connect_map``, in the order of
        the destination inputs.
    """
    inputs, outputs = [], []
    for system in diagram.syslist:
        inputs += [(system.name, label) for label in system.input_labels]
        outputs += [(system.name, label) for label in system.output_labels]
    found = []
    for row, column in zip(*np.nonzero(diagram.connect_map)):
        destination, input_label = inputs[row]
        source, output_label = outputs[column]
        found.append(Connection(source, output_label, destination,
                                input_label,
                                float(diagram.connect_map[row, column])))
    return found


def signal_edges(diagram):
    """Group the diagram's connections into one edge per signal vector.

    Connections join one group when they run between the same two blocks,
    carry the same output and input base names (``tau`` of ``tau[1]``) and
    the same gain.

    Parameters
    ----------
    diagram : control.InterconnectedSystem

    Returns
    -------
    list of SignalEdge
        In the order of their first connection.
    """
    groups = {}
    for connection in connections(diagram):
        key = (connection.source, connection.destination,
               _split(connection.output)[0], _split(connection.input)[0],
               connection.gain)
        groups.setdefault(key, []).append(connection)
    edges = []
    for (source, destination, _, _, gain), members in groups.items():
        label = group_signals(c.output for c in members)[0]
        received = group_signals(c.input for c in members)[0]
        if received != label:
            label = f"{label} -> {received}"
        if gain != 1.0:
            label = f"{label} (gain {gain:g})"
        edges.append(SignalEdge(source, destination, label, tuple(members)))
    return edges


def block_type(system):
    """A short description of what kind of block `system` is.

    Parameters
    ----------
    system : control.InputOutputSystem

    Returns
    -------
    str
        The class name, followed for a flexforce
        :class:`~flexforce.blocks.system.KernelSystem` by the class of its
        parameters (``"KernelSystem: SuperTwistingParams"``).
    """
    kind = type(system).__name__
    params = getattr(system, "block_params", None)
    if params is not None:
        kind = f"{kind}: {type(params).__name__}"
    return kind


def _escape(text):
    return text.replace("\\", "\\\\").replace('"', '\\"')


def _quote(text):
    return '"' + _escape(text) + '"'


def _wrapped(title, items, width=48):
    """Left-justified DOT label lines ``title: a, b, c`` wrapped at `width`."""
    if not items:
        return f"{title}: none\\l"
    lines, line = [], f"{title}: "
    for position, item in enumerate(items):
        piece = item + ("," if position < len(items) - 1 else "")
        if len(line) + len(piece) > width and line.strip() != f"{title}:":
            lines.append(line.rstrip())
            line = "    "
        line += piece + " "
    lines.append(line.rstrip())
    return "".join(_escape(line) + "\\l" for line in lines)


def _node(system, indent):
    states = (f"{system.nstates} states" if system.nstates != 1
              else "1 state") if system.nstates else "static"
    header = (f"{_escape(system.name)}\\n"
              f"{_escape(block_type(system))}, {states}\\n")
    label = (header + _wrapped("in", group_signals(system.input_labels))
             + _wrapped("out", group_signals(system.output_labels)))
    return f'{indent}{_quote(system.name)} [label="{label}"];'


def diagram_dot(diagram, clusters=LOOP_CLUSTERS):
    """The Graphviz DOT source of an interconnected system.

    Parameters
    ----------
    diagram : control.InterconnectedSystem
        E.g. from :func:`flexforce.diagrams.hybrid.hybrid_force_position`.
    clusters : sequence of (str, sequence of str), optional
        Cluster titles and the block names each holds; the paper's outer
        and inner loops by default. Blocks in no cluster, and cluster
        names that are not blocks of the diagram, are drawn (or left out)
        accordingly.

    Returns
    -------
    str
        A ``digraph`` with one box per block and one labelled edge per
        :class:`SignalEdge`.
    """
    systems = {system.name: system for system in diagram.syslist}
    lines = [f"digraph {_quote(diagram.name)} {{",
             "  rankdir=LR;",
             '  node [shape=box, fontname="Helvetica", fontsize=10];',
             '  edge [fontname="Helvetica", fontsize=9];']
    placed = set()
    for number, (title, members) in enumerate(clusters):
        present = [name for name in members
                   if name in systems and name not in placed]
        if not present:
            continue
        lines += [f"  subgraph cluster_{number} {{",
                  f"    label={_quote(title)};", "    style=rounded;"]
        lines += [_node(systems[name], "    ") for name in present]
        lines.append("  }")
        placed.update(present)
    lines += [_node(system, "  ") for system in diagram.syslist
              if system.name not in placed]
    for edge in signal_edges(diagram):
        lines.append(f"  {_quote(edge.source)} -> {_quote(edge.destination)}"
                     f" [label={_quote(edge.label)}];")
    lines.append("}")
    return "\n".join(lines) + "\n"


def render_dot(dot_path, out_path):
    """Render a DOT file to SVG or PNG with Graphviz's ``dot`` program.

    Parameters
    ----------
    dot_path : path
        The DOT source.
    out_path : path
        The picture; its suffix (``.svg`` or ``.png``) sets the format.

    Returns
    -------
    Path
        `out_path`.

    Raises
    ------
    GraphvizMissing
        If ``dot`` is not on the PATH.
    ValueError
        If the suffix is not a format of :data:`RENDERED_FORMATS`.
    RuntimeError
        If ``dot`` fails (its error message is included).
    """
    out_path = Path(out_path)
    fmt = out_path.suffix.lstrip(".").lower()
    if fmt not in RENDERED_FORMATS:
        raise ValueError(f"--out: the picture must end in "
                         f"{' or '.join('.' + f for f in RENDERED_FORMATS)}"
                         f" (or .dot), got {out_path.name!r}")
    program = shutil.which("dot")
    if program is None:
        raise GraphvizMissing(
            "Graphviz's 'dot' program is not installed (Debian: apt-get "
            "install graphviz), so no picture was rendered")
    completed = subprocess.run([program, f"-T{fmt}", str(dot_path), "-o",
                                str(out_path)], capture_output=True,
                               text=True)
    if completed.returncode != 0:
        raise RuntimeError(f"dot failed on {dot_path}: "
                           f"{completed.stderr.strip()}")
    return out_path


def write_diagram(diagram, out_path, clusters=LOOP_CLUSTERS):
    """Write a diagram's DOT source and, where Graphviz is, its picture.

    Parameters
    ----------
    diagram : control.InterconnectedSystem
    out_path : path
        ``something.dot`` writes the DOT source only; ``something.svg`` or
        ``something.png`` writes ``something.dot`` beside the picture.
    clusters : sequence of (str, sequence of str), optional
        As in :func:`diagram_dot`.

    Returns
    -------
    DrawnDiagram

    Raises
    ------
    GraphvizMissing
        After writing the DOT file, if a picture was asked for and
        Graphviz's ``dot`` is not installed.
    ValueError
        If the suffix is neither ``.dot`` nor a rendered format, or
        `out_path` is a folder.
    """
    out_path = Path(out_path)
    suffix = out_path.suffix.lstrip(".").lower()
    if suffix != "dot" and suffix not in RENDERED_FORMATS:
        raise ValueError(f"--out: must end in .dot, .svg or .png, got "
                         f"{out_path.name!r}")
    if out_path.is_dir():
        raise ValueError(f"--out: {str(out_path)!r} is a folder; give a "
                         f"file name ending in .dot, .svg or .png")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    dot_path = out_path.with_suffix(".dot")
    dot_path.write_text(diagram_dot(diagram, clusters))
    if suffix == "dot":
        return DrawnDiagram(dot_path, None)
    return DrawnDiagram(dot_path, render_dot(dot_path, out_path))
