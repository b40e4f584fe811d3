"""Reference shaping + IKM (design.md §6) and IDM (§7)."""

import math

import control as ct
import numpy as np
import pytest

from flexforce.blocks.force_pi import (ForcePIParams, force_pi,
                                       force_pi_output)
from flexforce.blocks.idm import IDMParams, idm, idm_output
from flexforce.blocks.ikm import IKMParams, check_path, ikm, ikm_output
from flexforce.blocks.plant import JOINT_STIFFNESS, static_motor_angles
from flexforce.blocks.reference import (CircleParams, circle, circle_output,
                                        circle_points)
from flexforce.blocks.robot import (PUMA560, inverse_dynamics,
                                    inverse_kinematics, jacobian_condition,
                                    wrist_jacobian, wrist_position)

NO_STATE = np.zeros(0)
CIRCLE = CircleParams()          # the paper's circle, 0.5 s ramp
NORMAL = np.array([1.0, 0.0, 0.0])


def circle_at(t):
    return circle_output(float(t), NO_STATE, NO_STATE, CIRCLE.pack())


def smooth_dx(t, k, amplitude=0.01, rate=40.0, phase=0.3):
    """An analytic dx(t) = A (1 + sin(a t + phase)) and its k-th derivative."""
    value = amplitude * rate ** k * math.sin(rate * t + phase
                                             + k * math.pi / 2)
    return value + (amplitude if k == 0 else 0.0)


def central_weights(order, half_width):
    """Central finite-difference weights for the `order`-th derivative."""
    offsets = np.arange(-half_width, half_width + 1)
    vandermonde = np.vander(offsets, increasing=True).T.astype(float)
    rhs = np.zeros(offsets.size)
    rhs[order] = math.factorial(order)
    return offsets, np.linalg.solve(vandermonde, rhs)


def five_point_derivative(y, dt):
    """Fourth-order central difference along the last axis (interior)."""
    return (y[..., :-4] - 8 * y[..., 1:-3] + 8 * y[..., 3:-1]
            - y[..., 4:]) / (12 * dt)


def assert_derivative(logged, lower, dt, name, rtol, skip=0):
    """logged == d/dt lower on the grid, relative to logged's largest value."""
    numeric = five_point_derivative(lower, dt)[..., skip:]
    logged = logged[..., 2:-2][..., skip:]
    scale = np.max(np.abs(logged))
    np.testing.assert_allclose(numeric, logged, rtol=0, atol=rtol * scale,
                               err_msg=name)


# --------------------------------------------------------------------------
# IKM
# --------------------------------------------------------------------------

@pytest.mark.parametrize("t0", [0.1, 0.25, 0.4, 0.8, 1.5])
def test_ikm_jets_match_inverse_kinematics_along_path(t0):
    # x_cd(t) = circle(t) + dx(t) n, with the ramp (t < 0.5) and at full
    # speed; the reference is the closed-form IK differentiated numerically
    # in time with an 8th-order stencil (step 2 ms: truncation and
    # rounding both near 1e-7 of q''''; the stencil stays clear of the
    # ramp's end at 0.5 s, where p_d'''' jumps).
    u = np.concatenate([circle_at(t0)[:15],
                        [smooth_dx(t0, k) for k in range(5)]])
    y = ikm_output(t0, NO_STATE, u, IKMParams().pack())
    target = u[0:3] + u[15] * NORMAL
    np.testing.assert_allclose(wrist_position(y[0:3]), target, rtol=0,
                               atol=1e-12)
    step = 2e-3
    for order in range(1, 5):
        offsets, weights = central_weights(order, 4)
        path = np.array([circle_at(t0 + j * step)[:3]
                         + smooth_dx(t0 + j * step, 0) * NORMAL
                         for j in offsets])
        numeric = weights @ inverse_kinematics(path) / step ** order
        jet = y[3 * order:3 * order + 3]
        np.testing.assert_allclose(jet, numeric, rtol=0,
                                   atol=1e-5 * np.max(np.abs(jet)),
                                   err_msg=f"derivative {order}")


