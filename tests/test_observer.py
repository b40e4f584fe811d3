"""Tests of the high-gain observer (design.md section 8).

References: the plant kernel (the observer must reproduce the true state
derivative when it starts at the true state), python-control's numerical
linearisation (the poles of the error dynamics' linear part are G times
the K_G poles; the whole error dynamics add the joint springs through
Psi, whose effect has a closed form at rest), and
simulations of the open-loop plant feeding the observer.
"""

import control as ct
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexforce.blocks.observer import (ObserverParams, high_gain_observer,
                                       observer_initial_state,
                                       observer_update)
from flexforce.blocks.params import signals
from flexforce.blocks.plant import (PlantParams, flexible_joint_plant,
                                    plant_update, static_motor_angles)
from flexforce.blocks.robot import (PUMA560, forward_dynamics, gravity,
                                    inverse_kinematics, wrist_jacobian)

PLANT = PlantParams(payload_mass=0.0)
# A pose on the task's wall (x = 0.5 m), right-handed, elbow up.
Q0 = inverse_kinematics(np.array([0.5, -0.05, 0.65]))
FORCE = np.array([100.0, 0.0, 0.0])
THETA0 = static_motor_angles(Q0, FORCE, PLANT)
HOLD_TORQUE = PLANT.joint_stiffness * (THETA0 - Q0)
WOBBLE = np.array([20.0, 20.0, 5.0])       # N m, on top of the holding torque
WOBBLE_RATE = 2 * np.pi * 5.0              # rad/s
HORIZON = 0.1                              # s
TOLERANCE = 1e-4                           # rad


def torque_profile(t):
    """Holding torque plus a smooth (1 - cos) wobble, shape (3, ...)."""
    t = np.asarray(t, dtype=float)
    return (HOLD_TORQUE[:, None] + WOBBLE[:, None]
            * (1 - np.cos(WOBBLE_RATE * np.atleast_1d(t)))).reshape(
                (3,) + t.shape)


def plant_state0():
    return np.concatenate([Q0, np.zeros(3), THETA0, np.zeros(3)])


def settling_time(t, error, tolerance=TOLERANCE):
    """First time after which every entry of `error` (n, T) stays small."""
    outside = np.nonzero(np.max(np.abs(error), axis=0) >= tolerance)[0]
    if outside.size == 0:
        return t[0]
    if outside[-1] == t.size - 1:
        return np.inf
    return t[outside[-1] + 1]


def simulate_kernels(observer_params, q_error, horizon=HORIZON):
    """Plant and observer in one solve_ivp, calling the kernels directly.

    Returns the times and the errors ``q_hat - q`` and ``dq_hat - dq``.
    """
    plant_vector, observer_vector = PLANT.pack(), observer_params.pack()

    def rhs(t, x):
        tau = torque_profile(t)
        dx_plant = plant_update(t, x[:12], np.concatenate([tau, FORCE]),
                                plant_vector)
        measured = np.concatenate([x[6:12], tau, FORCE])
        return np.concatenate([dx_plant, observer_update(
            t, x[12:], measured, observer_vector)])

    x0 = np.concatenate([plant_state0(), observer_initial_state(
        THETA0, np.zeros(3), Q0 + q_error, params=observer_params)])
    solution = solve_ivp(rhs, (0.0, horizon), x0, method="LSODA",
                         rtol=1e-8, atol=1e-11, dense_output=True)
    assert solution.success, solution.message
    t = np.linspace(0.0, horizon, 20001)
    x = solution.sol(t)
    return t, x[15:18] - x[0:3], x[18:21] - x[3:6]


# ---------------------------------------------------------------- params

def test_default_gains_are_the_expanded_triple_pole():
    params = ObserverParams()
    # (s + 50)^3 = s^3 + 150 s^2 + 7500 s + 125000
    np.testing.assert_allclose(params.coefficients, [150, 7500, 125000])
    assert params.gain == 20.0
    assert params.speed_bound == 5.0 and params.deflection_bound == 0.02
    assert params.saturate is True
    np.testing.assert_array_equal(params.joint_stiffness,
                                  PLANT.joint_stiffness)
    np.testing.assert_array_equal(params.motor_inertia, PLANT.motor_inertia)
    assert params.robot is PUMA560
    assert {"obs_gain", "obs_poles", "obs_speed_bound",
            "obs_deflection_bound", "obs_saturate", "obs_robot",
            "obs_joint_stiffness", "obs_motor_inertia",
            "obs_gravity"} == set(params.flat())


