"""The circle reference (design.md section 4) against numerical derivatives
and the closed-form circle."""

import numpy as np
import pytest

from flexforce.blocks.reference import (CircleParams, circle, circle_output,
                                        circle_points)
from flexforce.blocks.robot import PUMA560

EMPTY = np.zeros(0)


def outputs(params, times):
    """Kernel outputs at `times`: array (len(times), 5, 3) and F_d."""
    packed = params.pack()
    rows = np.array([circle_output(float(t), EMPTY, EMPTY, packed)
                     for t in times])
    return rows[:, :15].reshape(-1, 5, 3), rows[:, 15]


def smoothstep(s):
    return 3 * s ** 2 - 2 * s ** 3


def test_signal_names_follow_the_diagram():
    system = circle()
    expected = []
    for order in ("", "d", "dd", "ddd", "dddd"):
        expected += [f"{order}p_d[{i}]" for i in range(3)]
    assert system.output_labels == expected + ["F_d"]
    assert system.ninputs == 0 and system.nstates == 0


@pytest.mark.parametrize("overrides", [
    dict(),                                             # the paper's task
    dict(ramp_time=0.0),                                # abrupt start
    dict(plane="xz", direction=-1, start_phase=1.0, ramp_time=0.3,
         period=1.5, radius=0.2),
])
def test_derivatives_equal_numerical_derivatives(overrides):
    params = CircleParams(**overrides)
    step = 1e-5
    times = np.linspace(2 * step, 1.5, 1499)
    # The smoothstep's phase has a kink in its third derivative at the end
    # of the ramp, so the jerk and snap jump there: skip that instant.
    times = times[np.abs(times - params.ramp_time) > 4 * step]
    if params.ramp_time > 0:
        assert np.any(times < params.ramp_time)  # the grid covers the ramp
    now, _ = outputs(params, times)
    ahead, _ = outputs(params, times + step)
    behind, _ = outputs(params, times - step)
    numerical = (ahead - behind) / (2 * step)
    for order in range(4):
        analytic = now[:, order + 1]
        scale = 1.0 + np.abs(analytic).max()
        np.testing.assert_allclose(numerical[:, order], analytic, rtol=0,
                                   atol=1e-7 * scale,
                                   err_msg=f"derivative {order + 1}")


def test_speed_ramps_from_zero_to_full():
    params = CircleParams()  # r = 0.1 m, period 4 s, ramp 0.5 s
    full_speed = params.radius * 2 * np.pi / params.period
    times = np.linspace(0.0, 2.0, 401)
    values, _ = outputs(params, times)
    speed = np.linalg.norm(values[:, 1], axis=1)
    expected = full_speed * smoothstep(np.clip(times / params.ramp_time, 0, 1))
    np.testing.assert_allclose(speed, expected, rtol=1e-12, atol=1e-15)
    assert speed[0] == 0.0
    assert np.all(np.diff(speed[times <= params.ramp_time]) > 0)
    # The smoothstep averages 1/2, so after the ramp the circle lags a
    # full-speed start by half the ramp time.
    after = times >= params.ramp_time
    relative = values[after, 0] - params.centre
    angle = np.unwrap(np.arctan2(relative[:, 2], relative[:, 1]))
    omega = 2 * np.pi / params.period
    np.testing.assert_allclose(angle, omega * (times[after]
                                               - params.ramp_time / 2),
                               rtol=0, atol=1e-12)


def test_abrupt_start_is_the_uniform_circle():
    params = CircleParams(ramp_time=0.0)
    omega = 2 * np.pi / params.period
    times = np.linspace(0.0, 4.0, 81)
    values, _ = outputs(params, times)
    relative = values[:, 0] - params.centre
    phase = omega * times
    np.testing.assert_allclose(
        relative, params.radius * np.stack([0 * phase, np.cos(phase),
                                            np.sin(phase)], axis=1),
        atol=1e-15)
    # Uniform motion on a circle: p^(k+2) = -omega^2 p^(k).
    np.testing.assert_allclose(np.linalg.norm(values[0, 1]),
                               params.radius * omega, rtol=1e-14)
    np.testing.assert_allclose(values[:, 2], -omega ** 2 * relative,
                               atol=1e-14)
    np.testing.assert_allclose(values[:, 3], -omega ** 2 * values[:, 1],
                               atol=1e-14)
    np.testing.assert_allclose(values[:, 4], omega ** 4 * relative,
                               atol=1e-14)