def test_ikm_at_rest_and_along_another_normal():
    normal = np.array([0.0, 0.6, 0.8])
    point = np.array([0.45, -0.2, 0.6])
    u = np.zeros(20)
    u[0:3] = point
    u[15] = 0.013
    y = ikm_output(0.0, NO_STATE, u, IKMParams(normal=normal).pack())
    np.testing.assert_allclose(
        y[0:3], inverse_kinematics(point + 0.013 * normal), atol=1e-14)
    assert np.array_equal(y[3:], np.zeros(12))


def test_ikm_unreachable_point_gives_nan_in_kernel():
    u = np.zeros(20)
    u[0:3] = (1.5, 0.0, 0.65)
    y = ikm_output(0.0, NO_STATE, u, IKMParams().pack())
    assert np.all(np.isnan(y))


def test_ikm_branches_follow_params():
    point = np.array([0.5, -0.1, 0.6])
    u = np.zeros(20)
    u[0:3] = point
    for right in (True, False):
        for elbow_up in (True, False):
            y = ikm_output(0.0, NO_STATE, u, IKMParams(
                right=right, elbow_up=elbow_up).pack())
            np.testing.assert_allclose(
                y[0:3], inverse_kinematics(point, PUMA560, right, elbow_up),
                atol=1e-14)


def test_path_check_of_the_paper_circle():
    # design.md §4: along the circle the condition number stays in
    # [2.05, 2.30].
    path = circle_points(CIRCLE)
    condition = jacobian_condition(inverse_kinematics(path))
    assert 2.05 <= condition.min() and condition.max() <= 2.30
    assert check_path(IKMParams(), path, (0.0, 0.0)) == pytest.approx(
        condition.max(), rel=1e-12)
    block = ikm(path=path)
    assert block.ninputs == 20 and block.noutputs == 15
    assert block.nstates == 0 and block.feedthrough


@pytest.mark.parametrize("path, overrides, message", [
    (circle_points(CircleParams(centre=(1.2, -0.15, 0.65))), {},
     "out of reach"),
    (circle_points(CIRCLE), {"max_condition": 2.2}, "ikm_max_condition"),
    ([[0.0, -0.15005, 0.67183 + 0.8640]], {"penetration_range": (0, 0)},
     "singularity"),
    (circle_points(CircleParams(centre=(-0.5, 0.0, 0.65), plane="xy")), {},
     "branch cut"),
])
def test_path_check_rejects_bad_paths(path, overrides, message):
    with pytest.raises(ValueError, match=message) as error:
        ikm(path=path, **overrides)
    assert "path point" in str(error.value) or "the point" in str(
        error.value)


def test_path_check_covers_the_penetration_range():
    # The circle moved out to x = 0.80 m is fine for dx <= 0, but pushed
    # further along n the arm nears its stretched-out singularity.
    path = circle_points(CircleParams(centre=(0.80, -0.15, 0.65)))
    ikm(path=path, penetration_range=(-0.05, 0.0))
    with pytest.raises(ValueError, match=r"dx = \+0\.0\d+ m.*singularity"):
        ikm(path=path, penetration_range=(-0.05, 0.05))


@pytest.mark.parametrize("overrides, key", [
    ({"max_condition": 0.5}, "ikm_max_condition"),
    ({"normal": (0, 0, 0)}, "ikm_normal"),
    ({"normal": (1, 0)}, "ikm_normal"),
    ({"robot": "puma"}, "ikm_robot"),
    ({"right": "yes"}, "ikm_right"),
    ({"elbow_up": None}, "ikm_elbow_up"),
    ({"path": [0.5, 0.0, 0.6]}, "path"),
    ({"path": [[0.5, 0.0, 0.6], [0.5, np.nan, 0.6]]},
     r"path: must be finite, got \[0\.5 +nan 0\.6\] at path point 1"),
    ({"path": circle_points(), "penetration_range": (0.05, -0.05)},
     "penetration_range"),
    ({"path": circle_points(), "penetration_range": 0.05},
     "penetration_range"),
])
def test_ikm_bad_input_names_the_parameter(overrides, key):
    with pytest.raises(ValueError, match=key):
        ikm(**overrides)


# --------------------------------------------------------------------------
# IDM
# --------------------------------------------------------------------------

