"""The drawn diagram: every block and every connection of the system."""

import json
import re
import shutil
import subprocess

import control as ct
import numpy as np
import pytest

from flexforce.analysis import cli, drawing
from flexforce.analysis.drawing import (diagram_dot, group_signals,
                                        signal_edges, write_diagram)
from flexforce.blocks.params import signals
from flexforce.blocks.plant import flexible_joint_plant
from flexforce.diagrams.hybrid import (INNER_LOOP, OUTER_LOOP,
                                       hybrid_force_position)
from flexforce.diagrams.scenario import default_scenario

HAVE_DOT = shutil.which("dot") is not None

EDGE = re.compile(r'^\s*"([^"]+)" -> "([^"]+)" \[label="([^"]*)"\];$')
NODE = re.compile(r'^\s*"([^"]+)" \[label=')


@pytest.fixture(scope="module")
def paper_diagram():
    return hybrid_force_position()


@pytest.fixture(scope="module")
def sensor_diagram():
    """The paper's diagram with a pass-through sensor on theta."""
    plant = flexible_joint_plant(default_scenario().block_params()["plant"])
    plant.update_names(outputs=[
        "theta_raw" + label[len("theta"):] if label.startswith("theta[")
        else label for label in plant.output_labels])
    sensor = ct.nlsys(None, lambda t, x, u, params: u,
                      inputs=signals("theta_raw"), outputs=signals("theta"),
                      name="theta_sensor")
    return hybrid_force_position(replace={"plant": plant}, add=[sensor])


def expected_connections(diagram):
    """(source, output, destination, input) of every connect_map entry.

    Walks the subsystems through the diagram's own offsets, independently
    of how the drawing module indexes them.
    """
    found = set()
    matrix = diagram.connect_map
    for d, destination in enumerate(diagram.syslist):
        for i, input_label in enumerate(destination.input_labels):
            row = diagram.input_offset[d] + i
            for s, source in enumerate(diagram.syslist):
                for j, output_label in enumerate(source.output_labels):
                    if matrix[row, diagram.output_offset[s] + j] != 0:
                        found.add((source.name, output_label,
                                   destination.name, input_label))
    return found


def expand(group):
    """``tau[0..2]`` -> tau[0], tau[1], tau[2]; ``x[0,2]``; ``F``."""
    match = re.fullmatch(r"(.*)\[([\d.,]+)\]", group)
    if match is None:
        return [group]
    names = []
    for part in match[2].split(","):
        first, _, last = part.partition("..")
        names += [f"{match[1]}[{i}]"
                  for i in range(int(first), int(last or first) + 1)]
    return names


def drawn_connections(dot):
    """Scalar connections read back from the DOT text's edge lines."""
    found = set()
    for line in dot.splitlines():
        match = EDGE.match(line)
        if match:
            source, destination, label = match.groups()
            label = re.sub(r" \(gain [^)]*\)$", "", label)
            output_group, _, input_group = label.partition(" -> ")
            outputs = expand(output_group)
            inputs = expand(input_group) if input_group else outputs
            assert len(outputs) == len(inputs)
            found |= {(source, o, destination, i)
                      for o, i in zip(outputs, inputs)}
    return found


def clusters_of(dot):
    """Block name -> cluster title (None outside every cluster)."""
    where, title = {}, None
    for line in dot.splitlines():
        if line.strip().startswith("subgraph cluster_"):
            title = ""
        elif title == "" and line.strip().startswith("label="):
            title = line.strip()[len('label="'):-len('";')]
        elif line.strip() == "}":
            title = None
        match = NODE.match(line)
        if match:
            where[match[1]] = title
    return where


def test_group_signals_names_vectors_by_their_index_ranges():
    assert group_signals(signals("tau") + ["F"] + signals("S")) == \
        ["tau[0..2]", "F", "S[0..2]"]
    assert group_signals(["x[2]", "x[0]", "x[1]", "x[5]"]) == ["x[0..2,5]"]
    assert group_signals(["dx", "dx_d1"]) == ["dx", "dx_d1"]
    assert group_signals([]) == []


def test_dot_holds_every_connection_of_connect_map(paper_diagram):
    expected = expected_connections(paper_diagram)
    # By-name wiring: every block input has one source (the plant's 6
    # inputs, the wall's 6, the controller's 21, ...).
    assert len(expected) == sum(s.ninputs for s in paper_diagram.syslist)
    assert len(expected) == np.count_nonzero(paper_diagram.connect_map)
    assert drawn_connections(diagram_dot(paper_diagram)) == expected