def test_complex_pair_gives_real_coefficients():
    # (s + 3)(s^2 + 2 s + 5) = s^3 + 5 s^2 + 11 s + 15
    params = ObserverParams(poles=(-3, -1 + 2j, -1 - 2j))
    np.testing.assert_allclose(params.coefficients, [5, 11, 15])
    packed = params.pack()[ObserverParams.layout.slice("poles")]
    np.testing.assert_allclose(packed, [5, 11, 15])


def test_params_follow_the_flat_dict():
    params = ObserverParams().updated({"obs_gain": 30.0,
                                       "obs_poles": (-10, -20, -30),
                                       "stc_beta": 1.0})
    packed = params.pack()
    assert packed[ObserverParams.layout.slice("gain")][0] == 30.0
    # (s + 10)(s + 20)(s + 30)
    np.testing.assert_allclose(packed[ObserverParams.layout.slice("poles")],
                               [60, 1100, 6000])


@pytest.mark.parametrize("overrides, key", [
    (dict(gain=0.5), "obs_gain"),
    (dict(gain=float("nan")), "obs_gain"),
    (dict(gain=-20), "obs_gain"),
    (dict(poles=(1.0, -2.0, -3.0)), "obs_poles"),
    (dict(poles=(0.0, -2.0, -3.0)), "obs_poles"),
    (dict(poles=(-1.0, 2j, -2j)), "obs_poles"),
    (dict(poles=(-1.0, 1 + 2j, 1 - 2j)), "obs_poles"),
    (dict(poles=(-1.0, -1 + 2j, -2.0)), "obs_poles"),
    (dict(poles=(-1 + 2j, -1 + 2j, -1 - 2j)), "obs_poles"),
    (dict(poles=(-1.0, -2.0)), "obs_poles"),
    (dict(poles=(-1.0, float("nan"), -2.0)), "obs_poles"),
    (dict(poles="fast"), "obs_poles"),
    (dict(speed_bound=0.0), "obs_speed_bound"),
    (dict(speed_bound=-5.0), "obs_speed_bound"),
    (dict(deflection_bound=0.0), "obs_deflection_bound"),
    (dict(deflection_bound=float("nan")), "obs_deflection_bound"),
    (dict(saturate="yes"), "obs_saturate"),
    (dict(joint_stiffness=(7e5, -1.0, 2e5)), "obs_joint_stiffness"),
    (dict(motor_inertia=0.0), "obs_motor_inertia"),
    (dict(gravity=(0.0, float("nan"), -9.81)), "obs_gravity"),
    (dict(robot="PUMA 560"), "obs_robot"),
])
def test_bad_parameters_are_rejected(overrides, key):
    with pytest.raises(ValueError, match=key):
        ObserverParams(**overrides)
    with pytest.raises(ValueError, match=key):
        high_gain_observer(**overrides)


@pytest.mark.parametrize("arguments, key", [
    (dict(theta=[0.0, 0.0], dtheta=np.zeros(3)), "theta"),
    (dict(theta=np.zeros(3), dtheta=[0.0, np.nan, 0.0]), "dtheta"),
    (dict(theta=np.zeros(3), dtheta=np.zeros(3), q_guess="q"), "q_guess"),
    (dict(theta=np.zeros(3), dtheta=np.zeros(3), dq_guess=np.zeros(4)),
     "dq_guess"),
    (dict(theta=np.zeros(3), dtheta=np.zeros(3), params={"obs_gain": 20}),
     "params"),
])
def test_bad_initial_state_arguments_are_rejected(arguments, key):
    with pytest.raises(ValueError, match=key):
        observer_initial_state(**arguments)


# --------------------------------------------------------------- kernels