def test_idm_at_rest_is_the_static_equilibrium():
    # theta_d = q + K^-1 (G(q) + J^T n F_d), computed by the plant's
    # static_motor_angles with f = F_d n; with a general normal too.
    q = inverse_kinematics(circle_points(CIRCLE)[[0, 90, 200]])
    for normal in (NORMAL, np.array([0.0, -0.6, 0.8])):
        params = IDMParams(normal=normal).pack()
        for pose in q:
            u = np.concatenate([pose, np.zeros(12), [200.0]])
            y = idm_output(0.0, NO_STATE, u, params)
            np.testing.assert_allclose(
                y[0:3], static_motor_angles(pose, 200.0 * normal),
                rtol=0, atol=1e-15)
            assert np.array_equal(y[3:9], np.zeros(6))


def test_idm_bracket_matches_inverse_dynamics():
    rng = np.random.default_rng(3)
    q, dq, ddq = rng.normal(size=(3, 3))
    u = np.concatenate([q, dq, ddq, rng.normal(size=6), [150.0]])
    y = idm_output(0.0, NO_STATE, u, IDMParams().pack())
    bracket = (inverse_dynamics(q, dq, ddq)
               + 150.0 * wrist_jacobian(q).T @ NORMAL)
    np.testing.assert_allclose(y[0:3], q + bracket / JOINT_STIFFNESS,
                               rtol=1e-13, atol=0)


# An analytic joint trajectory: the circle's pace plus a fast, small
# component at the dx filter's 150 rad/s, the fastest the loop produces.
_SLOW = (np.array([0.2, 0.1, -0.15]), 1.6, np.array([0.3, 1.1, 2.0]))
_FAST = (np.array([1e-3, -2e-3, 1.5e-3]), 150.0, np.array([0.5, 2.0, 1.0]))
_Q0 = np.array([0.2, 0.93, -3.46])


def _joint_trajectory(t, k):
    t = np.asarray(t, dtype=float)[..., None]
    out = _Q0 * (k == 0) + 0.0 * t
    for amplitude, rate, phase in (_SLOW, _FAST):
        out = out + amplitude * rate ** k * np.sin(rate * t + phase
                                                   + k * math.pi / 2)
    return out


def _bracket_derivatives(t0, force, step=1e-3):
    """b' and b'' along the trajectory by a 12th-order time stencil."""
    results = []
    for order in (1, 2):
        offsets, weights = central_weights(order, 6)
        t = t0 + offsets * step
        q = _joint_trajectory(t, 0)
        bracket = (inverse_dynamics(q, _joint_trajectory(t, 1),
                                    _joint_trajectory(t, 2))
                   + force * wrist_jacobian(q)[..., 0, :])
        results.append(weights @ bracket / step ** order)
    return results


def _stencil_errors(stencil_step, times=(0.01, 0.05, 0.12, 0.2)):
    params = IDMParams(stencil_step=stencil_step).pack()
    stiffness = np.asarray(JOINT_STIFFNESS)
    errors = np.zeros(2)
    scales = np.zeros(2)
    for t0 in times:
        u = np.concatenate([_joint_trajectory(t0, k) for k in range(5)]
                           + [[200.0]])
        y = idm_output(t0, NO_STATE, u, params)
        for i, reference in enumerate(_bracket_derivatives(t0, 200.0)):
            kernel = (y[3 + 3 * i:6 + 3 * i] - u[3 + 3 * i:6 + 3 * i]) \
                * stiffness
            errors[i] = max(errors[i], np.max(np.abs(kernel - reference)))
            scales[i] = max(scales[i], np.max(np.abs(reference)))
    return errors / scales


def test_idm_stencil_error_is_second_order_and_small():
    # Reference: the bracket evaluated on the exact trajectory (public
    # inverse_dynamics and wrist_jacobian) differentiated in time with a
    # 12th-order stencil, independent of the kernel's Taylor-series stencil.
    default = _stencil_errors(IDMParams().stencil_step)
    coarse = _stencil_errors(1e-3)
    assert np.all(default < 1e-5), default
    # O(h^2): ten times the step, a hundred times the error.
    assert np.all((coarse / default > 50) & (coarse / default < 200)), (
        coarse / default)


@pytest.mark.parametrize("overrides, key", [
    ({"joint_stiffness": -1.0}, "idm_joint_stiffness"),
    ({"joint_stiffness": (1e5, 1e5)}, "idm_joint_stiffness"),
    ({"stencil_step": 0.0}, "idm_stencil_step"),
    ({"gravity": (0.0, -9.81)}, "idm_gravity"),
    ({"normal": (0.0, 0.0, 0.0)}, "idm_normal"),
    ({"robot": None}, "idm_robot"),
])
def test_idm_bad_input_names_the_parameter(overrides, key):
    with pytest.raises(ValueError, match=key):
        idm(**overrides)