def test_ramp_end_joins_the_uniform_circle():
    # Closed form after the ramp: phi = phi0 + s omega (t - T / 2), s the
    # direction. Across t = T the path, its velocity and its acceleration
    # are continuous (phi' and phi'' end at s omega and 0); the jerk jumps,
    # as phi''' goes from -6 s omega / T^2 to 0, by 6 r s omega / T^2 times
    # the unit tangent g'(phi).
    params = CircleParams(start_phase=1.0, direction=-1, ramp_time=0.4,
                          period=2.0, radius=0.2)
    omega, ramp = -2 * np.pi / params.period, params.ramp_time
    times = np.array([ramp, 0.7, 1.9])
    values, _ = outputs(params, times)
    phase = 1.0 + omega * (times - ramp / 2)
    np.testing.assert_allclose(
        values[:, 0] - params.centre,
        params.radius * np.stack([0 * phase, np.cos(phase), np.sin(phase)],
                                 axis=1), rtol=0, atol=1e-14)
    step = 1e-9
    (before, after), _ = outputs(params, [ramp - step, ramp + step])
    np.testing.assert_allclose(after[:3], before[:3], rtol=0, atol=1e-7)
    end = 1.0 + omega * ramp / 2
    tangent = np.array([0.0, -np.sin(end), np.cos(end)])
    np.testing.assert_allclose(after[3] - before[3],
                               6 * params.radius * omega / ramp ** 2 * tangent,
                               rtol=0, atol=1e-6)


@pytest.mark.parametrize("ramp_time", [0.0, 0.5])
def test_before_the_start_the_reference_rests_at_its_first_point(ramp_time):
    # The task starts at rest: before t = 0 the path waits at its start,
    # also for the abrupt start (ramp_time = 0), whose phase rate jumps to
    # omega at t = 0.
    params = CircleParams(ramp_time=ramp_time, start_phase=0.5)
    values, force = outputs(params, [-1.0, -1e-3])
    np.testing.assert_allclose(values[:, 0], [circle_points(params)[0]] * 2,
                               rtol=0, atol=1e-15)
    np.testing.assert_array_equal(values[:, 1:], 0.0)
    np.testing.assert_array_equal(force, params.force)