def test_factory_signals():
    observer = high_gain_observer()
    assert observer.input_labels == (signals("theta") + signals("dtheta")
                                     + signals("tau") + signals("f"))
    assert observer.output_labels == signals("q_hat") + signals("dq_hat")
    assert observer.nstates == 9
    assert observer.feedthrough is False
    x0 = observer_initial_state([0.1, 0.2, 0.3], [1.0, -2.0, 0.5],
                                dq_guess=[0.0, 0.1, 0.2])
    np.testing.assert_allclose(x0[0:3], PLANT.motor_inertia
                               / PLANT.joint_stiffness * [1.0, -2.0, 0.5])
    np.testing.assert_allclose(x0[3:6], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(x0[6:9], [0.0, 0.1, 0.2])
    y = observer.output(0.0, x0, np.zeros(12))
    np.testing.assert_allclose(y, x0[3:9])


def test_at_the_true_state_the_observer_moves_with_the_plant():
    """zhat = z gives zhat' = z': checks z1' = z2 - y1 + K^-1 tau, Psi and
    the sign of J^T f against the plant's own equations."""
    rng = np.random.default_rng(3)
    plant_vector, observer_vector = PLANT.pack(), ObserverParams().pack()
    scale = PLANT.motor_inertia / PLANT.joint_stiffness
    for _ in range(5):
        q = Q0 + rng.uniform(-0.3, 0.3, 3)
        dq = rng.uniform(-1.5, 1.5, 3)
        theta = q + rng.uniform(-5e-3, 5e-3, 3)
        dtheta = dq + rng.uniform(-0.5, 0.5, 3)
        tau = rng.uniform(-100, 100, 3)
        force = rng.uniform(-200, 200, 3)
        dx = plant_update(0.0, np.concatenate([q, dq, theta, dtheta]),
                          np.concatenate([tau, force]), plant_vector)
        dz = observer_update(
            0.0, np.concatenate([scale * dtheta, q, dq]),
            np.concatenate([theta, dtheta, tau, force]), observer_vector)
        np.testing.assert_allclose(dz[0:3], scale * dx[9:12], rtol=1e-10,
                                   atol=1e-14)
        np.testing.assert_allclose(dz[3:6], dx[0:3], rtol=1e-12)
        np.testing.assert_allclose(dz[6:9], dx[3:6], rtol=1e-9, atol=1e-9)


def _psi(q, dq, theta, force, robot=PUMA560):
    """Psi of eq. 12 from the public batched robot functions."""
    torque = (PLANT.joint_stiffness * (theta - q)
              - wrist_jacobian(q, robot).T @ force)
    return forward_dynamics(q, dq, torque, robot)


def test_saturations_feed_the_clipped_estimates_to_the_model():
    params = ObserverParams()
    observer_vector = params.pack()
    scale = PLANT.motor_inertia / PLANT.joint_stiffness
    theta, dtheta = THETA0, np.array([0.2, -0.1, 0.3])
    u = np.concatenate([theta, dtheta, HOLD_TORQUE, FORCE])
    # Zero innovation, so dz3 is Psi alone.
    for deflection, dq_hat in (
            (np.array([0.03, -0.04, 0.0]), np.array([3.0, 0.0, -4.0]) * 2),
            (np.array([0.01, 0.0, 0.0]), np.array([0.0, 6.0, 0.0])),
            (np.array([0.0, 0.05, 0.0]), np.array([1.0, 1.0, 1.0]))):
        x = np.concatenate([scale * dtheta, theta - deflection, dq_hat])
        size, speed = np.linalg.norm(deflection), np.linalg.norm(dq_hat)
        clipped_deflection = deflection * min(1.0, 0.02 / size)
        clipped_speed = dq_hat * min(1.0, 5.0 / speed)
        expected = _psi(theta - clipped_deflection, clipped_speed, theta,
                        FORCE)
        dz = observer_update(0.0, x, u, observer_vector)
        np.testing.assert_allclose(dz[6:9], expected, rtol=1e-9)
        # Only Psi sees the clipped estimates: A zhat, the chain
        # z1' = z2 - y1 + K^-1 tau and z2' = z3, keeps the raw ones.
        np.testing.assert_allclose(
            dz[0:3], -deflection + HOLD_TORQUE / PLANT.joint_stiffness,
            rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(dz[3:6], dq_hat, rtol=1e-12)
        raw = observer_update(0.0, x, u, ObserverParams(
            saturate=False).pack())[6:9]
        np.testing.assert_allclose(
            raw, _psi(theta - deflection, dq_hat, theta, FORCE), rtol=1e-9)
    # Zero deflection and zero speed: inside the balls, no 0/0.
    x = np.concatenate([scale * dtheta, theta, np.zeros(3)])
    dz = observer_update(0.0, x, u, observer_vector)
    assert np.all(np.isfinite(dz))
    np.testing.assert_allclose(dz[6:9], _psi(theta, np.zeros(3), theta,
                                             FORCE), rtol=1e-9)


def _linear_error_matrix(gain, poles):
    """python-control's linearisation of the observer minus the Jacobian
    of Psi: what is left is the linear error dynamics A - Gamma K_G C."""
    observer = high_gain_observer(gain=gain, poles=poles)
    dq = np.array([0.3, -0.2, 0.4])
    theta = THETA0 + 1e-3
    dtheta = np.array([0.5, -0.1, 0.2])
    x0 = observer_initial_state(theta, dtheta, Q0, dq)
    u0 = np.concatenate([theta, dtheta, HOLD_TORQUE, FORCE])
    full = ct.linearize(observer, x0, u0, eps=1e-7).A
    psi_jacobian = np.zeros((3, 6))
    step = 1e-6
    for j in range(6):
        bump = np.zeros(6)
        bump[j] = step
        plus = _psi(Q0 + bump[:3], dq + bump[3:], theta, FORCE)
        minus = _psi(Q0 - bump[:3], dq - bump[3:], theta, FORCE)
        psi_jacobian[:, j] = (plus - minus) / (2 * step)
    linear = full.copy()
    linear[6:9, 3:9] -= psi_jacobian
    return linear, np.max(np.abs(psi_jacobian))


def _joint_blocks(linear, psi_scale):
    """The 3x3 error matrix of each joint, after checking that the joints
    do not couple (Psi couples them; what is left of it is the forward
    difference error of the linearisation)."""
    blocks = []
    for joint in range(3):
        rows = [joint, joint + 3, joint + 6]
        others = np.delete(linear[rows], rows, axis=1)
        assert np.max(np.abs(others)) < 1e-6 * psi_scale
        blocks.append(linear[np.ix_(rows, rows)])
    return blocks


def test_linear_error_poles_are_gain_times_poles():
    gain, poles = 4.0, np.array([-30.0, -40 + 25j, -40 - 25j])
    expected = gain * poles
    for block in _joint_blocks(*_linear_error_matrix(gain, poles)):
        found = np.linalg.eigvals(block)
        nearest = [np.min(np.abs(found - pole)) for pole in expected]
        np.testing.assert_allclose(nearest, 0.0, atol=1e-5 * 160)


def test_default_error_polynomial_is_the_scaled_triple_pole():
    # A triple root is ill-conditioned; compare the polynomial instead.
    expected = np.poly(np.full(3, -1000.0))      # (s + 1000)^3
    for block in _joint_blocks(*_linear_error_matrix(20.0, -50.0)):
        np.testing.assert_allclose(np.poly(block), expected, rtol=1e-6)


def test_error_poles_at_rest_include_the_joint_springs():
    """The whole linear error dynamics, Psi's Jacobian included.

    At rest (dq = 0) in static contact, Psi's Jacobian in z2 is the
    plant's own link stiffness block S = d q'' / d q (about -M^-1 K) and
    in z3 zero. Every other block of the error matrix is a multiple of
    I, so in the eigenvectors of -S (eigenvalues w^2) it splits into one
    3x3 block per mode, with characteristic polynomial
    ``s^3 + G k1 s^2 + (G^2 k2 + w^2) s + G^3 k3 + G k1 w^2``. Reference:
    python-control's linearisations of the plant and of the observer.
    """
    gain, coefficients = 20.0, ObserverParams().coefficients
    plant = flexible_joint_plant(PLANT)
    plant_jacobian = ct.linearize(
        plant, plant_state0(), np.concatenate([HOLD_TORQUE, FORCE]),
        eps=1e-7).A
    assert np.max(np.abs(plant_jacobian[3:6, 3:6])) < 1e-6
    stiffness = -plant_jacobian[3:6, 0:3]
    k1, k2, k3 = coefficients
    expected = np.concatenate([np.roots(
        [1.0, gain * k1, gain ** 2 * k2 + w2, gain ** 3 * k3
         + gain * k1 * w2]) for w2 in np.linalg.eigvals(stiffness).real])
    observer = high_gain_observer(gain=gain)
    error_matrix = ct.linearize(
        observer, observer_initial_state(THETA0, np.zeros(3), Q0),
        np.concatenate([THETA0, np.zeros(3), HOLD_TORQUE, FORCE]),
        eps=1e-7).A
    found = np.linalg.eigvals(error_matrix)
    nearest = [np.min(np.abs(found - pole)) for pole in expected]
    np.testing.assert_allclose(nearest, 0.0, atol=1e-4 * np.max(np.abs(
        expected)))
    # The springs (w = 530 to 890 rad/s) are not small beside the gains
    # at G = 20: the slowest error mode decays at about 530 1/s, not at
    # the -1000 rad/s of the K_G roots scaled by G.
    assert -0.6 * gain * 50.0 < found.real.max() < -0.5 * gain * 50.0

# ------------------------------------------------------------ simulation

def test_estimate_converges_in_the_diagram():
    """Open-loop plant and observer wired by signal names."""
    plant = flexible_joint_plant(PLANT)
    observer = high_gain_observer()
    system = ct.interconnect(
        [plant, observer], inputs=signals("tau") + signals("f"),
        outputs=(signals("q") + signals("q_hat") + signals("dq")
                 + signals("dq_hat")),
        ignore_outputs=signals("p") + signals("v"))
    t = np.linspace(0.0, HORIZON, 2001)
    u = np.concatenate([torque_profile(t),
                        np.repeat(FORCE[:, None], t.size, axis=1)])
    x0 = np.concatenate([plant_state0(), observer_initial_state(
        THETA0, np.zeros(3), Q0 + 0.01)])
    response = ct.input_output_response(
        system, t, u, x0, solve_ivp_method="LSODA",
        solve_ivp_kwargs=dict(rtol=1e-8, atol=1e-11))
    error = response.outputs[3:6] - response.outputs[0:3]
    np.testing.assert_allclose(np.abs(error[:, 0]), 0.01)
    assert settling_time(t, error) < HORIZON
    speed_error = response.outputs[9:12] - response.outputs[6:9]
    assert np.max(np.abs(speed_error[:, t > HORIZON / 2])) < 1e-3
    # The plant really moved, so the observer tracked a moving state.
    assert np.max(np.abs(response.outputs[0:3] - Q0[:, None])) > 1e-3


def test_unmodelled_payload_biases_the_estimates_as_the_linear_steady_state():
    """A 2 kg payload the observer's model lacks, the links held at rest.

    The model error is delta = Psi_true - Psi_nominal = -Psi_nominal at
    the true state; the linear error dynamics then settle at ``e1 =
    (G^3 k3 I - G k1 S)^-1 delta``, ``q - q_hat = G k1 e1``, ``dq -
    dq_hat = G^2 k2 e1``, with S = d Psi_nominal / d q from
    python-control's linearisation of the payload-free plant.
    """
    payload_plant = PlantParams(payload_mass=2.0, payload_time=0.0)
    hold = (gravity(Q0, payload=2.0) + wrist_jacobian(Q0).T @ FORCE)
    theta = Q0 + hold / payload_plant.joint_stiffness
    plant_state = np.concatenate([Q0, np.zeros(3), theta, np.zeros(3)])
    plant_input = np.concatenate([hold, FORCE])
    plant_vector = payload_plant.pack()
    np.testing.assert_allclose(plant_update(
        0.0, plant_state, plant_input, plant_vector), 0.0, atol=1e-9)
    params = ObserverParams()
    observer_vector = params.pack()
    measured = np.concatenate([theta, np.zeros(3), hold, FORCE])

    def rhs(t, x):
        return np.concatenate([
            plant_update(t, x[:12], plant_input, plant_vector),
            observer_update(t, x[12:], measured, observer_vector)])

    x0 = np.concatenate([plant_state, observer_initial_state(
        theta, np.zeros(3), Q0, params=params)])
    # The slowest error mode decays at about 530 1/s: e^-26 in 0.05 s.
    solution = solve_ivp(rhs, (0.0, 0.05), x0, method="LSODA", rtol=1e-10,
                         atol=1e-13)
    assert solution.success, solution.message
    end = solution.y[:, -1]
    np.testing.assert_allclose(end[0:6], plant_state[0:6], atol=1e-12)

    delta = -_psi(Q0, np.zeros(3), theta, FORCE)
    stiffness = ct.linearize(flexible_joint_plant(PLANT), plant_state,
                             plant_input, eps=1e-7).A[3:6, 0:3]
    gain = params.gain
    k1, k2, k3 = params.coefficients
    e1 = np.linalg.solve(gain ** 3 * k3 * np.eye(3)
                         - gain * k1 * stiffness, delta)
    np.testing.assert_allclose(Q0 - end[15:18], gain * k1 * e1, rtol=1e-3)
    np.testing.assert_allclose(-end[18:21], gain ** 2 * k2 * e1, rtol=1e-3)


def test_saturations_reduce_the_peaking():
    """A 0.05 rad initial error, beyond N_s = 0.02 rad, so that the
    deflection bound acts; compare the speed estimate's peak error."""
    peaks = {}
    for saturate in (True, False):
        t, q_error, dq_error = simulate_kernels(
            ObserverParams(saturate=saturate), 0.05)
        assert settling_time(t, q_error) < HORIZON
        peaks[saturate] = np.max(np.abs(dq_error))
    assert peaks[True] < 0.9 * peaks[False]