# --------------------------------------------------------------------------
# Along a simulated reference
# --------------------------------------------------------------------------

DT = 2e-4


@pytest.fixture(scope="module")
def simulated_reference():
    """The circle with its ramp plus the force PI's response to a force
    error of 50 N (F = 150 N against F_d = 200 N from rest), 0.3 s."""
    t = np.arange(0.0, 0.3 + DT / 2, DT)
    u = np.vstack([np.full(t.shape, 150.0), np.full(t.shape, 200.0)])
    dx = ct.input_output_response(
        force_pi(), t, u, 0.0,
        solve_ivp_kwargs=dict(method="DOP853", rtol=1e-10,
                              atol=1e-12)).outputs
    ikm_params, idm_params = IKMParams().pack(), IDMParams().pack()
    q = np.empty((t.size, 15))
    theta = np.empty((t.size, 9))
    for i, time in enumerate(t):
        reference = circle_at(time)
        q[i] = ikm_output(time, NO_STATE,
                          np.concatenate([reference[:15], dx[:, i]]),
                          ikm_params)
        theta[i] = idm_output(time, NO_STATE,
                              np.concatenate([q[i], reference[15:16]]),
                              idm_params)
    return t, dx, q.T.reshape(5, 3, -1), theta.T.reshape(3, 3, -1)


def test_ikm_outputs_are_derivatives_along_simulated_reference(
        simulated_reference):
    # Grid 0.2 ms, 4th-order differences: truncation about
    # (DT w_f)^4 / 30 ~ 3e-8 times the growth of the 150 rad/s transient's
    # higher derivatives (a few tens); the first samples after the jump of
    # dx_d4 at t = 0 are skipped.
    t, dx, q, theta = simulated_reference
    for order in range(1, 5):
        assert_derivative(q[order], q[order - 1], DT, f"q_d^({order})",
                          rtol=1e-5, skip=10)


def test_idm_outputs_are_derivatives_along_simulated_reference(
        simulated_reference):
    # theta_d - q_d = K^-1 b is what the IDM differentiates itself.
    t, dx, q, theta = simulated_reference
    bracket = theta - q[:3]
    for order in (1, 2):
        assert_derivative(bracket[order], bracket[order - 1], DT,
                          f"K^-1 b^({order})", rtol=1e-5, skip=10)
        assert_derivative(theta[order], theta[order - 1], DT,
                          f"theta_d^({order})", rtol=1e-5, skip=10)


def test_wired_diagram_matches_the_kernels(simulated_reference):
    # Reference, force PI, IKM and IDM wired by signal names; F and F_ff
    # (= F_d here) enter from outside.
    t, dx, q, theta = simulated_reference
    blocks = [circle(), force_pi(), ikm(path=circle_points()), idm()]
    outputs = [f"{block.name}.{label}" for block in blocks[1:]
               for label in block.output_labels]
    diagram = ct.interconnect(blocks, inplist=["force.F", "idm.F_ff"],
                              inputs=["F", "F_ff"], outlist=outputs)
    assert diagram.nstates == 5
    rng = np.random.default_rng(7)
    state = np.concatenate([[rng.uniform(0, 5)], rng.normal(size=4)
                            * [1e-2, 1e-1, 10.0, 1e3]])
    time = 0.21
    y = diagram.output(time, state, [150.0, 200.0])
    reference = circle_at(time)
    dx_out = force_pi_output(time, state, np.array([150.0, 200.0]),
                             ForcePIParams().pack())
    np.testing.assert_allclose(y[0:5], dx_out, rtol=1e-14)
    expected_q = ikm_output(time, NO_STATE,
                            np.concatenate([reference[:15], dx_out]),
                            IKMParams().pack())
    np.testing.assert_allclose(y[5:20], expected_q, rtol=1e-14)
    np.testing.assert_allclose(
        y[20:29], idm_output(time, NO_STATE,
                             np.concatenate([expected_q, [200.0]]),
                             IDMParams().pack()), rtol=1e-14)