def test_every_block_is_drawn_in_its_loop(paper_diagram):
    where = clusters_of(diagram_dot(paper_diagram))
    assert set(where) == {s.name for s in paper_diagram.syslist}
    for name in OUTER_LOOP:
        assert where[name] == "outer loop (force)"
    for name in INNER_LOOP:
        assert where[name] == "inner loop (position)"


def test_node_labels_give_type_states_and_signals(paper_diagram):
    dot = diagram_dot(paper_diagram)
    line = next(l for l in dot.splitlines() if l.strip().startswith(
        '"controller" [label='))
    assert "SuperTwistingParams" in line and "3 states" in line
    assert "tau[0..2]" in line and "ddtheta_d[0..2]" in line
    line = next(l for l in dot.splitlines() if l.strip().startswith(
        '"wall" [label='))
    assert "static" in line and "in: p[0..2], v[0..2]" in line


def test_extra_block_is_drawn_outside_the_loops(sensor_diagram):
    dot = diagram_dot(sensor_diagram)
    assert clusters_of(dot)["theta_sensor"] is None
    assert drawn_connections(dot) == expected_connections(sensor_diagram)
    edges = {(e.source, e.destination, e.label)
             for e in signal_edges(sensor_diagram)}
    assert ("plant", "theta_sensor", "theta_raw[0..2]") in edges
    assert ("theta_sensor", "controller", "theta[0..2]") in edges
    assert ("theta_sensor", "observer", "theta[0..2]") in edges
    assert not any(s == "plant" and label == "theta[0..2]"
                   for s, _, label in edges)


def test_renamed_and_negated_connections_are_labelled():
    source = ct.nlsys(None, lambda t, x, u, params: np.ones(2),
                      inputs=0, outputs=["y[0]", "y[1]"], name="a")
    sink = ct.nlsys(lambda t, x, u, params: u, None, states=2,
                    inputs=["u[0]", "u[1]"], outputs=0, name="b")
    diagram = ct.interconnect(
        [source, sink], connections=[["b.u[0]", "-a.y[0]"],
                                     ["b.u[1]", "-a.y[1]"]],
        inplist=[], outlist=[], name="pair")
    (edge,) = signal_edges(diagram)
    assert (edge.source, edge.destination) == ("a", "b")
    assert edge.label == "y[0..1] -> u[0..1] (gain -1)"
    assert drawn_connections(diagram_dot(diagram)) == \
        expected_connections(diagram)


@pytest.mark.skipif(not HAVE_DOT, reason="Graphviz's dot is not installed")
def test_graphviz_reads_the_same_graph_and_renders_svg(paper_diagram,
                                                       tmp_path):
    drawn = write_diagram(paper_diagram, tmp_path / "paper.svg")
    assert drawn.dot == tmp_path / "paper.dot" and drawn.dot.exists()
    svg = drawn.rendered.read_text()
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg
    for system in paper_diagram.syslist:
        assert f"<title>{system.name}</title>" in svg
    # Graphviz's own parser, as an independent reading of the DOT file.
    graph = json.loads(subprocess.run(
        ["dot", "-Tjson0", str(drawn.dot)], check=True, capture_output=True,
        text=True).stdout)
    names = {o["_gvid"]: o["name"] for o in graph["objects"]
             if "nodes" not in o}
    parsed = set()
    for edge in graph["edges"]:
        for name in expand(edge["label"]):
            parsed.add((names[edge["tail"]], name, names[edge["head"]], name))
    assert parsed == expected_connections(paper_diagram)
    clusters = {o["label"] for o in graph["objects"] if "nodes" in o}
    assert clusters == {"outer loop (force)", "inner loop (position)"}


@pytest.mark.skipif(not HAVE_DOT, reason="Graphviz's dot is not installed")
def test_png_is_a_png(paper_diagram, tmp_path):
    drawn = write_diagram(paper_diagram, tmp_path / "paper.png")
    assert drawn.rendered.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_diagram_writes_dot_and_says_when_graphviz_is_missing(
        tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli, "_COMMAND_MODULES",
                        ("flexforce.analysis.cli_diagram",))
    assert cli.main(["diagram", "--out", str(tmp_path / "d.dot")]) == 0
    assert "digraph" in (tmp_path / "d.dot").read_text()
    assert cli.main(["diagram", "--out", str(tmp_path / "d.pdf")]) == 2
    assert ".dot, .svg or .png" in capsys.readouterr().err
    monkeypatch.setattr(drawing.shutil, "which", lambda program: None)
    assert cli.main(["diagram", "--out", str(tmp_path / "n.svg")]) == 1
    assert "not installed" in capsys.readouterr().err
    assert (tmp_path / "n.dot").exists() and not (tmp_path / "n.svg").exists()
