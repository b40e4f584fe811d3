"""Flexible-joint plant: dynamics, energy, equilibrium, modes, parameters.

References: the independent ``reference_dynamics.ReferenceArm``, energy
balance, the generalised eigenproblem of the undamped joint springs, and
python-control's own ``linearize`` and ``input_output_response``.
"""

import time

import control as ct
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexforce.blocks import robot
from flexforce.blocks.plant import (JOINT_STIFFNESS, MOTOR_INERTIA,
                                    PlantParams, flexible_joint_plant,
                                    plant_energy, plant_output, plant_update,
                                    static_motor_angles)
from flexforce.blocks.reference import CircleParams, circle_points
from flexforce.blocks.robot import PUMA560

from reference_dynamics import (ReferenceArm, plant_energy_reference,
                               spring_mode_frequencies)

WALL_NORMAL = np.array([1.0, 0.0, 0.0])


def centre_pose():
    """The circle centre's pose: right-handed, elbow up (design.md sec. 4)."""
    return robot.inverse_kinematics(CircleParams().centre, right=True,
                                    elbow_up=True)


def disturbed_rest(params, q):
    """Links at rest at `q`, motors 1e-3 rad off their static angles."""
    theta = static_motor_angles(q, params=params) + np.array([1e-3, -1e-3,
                                                              2e-3])
    return np.concatenate([q, np.zeros(3), theta, np.zeros(3)])


def random_states(rng, count):
    q = rng.uniform(-np.pi, np.pi, (count, 3))
    dq = rng.normal(size=(count, 3))
    theta = q + rng.normal(scale=1e-3, size=(count, 3))
    dtheta = dq + rng.normal(scale=0.1, size=(count, 3))
    return np.concatenate([q, dq, theta, dtheta], axis=1)


# -- Signals -----------------------------------------------------------------

def names(signal):
    return [f"{signal}[{i}]" for i in range(3)]


def test_signal_names_follow_the_diagram():
    plant = flexible_joint_plant()
    assert plant.state_labels == (names("q") + names("dq") + names("theta")
                                  + names("dtheta"))
    assert plant.input_labels == names("tau") + names("f")
    assert plant.output_labels == (names("theta") + names("dtheta")
                                   + names("q") + names("dq") + names("p")
                                   + names("v"))


# -- Equations of motion against the reference -------------------------------

@pytest.mark.parametrize("t", [0.0, 2.0, 2.5])
def test_update_matches_reference_equations(rng, t):
    # Damping and friction on, payload (2 kg at 2 s) off at t = 0, on from
    # t = 2 s itself (a fixed step lands on it exactly).
    params = PlantParams(joint_damping=(3.0, 2.0, 1.0),
                         viscous_friction=(0.5, 0.4, 0.3),
                         coulomb_friction=(1.0, 2.0, 0.5))
    packed = params.pack()
    arm = ReferenceArm(PUMA560, payload=2.0 if t >= 2.0 else 0.0)
    stiffness, inertia = np.array(JOINT_STIFFNESS), np.array(MOTOR_INERTIA)
    for x in random_states(rng, 20):
        u = rng.normal(size=6) * np.array([50, 50, 50, 100, 100, 100])
        q, dq, theta, dtheta = x[0:3], x[3:6], x[6:9], x[9:12]
        tau, force = u[0:3], u[3:6]
        dx = plant_update(t, x, u, packed)
        np.testing.assert_array_equal(dx[0:3], dq)
        np.testing.assert_array_equal(dx[6:9], dtheta)
        spring = (stiffness * (theta - q)
                  + params.joint_damping * (dtheta - dq))
        # Links: M ddq + C dq + G = spring - J^T f.
        np.testing.assert_allclose(
            arm.rnea(q, dq, dx[3:6]), spring - arm.jacobian(q).T @ force,
            rtol=1e-9, atol=1e-8)
        friction = (params.viscous_friction * dtheta + params.coulomb_friction
                    * np.tanh(dtheta / params.coulomb_velocity))
        np.testing.assert_allclose(inertia * dx[9:12],
                                   tau - spring - friction, rtol=1e-12,
                                   atol=1e-9)


def test_output_matches_reference_kinematics(rng):
    arm = ReferenceArm(PUMA560)
    packed = PlantParams().pack()
    for x in random_states(rng, 10):
        y = plant_output(0.0, x, np.zeros(6), packed)
        np.testing.assert_array_equal(y[0:6], x[6:12])
        np.testing.assert_array_equal(y[6:12], x[0:6])
        np.testing.assert_allclose(y[12:15], arm.wrist_position(x[0:3]),
                                   atol=1e-13)
        np.testing.assert_allclose(y[15:18], arm.jacobian(x[0:3]) @ x[3:6],
                                   atol=1e-12)


# -- Energy ------------------------------------------------------------------

