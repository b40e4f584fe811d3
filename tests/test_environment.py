"""The compliant wall (design.md section 3) against its defining formulas."""

import numpy as np
import pytest
from hypothesis import example, given, strategies as st

from flexforce.blocks.environment import WallParams, wall

coordinate = st.floats(-1.0, 1.0, allow_nan=False)
points = st.tuples(coordinate, coordinate, coordinate).map(np.array)
speed = st.floats(-5.0, 5.0, allow_nan=False)
velocities = st.tuples(speed, speed, speed).map(np.array)


def wall_force(system, p, v):
    """Outputs (F, f) of the wall block through python-control."""
    y = system.output(0.0, [], np.concatenate([p, v]))
    return y[0], y[1:4]


def test_signal_names_follow_the_diagram():
    system = wall()
    assert system.input_labels == ["p[0]", "p[1]", "p[2]",
                                   "v[0]", "v[1]", "v[2]"]
    assert system.output_labels == ["F", "f[0]", "f[1]", "f[2]"]
    assert system.nstates == 0


@given(points, velocities)
def test_spring_force_on_both_sides(p, v):
    # Default wall: n = +x through x = 0.5; no damping, so v plays no part.
    system = wall(rest_position=(0.5, 0.0, 0.0), stiffness=1e4)
    force, vector = wall_force(system, p, v)
    depth = p[0] - 0.5
    expected = 1e4 * depth if depth > 0 else 0.0
    np.testing.assert_allclose(force, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(vector, [expected, 0.0, 0.0], rtol=1e-12,
                               atol=1e-12)


def test_paper_task_force_at_two_centimetres():
    # design.md section 4: 200 N holds the wrist 0.02 m inside the wall.
    force, _ = wall_force(wall(), np.array([0.52, -0.15, 0.65]), np.zeros(3))
    np.testing.assert_allclose(force, 200.0, rtol=1e-12)


@given(points, velocities)
@example(np.array([0.51, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0]))
# Out of contact the damper must not act, however fast the arm comes in:
# just in front of the wall and on its rest surface (d = 0) F is 0.
@example(np.array([0.4999, 0.0, 0.0]), np.array([5.0, 0.0, 0.0]))
@example(np.array([0.5, 0.0, 0.0]), np.array([5.0, 0.0, 0.0]))
def test_damping_never_pulls(p, v):
    # Damping 5000 N s/m: leaving faster than 2 m/s per metre of depth
    # would make K d + D d' negative.
    system = wall(stiffness=1e4, damping=5000.0)
    force, vector = wall_force(system, p, v)
    depth = p[0] - 0.5
    assert force >= 0.0
    if depth <= 0.0:
        assert force == 0.0
    else:
        np.testing.assert_allclose(force, max(1e4 * depth + 5e3 * v[0], 0.0),
                                   rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(vector, force * np.array([1.0, 0.0, 0.0]),
                               rtol=1e-12, atol=1e-12)


def test_damping_pushes_harder_when_entering():
    system = wall(damping=100.0)
    p = np.array([0.51, 0.0, 0.0])
    entering, _ = wall_force(system, p, np.array([1.0, 0.0, 0.0]))
    leaving, _ = wall_force(system, p, np.array([-0.5, 0.0, 0.0]))
    leaving_fast, _ = wall_force(system, p, np.array([-5.0, 0.0, 0.0]))
    np.testing.assert_allclose([entering, leaving, leaving_fast],
                               [100.0 + 100.0, 100.0 - 50.0, 0.0])


@given(points)
def test_tilted_normal_is_normalised(p):
    system = wall(normal=(3.0, 4.0, 0.0), rest_position=(0.1, 0.2, 0.3),
                  stiffness=2e3)
    unit = np.array([0.6, 0.8, 0.0])
    np.testing.assert_allclose(system.params["env_normal"], unit, rtol=1e-15)
    force, vector = wall_force(system, p, np.zeros(3))
    depth = unit @ (p - np.array([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(force, 2e3 * max(depth, 0.0), rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(vector, force * unit, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(vector), force, rtol=1e-12,
                               atol=1e-12)


def test_penetration_helper():
    params = WallParams(normal=(0.0, 0.0, -2.0), rest_position=(0, 0, 1.0))
    np.testing.assert_allclose(params.penetration([[0, 0, 0.9], [5, 5, 1.2]]),
                               [0.1, -0.2])
    # Any leading batch axes: depth 1 - z for this wall.
    points = np.random.default_rng(1).normal(size=(2, 4, 3))
    np.testing.assert_allclose(params.penetration(points),
                               1.0 - points[..., 2], rtol=1e-15, atol=1e-15)
    with pytest.raises(ValueError, match=r"p: must have shape \(\.\.\., 3\), "
                       r"got shape \(4, 2\)"):
        params.penetration(np.zeros((4, 2)))


@pytest.mark.parametrize("field, value, substrings", [
    ("stiffness", 0.0, ["env_stiffness", "> 0", "0.0"]),
    ("stiffness", -1e4, ["env_stiffness", "> 0", "-10000"]),
    ("stiffness", np.nan, ["env_stiffness", "finite", "nan"]),
    ("stiffness", (1e4, 1e4), ["env_stiffness", "number", "(2,)"]),
    ("damping", -1.0, ["env_damping", ">= 0", "-1.0"]),
    ("normal", (0.0, 0.0, 0.0), ["env_normal", "nonzero", "(0.0, 0.0, 0.0)"]),
    ("normal", (1.0, 0.0), ["env_normal", "3 numbers", "(2,)"]),
    ("normal", (1.0, np.inf, 0.0), ["env_normal", "finite"]),
    ("rest_position", "wall", ["env_rest_position", "number", "wall"]),
])
def test_bad_parameters_raise_value_error(field, value, substrings):
    with pytest.raises(ValueError) as error:
        wall(**{field: value})
    for text in substrings:
        assert text in str(error.value)