@pytest.mark.parametrize("plane", ["yz", "zy", "xz", "zx", "xy", "yx"])
def test_plane_name_gives_the_cos_and_sin_axes(plane):
    # The name's first letter is the axis of cos(phi), its second that of
    # sin(phi): a quarter turn from phase 0 moves the point from the first
    # axis to the second.
    cos_axis, sin_axis = "xyz".index(plane[0]), "xyz".index(plane[1])
    params = CircleParams(plane=plane, ramp_time=0.0, period=4.0)
    values, _ = outputs(params, [0.0, 1.0])
    offsets = values[:, 0] - params.centre
    np.testing.assert_allclose(offsets[0], params.radius * np.eye(3)[cos_axis],
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(offsets[1], params.radius * np.eye(3)[sin_axis],
                               rtol=0, atol=1e-15)


def test_circle_points_go_round_the_whole_circle():
    params = CircleParams(start_phase=0.3)
    points = circle_points(params, count=9)
    offsets = points - params.centre
    np.testing.assert_allclose(np.linalg.norm(offsets, axis=1), params.radius,
                               rtol=1e-14)
    angle = np.unwrap(np.arctan2(offsets[:, 2], offsets[:, 1]))
    np.testing.assert_allclose(angle, 0.3 + np.arange(9) * np.pi / 4,
                               rtol=0, atol=1e-14)


@pytest.mark.parametrize("overrides", [
    dict(), dict(start_phase=2.0, plane="xy"), dict(plane="zx", radius=0.3)])
def test_point_at_zero_is_the_first_circle_point(overrides):
    params = CircleParams(**overrides)
    system = circle(params)
    y = system.output(0.0, [], [])
    np.testing.assert_allclose(y[0:3], circle_points(params)[0], atol=1e-15)
    np.testing.assert_allclose(y[3:6], 0.0)  # starts at rest


def test_default_start_is_the_paper_point():
    values, _ = outputs(CircleParams(), [0.0])
    np.testing.assert_allclose(values[0, 0], [0.50, -0.05, 0.65], atol=1e-15)


def test_direction_reverses_the_motion():
    forward, _ = outputs(CircleParams(direction=1), [1.0])
    backward, _ = outputs(CircleParams(direction=-1), [1.0])
    # From phase 0 on the y axis, +1 moves towards +z, -1 towards -z.
    assert forward[0, 1, 2] > 0 > backward[0, 1, 2]
    np.testing.assert_allclose(backward[0, 0] * [1, 1, -1] - [0, 0, -1.3],
                               forward[0, 0], atol=1e-15)


@pytest.mark.parametrize("plane, normal_axis", [("yz", 0), ("xz", 1),
                                                ("xy", 2)])
def test_circle_lies_in_its_plane(plane, normal_axis):
    params = CircleParams(plane=plane)
    values, _ = outputs(params, np.linspace(0, 3, 31))
    relative = values[:, 0] - params.centre
    np.testing.assert_allclose(relative[:, normal_axis], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(relative, axis=1),
                               params.radius, rtol=1e-14)
    np.testing.assert_allclose(values[:, 1:, normal_axis], 0.0, atol=1e-15)


def test_desired_force_output():
    _, force = outputs(CircleParams(), [0.0, 1.0, 5.0])
    np.testing.assert_array_equal(force, 200.0)
    _, force = outputs(CircleParams(force=35.5), [0.0, 3.0])
    np.testing.assert_array_equal(force, 35.5)


def test_default_circle_turns_once_in_four_seconds():
    # Pins the task's default period (and with it the circle's speed):
    # the tests above all read params.period, so a wrong default passed
    # them. design.md section 4, typed here: centre (0.50, -0.15, 0.65) m,
    # radius 0.10 m, YZ plane, p_d = c + r (0, cos phi, sin phi), phi(0) =
    # 0 increasing, period 4 s, and the phase rate ramps in over 0.5 s by a
    # smoothstep. The smoothstep averages 1/2, so from the end of the ramp
    # on phi = omega (t - 0.25 s): a quarter turn at t = 1.25 s puts the
    # point at the top of the circle, (0.50, -0.15, 0.75).
    omega = 2 * np.pi / 4.0
    centre, radius = np.array([0.50, -0.15, 0.65]), 0.10
    system = circle()
    for t in (0.5, 1.25, 2.25, 3.0, 4.25):
        phi = omega * (t - 0.25)
        y = system.output(t, [], [])
        np.testing.assert_allclose(
            y[0:3], centre + radius * np.array([0.0, np.cos(phi),
                                                np.sin(phi)]),
            rtol=0, atol=1e-14, err_msg=f"p_d at t = {t}")
        np.testing.assert_allclose(
            y[3:6], radius * omega * np.array([0.0, -np.sin(phi),
                                               np.cos(phi)]),
            rtol=0, atol=1e-14, err_msg=f"dp_d at t = {t}")
    np.testing.assert_allclose(circle().output(1.25, [], [])[0:3],
                               [0.50, -0.15, 0.75], rtol=0, atol=1e-14)


def test_paper_circle_fits_the_workspace():
    # circle(robot=...) checks that every point of the circle is in reach
    # (it raises otherwise); the paper's circle must pass that check, and
    # the check must be live and cover the whole circle. Reach worked out
    # by hand from design.md's DH lengths: the wrist centre (x, y, z) is
    # reachable while x^2 + y^2 - d3^2 + (z - d1)^2 <= (a2 + hypot(a3,
    # d4))^2. For the paper's circle moved along the wall normal to x = X,
    # the farthest point (half a turn from the start point, not the start)
    # is out of reach when X > x_limit below, about 0.84 m.
    d1, a2, a3, d3, d4 = 0.67183, 0.4318, 0.0203, 0.15005, 0.4318
    centre, radius = np.array([0.50, -0.15, 0.65]), 0.10
    far_yz = np.hypot(centre[1], centre[2] - d1) + radius
    x_limit = np.sqrt((a2 + np.hypot(a3, d4)) ** 2 + d3 ** 2 - far_yz ** 2)
    assert 0.83 < x_limit < 0.85

    def moved(x):
        return (x, centre[1], centre[2])

    circle(robot=PUMA560)                     # the paper's circle fits
    circle(robot=PUMA560, centre=moved(x_limit - 0.005))
    with pytest.raises(ValueError, match="leaves the workspace"):
        circle(robot=PUMA560, centre=moved(x_limit + 0.005))
    # Without a robot there is nothing to check against.
    circle(centre=moved(x_limit + 0.005))


@pytest.mark.parametrize("overrides, substrings", [
    (dict(radius=0.0), ["ref_radius", "> 0", "0.0"]),
    (dict(radius=-0.1), ["ref_radius", "> 0", "-0.1"]),
    (dict(radius=np.nan), ["ref_radius", "finite", "nan"]),
    (dict(period=0.0), ["ref_period", "> 0", "0.0"]),
    (dict(ramp_time=-0.5), ["ref_ramp_time", ">= 0", "-0.5"]),
    (dict(force=-200.0), ["ref_force", ">= 0", "-200.0"]),
    (dict(centre=(0.5, 0.1)), ["ref_centre", "3 numbers", "(2,)"]),
    (dict(centre=(0.5, np.nan, 0.6)), ["ref_centre", "finite"]),
    (dict(plane="ab"), ["ref_plane", "one of", "'yz'", "'ab'"]),
    (dict(direction=0), ["ref_direction", "one of", "1, -1", "0"]),
    (dict(direction=2), ["ref_direction", "one of", "2"]),
    (dict(robot=PUMA560, radius=2.0),
     ["ref_radius", "2.0", "leaves the workspace", "out of reach"]),
    (dict(robot=PUMA560, centre=(0.0, 0.0, 0.67), radius=0.05),
     ["ref_centre", "leaves the workspace", "out of reach"]),
])
def test_bad_parameters_raise_value_error(overrides, substrings):
    with pytest.raises(ValueError) as error:
        circle(**overrides)
    for text in substrings:
        assert text in str(error.value)