@pytest.mark.parametrize("t, payload", [(0.0, 0.0), (3.0, 2.0)])
def test_energy_matches_reference_energy(rng, t, payload):
    params = PlantParams(payload_mass=2.0, payload_time=2.0)
    arm = ReferenceArm(PUMA560, payload=payload)
    states = random_states(rng, 10)
    expected = [plant_energy_reference(arm, x, JOINT_STIFFNESS, MOTOR_INERTIA)
                for x in states]
    np.testing.assert_allclose(plant_energy(t, states, params), expected,
                               rtol=1e-10, atol=1e-10)


def test_passive_plant_conserves_energy(record_property):
    # tau = 0, f = 0, gravity on, no damping, no payload: 1 s of free
    # response from a disturbed rest (the arm falls and swings, the joints
    # ring at 130 to 200 Hz).
    params = PlantParams(payload_mass=0.0)
    packed, u = params.pack(), np.zeros(6)
    x0 = disturbed_rest(params, centre_pose())
    start = time.perf_counter()
    solution = solve_ivp(lambda t, x: plant_update(t, x, u, packed),
                         (0.0, 1.0), x0, method="DOP853", rtol=1e-11,
                         atol=1e-13, t_eval=np.linspace(0.0, 1.0, 401))
    elapsed = time.perf_counter() - start
    assert solution.success
    energy = plant_energy(0.0, solution.y.T, params)
    arm = ReferenceArm(PUMA560)
    reference = np.array([plant_energy_reference(arm, x, JOINT_STIFFNESS,
                                                 MOTOR_INERTIA)
                          for x in solution.y.T])
    drift = np.abs(energy - energy[0]).max() / abs(energy[0])
    reference_drift = np.abs(reference - reference[0]).max() / abs(reference[0])
    record_property("energy_drift", drift)
    record_property("reference_energy_drift", reference_drift)
    record_property("solve_ivp_seconds", elapsed)
    print(f"\nenergy drift {drift:.2e} (reference {reference_drift:.2e}), "
          f"E0 = {energy[0]:.4f} J, {solution.nfev} evaluations, "
          f"{elapsed:.1f} s")
    # The run must exchange real energy, or conservation proves nothing.
    link_kinetic = [arm.kinetic_energy(x[0:3], x[3:6]) for x in solution.y.T]
    assert max(link_kinetic) > 0.1 * abs(energy[0])
    assert drift < 1e-7
    assert reference_drift < 1e-7


def dissipation_rate(x, params):
    """Power lost to joint damping and motor friction, W."""
    dq, dtheta = x[3:6], x[9:12]
    return np.sum(params.joint_damping * (dtheta - dq) ** 2
                  + params.viscous_friction * dtheta ** 2
                  + params.coulomb_friction * dtheta
                  * np.tanh(dtheta / params.coulomb_velocity))


@pytest.mark.parametrize("dissipation", [
    dict(joint_damping=20.0),
    dict(joint_damping=(5.0, 10.0, 2.0), viscous_friction=2.0,
         coulomb_friction=1.0),
])
def test_damped_energy_decreases_monotonically(dissipation):
    params = PlantParams(payload_mass=0.0, **dissipation)
    packed, u = params.pack(), np.zeros(6)
    x0 = disturbed_rest(params, centre_pose())
    x0[9:12] = (2.0, -1.0, 3.0)  # spin the motors too, so friction works

    def rhs(t, state):
        # The plant plus the work dissipated so far, as a 13th state.
        return np.append(plant_update(t, state[:12], u, packed),
                         dissipation_rate(state[:12], params))

    solution = solve_ivp(rhs, (0.0, 0.2), np.append(x0, 0.0),
                         method="DOP853", rtol=1e-10, atol=1e-12,
                         t_eval=np.linspace(0.0, 0.2, 2001))
    assert solution.success
    energy = plant_energy(0.0, solution.y[:12].T, params)
    scale = abs(energy[0])
    assert np.all(np.diff(energy) <= 1e-9 * scale)
    assert energy[0] - energy[-1] > 1e-3  # it really dissipates
    # Energy balance: what is lost is exactly the dissipated work.
    np.testing.assert_allclose(energy + solution.y[12], energy[0],
                               rtol=0, atol=1e-7 * scale)


# -- Equilibrium -------------------------------------------------------------

@pytest.mark.parametrize("contact_force", [0.0, 200.0])
def test_static_motor_angles_hold_the_links_at_rest(rng, contact_force):
    params = PlantParams(payload_mass=0.0)
    packed = params.pack()
    arm = ReferenceArm(PUMA560)
    poses = np.vstack([centre_pose(), rng.uniform(-np.pi, np.pi, (10, 3))])
    force = contact_force * WALL_NORMAL
    for q in poses:
        theta = static_motor_angles(q, force, params)
        # theta - q = K^-1 (G + J^T f), from the reference model.
        np.testing.assert_allclose(
            theta - q, (arm.rnea(q, np.zeros(3), np.zeros(3))
                        + arm.jacobian(q).T @ force) / JOINT_STIFFNESS,
            rtol=1e-9, atol=1e-14)
        x = np.concatenate([q, np.zeros(3), theta, np.zeros(3)])
        # The motors supply the spring torque K (theta - q).
        u = np.concatenate([JOINT_STIFFNESS * (theta - q), force])
        np.testing.assert_allclose(plant_update(0.0, x, u, packed), 0.0,
                                   atol=1e-8)


@pytest.mark.parametrize("time", [0.0, 0.5, 1.0])
def test_static_motor_angles_carry_the_payload_from_its_time(time):
    params = PlantParams(payload_mass=2.0, payload_time=0.5)
    q = centre_pose()
    theta = static_motor_angles(q, params=params, time=time)
    x = np.concatenate([q, np.zeros(3), theta, np.zeros(3)])
    u = np.concatenate([JOINT_STIFFNESS * (theta - q), np.zeros(3)])
    np.testing.assert_allclose(plant_update(time, x, u, params.pack()), 0.0,
                               atol=1e-8)
    without = static_motor_angles(q, params=params)
    assert (np.abs(theta - without).max() > 1e-6) == (time >= 0.5)


def test_plant_stays_at_rest_at_equilibrium():
    plant = flexible_joint_plant(payload_mass=0.0)
    q = centre_pose()
    theta = static_motor_angles(q)
    x0 = np.concatenate([q, np.zeros(3), theta, np.zeros(3)])
    tau = robot.gravity(q)
    times = np.linspace(0.0, 0.05, 51)
    inputs = np.repeat(np.concatenate([tau, np.zeros(3)])[:, None],
                       times.size, axis=1)
    response = ct.input_output_response(
        plant, times, inputs, x0, return_states=True,
        solve_ivp_kwargs=dict(rtol=1e-10, atol=1e-12))
    np.testing.assert_allclose(response.states, x0[:, None] * np.ones(51),
                               rtol=0, atol=1e-10)


def test_static_deflection_along_the_circle_is_small():
    # design.md section 4: about 4e-4 rad, far below the paper's 3.5e-3.
    poses = robot.inverse_kinematics(circle_points(), right=True,
                                     elbow_up=True)
    deflection = static_motor_angles(poses, 200.0 * WALL_NORMAL) - poses
    assert np.abs(deflection).max() < 1e-3


# -- Flexible-mode frequencies -----------------------------------------------

@pytest.mark.parametrize("which", ["centre", "random"])
def test_linearised_frequencies_match_spring_eigenproblem(rng, which):
    q = centre_pose() if which == "centre" else rng.uniform(-2, 2, 3)
    plant = flexible_joint_plant(payload_mass=0.0)
    theta = static_motor_angles(q)
    x0 = np.concatenate([q, np.zeros(3), theta, np.zeros(3)])
    u0 = np.concatenate([robot.gravity(q), np.zeros(3)])
    linear = ct.linearize(plant, x0, u0)
    eigenvalues = np.linalg.eigvals(linear.A)
    # The three flexible modes are the three fastest +/- i w pairs; the
    # slow rest are the rigid arm under gravity with the torque held.
    flexible = eigenvalues[np.argsort(np.abs(eigenvalues.imag))[-6:]]
    frequencies = np.sort(np.abs(flexible.imag))[::2]
    expected = spring_mode_frequencies(
        ReferenceArm(PUMA560).mass_matrix(q), JOINT_STIFFNESS, MOTOR_INERTIA)
    print(f"\nflexible modes at {which} pose: {expected} rad/s, "
          f"{expected / (2 * np.pi)} Hz")
    np.testing.assert_allclose(frequencies, expected, rtol=1e-3)
    # Undamped: the flexible modes neither grow nor decay.
    assert np.abs(flexible.real).max() < 1e-6 * expected.min()


# -- Payload parameters per simulation ---------------------------------------

def test_payload_parameters_change_per_simulation():
    plant = flexible_joint_plant(payload_time=0.05)  # 2 kg by default
    q = centre_pose()
    x0 = np.concatenate([q, np.zeros(3), static_motor_angles(q), np.zeros(3)])
    times = np.linspace(0.0, 0.12, 121)
    inputs = np.repeat(np.concatenate([robot.gravity(q), np.zeros(3)])[:, None],
                       times.size, axis=1)
    options = dict(solve_ivp_kwargs=dict(max_step=1e-3, rtol=1e-9,
                                         atol=1e-12))

    def link_angles(params=None):
        return ct.input_output_response(plant, times, inputs, x0,
                                        params=params, **options).outputs[6:9]

    default = link_angles()
    no_payload = link_angles({"plant_payload_mass": 0.0})
    late = link_angles({"plant_payload_time": 0.09})
    before, between = times < 0.045, (times > 0.06) & (times < 0.085)
    after = times > 0.1
    # Without the payload the plant stays at rest at its equilibrium.
    np.testing.assert_allclose(no_payload, q[:, None] * np.ones(times.size),
                               atol=1e-10)
    # With it, nothing happens before payload_time, then the arm sags.
    np.testing.assert_allclose(default[:, before], no_payload[:, before],
                               atol=1e-10)
    assert np.abs(default[:, after] - no_payload[:, after]).max() > 1e-4
    # A later payload_time moves the onset.
    np.testing.assert_allclose(late[:, between], no_payload[:, between],
                               atol=1e-10)
    assert np.abs(late[:, after] - no_payload[:, after]).max() > 1e-5
    # The system was not rebuilt or changed by the per-run params.
    assert plant.params["plant_payload_mass"] == 2.0
    assert plant.params["plant_payload_time"] == 0.05


# -- Bad input ---------------------------------------------------------------

@pytest.mark.parametrize("field, value, substrings", [
    ("joint_stiffness", 0.0, ["plant_joint_stiffness", "> 0", "0.0"]),
    ("joint_stiffness", (1e5, -2e5, 1e5), ["plant_joint_stiffness", "> 0",
                                           "-200000"]),
    ("joint_stiffness", np.nan, ["plant_joint_stiffness", "finite", "nan"]),
    ("joint_stiffness", (1e5, 2e5), ["plant_joint_stiffness", "3 numbers",
                                     "(2,)"]),
    ("joint_stiffness", "stiff", ["plant_joint_stiffness", "number", "stiff"]),
    ("motor_inertia", 0.0, ["plant_motor_inertia", "> 0", "0.0"]),
    ("motor_inertia", -0.5, ["plant_motor_inertia", "> 0", "-0.5"]),
    ("motor_inertia", np.ones((3, 3)), ["plant_motor_inertia", "3 numbers",
                                        "(3, 3)"]),
    ("joint_damping", -1.0, ["plant_joint_damping", ">= 0", "-1.0"]),
    ("viscous_friction", np.inf, ["plant_viscous_friction", "finite"]),
    ("coulomb_friction", -1.0, ["plant_coulomb_friction", ">= 0"]),
    ("coulomb_velocity", 0.0, ["plant_coulomb_velocity", "> 0"]),
    ("payload_mass", -2.0, ["plant_payload_mass", ">= 0", "-2.0"]),
    ("payload_time", np.nan, ["plant_payload_time", "finite", "nan"]),
    ("gravity", (0.0, -9.81), ["plant_gravity", "3 numbers"]),
    ("robot", "puma", ["plant_robot", "RobotModel", "puma"]),
])
def test_bad_parameters_raise_value_error(field, value, substrings):
    for make in (lambda: PlantParams(**{field: value}),
                 lambda: flexible_joint_plant(**{field: value})):
        with pytest.raises(ValueError) as error:
            make()
        for text in substrings:
            assert text in str(error.value)


def test_bad_parameter_in_simulation_params_raises_value_error():
    plant = flexible_joint_plant()
    x0 = disturbed_rest(PlantParams(), centre_pose())
    with pytest.raises(ValueError, match=r"plant_joint_stiffness: must be > 0"):
        ct.input_output_response(plant, [0.0, 1e-3], 0.0, x0,
                                 params={"plant_joint_stiffness": -1.0})


def test_free_response_finds_the_joint_modes():
    """flexforce free-response: each joint's dominant deflection frequency
    is a mode of the links (M) and motors (B) on the springs K, to within
    half a bin of its spectrum."""
    from flexforce.analysis.free_response import free_response
    horizon = 0.1
    response = free_response(horizon=horizon)
    q0 = response["q"][0]
    modes_hz = spring_mode_frequencies(
        ReferenceArm(PUMA560).mass_matrix(q0), JOINT_STIFFNESS,
        MOTOR_INERTIA) / (2 * np.pi)
    for found in response["frequencies_hz"]:
        assert np.min(np.abs(modes_hz - found)) <= 0.5 / horizon


def test_the_numpy_helpers_name_a_wrong_shape():
    from flexforce.blocks.plant import plant_energy, static_motor_angles
    with pytest.raises(ValueError, match=r"force: must have shape \(\.\.\., "
                                         r"3\), got shape \(2,\)"):
        static_motor_angles(np.zeros((4, 3)), force=[200.0, 0.0])
    with pytest.raises(ValueError, match=r"x: must have shape \(\.\.\., 12\)"
                                         r", got shape \(11,\)"):
        plant_energy(0.0, np.zeros(11))
