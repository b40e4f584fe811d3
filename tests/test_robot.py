"""Rigid-link model of the PUMA 560 against the independent test-side model.

References: ``reference_dynamics.ReferenceArm`` (base-frame Newton-Euler,
separate wrist bodies, energies), finite differences, and the Lagrangian
identities M = M^T > 0, M' - 2C skew-symmetric, G = dV/dq.
"""

import dataclasses
import math
import re

import numpy as np
import pytest
from hypothesis import given, strategies as st

from flexforce.blocks import robot
from flexforce.blocks.reference import circle_points
from flexforce.blocks.robot import PUMA560

from reference_dynamics import ReferenceArm

ZERO = np.zeros(3)
G0 = 9.81

angles = st.floats(-math.pi, math.pi, allow_nan=False)
joint_angles = st.tuples(angles, angles, angles).map(np.array)
rate = st.floats(-3.0, 3.0, allow_nan=False)
joint_rates = st.tuples(rate, rate, rate).map(np.array)
payloads = st.floats(0.0, 5.0, allow_nan=False)


def central_difference(function, x, step=1e-6):
    """Jacobian of `function` at `x` by central differences, columns d/dx_j."""
    columns = []
    for j in range(len(x)):
        dx = np.zeros(len(x))
        dx[j] = step
        columns.append((np.asarray(function(x + dx))
                        - np.asarray(function(x - dx))) / (2 * step))
    return np.stack(columns, axis=-1)


def wrapped(angle):
    """Angle difference mapped into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


# -- The PUMA 560's data against the published tables ------------------------
#
# reference_dynamics.ReferenceArm is built from PUMA560 itself, so a typo in
# robot.py's data (a mass, a centre of mass, a DH length) would be in the
# reference too and pass every test above. The tables below are typed from
# the published sources instead:
#
# - /work/shared/design.md section 2 (d1, a2, a3, d3, d4, the masses, and
#   B = Jm G^2 = diag(0.78403, 2.32481, 0.57687) kg m^2);
# - Peter Corke's Robotics Toolbox for Python, repository
#   petercorke/robotics-toolbox-python, file
#   roboticstoolbox/models/DH/Puma560.py (commit fe8aa9eb), class Puma560,
#   after Corke and Armstrong-Helouvry, "A search for consensus among model
#   parameters reported for the PUMA 560 robot", ICRA 1994.
#
# Conventions: standard DH, SI units. The Toolbox's ``r`` is the centre of
# mass in the link's own frame and ``I = [Ixx, Iyy, Izz, Ixy, Iyz, Ixz]`` the
# inertia about the centre of mass in that frame, the same layout as
# RobotModel's ``com`` and ``inertia``, so nothing is converted. The Toolbox
# sets no joint offsets (q = 0 is its "qz" pose). Its Jm and G are the
# motor's; design.md keeps M(q) link-only and puts Jm G^2 in the plant's B.

INCH = 0.0254
PUBLISHED_PUMA560 = {
    # Toolbox: base = 26.45 * inch "from mounting surface to shoulder axis".
    "a": (0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0),
    "d": (0.67183, 0.0, 0.15005, 0.4318, 0.0, 0.0),
    "alpha": (math.pi / 2, 0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, 0.0),
    "mass": (0.0, 17.4, 4.8, 0.82, 0.34, 0.09),
    "com": ((0.0, 0.0, 0.0), (-0.3638, 0.006, 0.2275),
            (-0.0203, -0.0141, 0.070), (0.0, 0.019, 0.0), (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.032)),
    "inertia": ((0.0, 0.35, 0.0, 0.0, 0.0, 0.0),
                (0.13, 0.524, 0.539, 0.0, 0.0, 0.0),
                (0.066, 0.086, 0.0125, 0.0, 0.0, 0.0),
                (1.8e-3, 1.3e-3, 1.8e-3, 0.0, 0.0, 0.0),
                (0.3e-3, 0.4e-3, 0.3e-3, 0.0, 0.0, 0.0),
                (0.15e-3, 0.15e-3, 0.04e-3, 0.0, 0.0, 0.0)),
}
TOOLBOX_JM = (200e-6, 200e-6, 200e-6)         # motor inertia, kg m^2
TOOLBOX_G = (-62.6111, 107.815, -53.7063)     # gear ratio (signed)
DESIGN_B = (0.78403, 2.32481, 0.57687)        # design.md: Jm G^2, kg m^2


def test_puma560_data_matches_the_published_tables():
    # Field by field and link by link, so that a failure names the entry.
    # rtol 1e-12 and atol 0: a typo changes a digit (1e-5 or more), and the
    # zeros (a1, m1, the products of inertia...) must be exactly zero.
    for field, table in PUBLISHED_PUMA560.items():
        ours = np.asarray(getattr(PUMA560, field), dtype=float)
        assert ours.shape == np.shape(table), field
        for link in range(6):
            np.testing.assert_allclose(
                ours[link], table[link], rtol=1e-12, atol=0,
                err_msg=f"PUMA560.{field}, link {link + 1}")
    # The Toolbox types d1 in inches; design.md's 0.67183 m is the same.
    np.testing.assert_allclose(PUMA560.d[0], 26.45 * INCH, rtol=1e-12)
    # No joint offsets in the Toolbox, and none in the model.
    assert np.all(np.asarray(getattr(PUMA560, "offset", np.zeros(6))) == 0)


def test_motor_inertia_is_toolbox_jm_times_gear_ratio_squared():
    from flexforce.blocks.plant import MOTOR_INERTIA, PlantParams
    from flexforce.blocks.sensors import PUMA560_GEAR_RATIOS
    np.testing.assert_array_equal(MOTOR_INERTIA, DESIGN_B)
    np.testing.assert_array_equal(PlantParams().motor_inertia, DESIGN_B)
    # design.md rounds Jm G^2 to five decimals: within half a unit there.
    np.testing.assert_allclose(
        DESIGN_B, np.multiply(TOOLBOX_JM, np.square(TOOLBOX_G)),
        rtol=0, atol=5e-6)
    # The encoder's gears are the Toolbox's, without the sign (which only
    # says which way the motor turns).
    np.testing.assert_allclose(PUMA560_GEAR_RATIOS, np.abs(TOOLBOX_G),
                               rtol=1e-12, atol=0)


def hand_bodies(q3):
    """Links 2 to 6 at q = (0, 0, q3), worked out by hand from the tables.

    Returns a list of ``(mass, x, z, iyy)``: each centre of mass in the
    base frame, x relative to the shoulder (origin of frame 1, at (0, 0,
    d1)), z relative to the shoulder height, and the link's moment of
    inertia about its centre of mass around the base y axis. With q1 = q2
    = 0 joints 2 and 3 turn about -y (z1 = z2 = -y0), so this is all that
    gravity on them and M22, M23, M33 need.

    Frames at q = 0 (standard DH, alpha = 90, 0, -90, 90, -90, 0 deg):
    frames 1, 2 and 4 have x = x0, y = z0, z = -y0; frames 3, 5 and 6 are
    parallel to the base. Origins: o2 = (a2, 0, d1), o3 = (a2 + a3, -d3, d1)
    and o4 = o5 = o6 = o3 + (0, 0, d4). So at q3 = 0, relative to o2 in the
    x-z plane, the centres are link 3 (a3 + r3x, r3z), link 4 (a3, d4 +
    r4y), link 5 (a3, d4), link 6 (a3, d4 + r6z); a turn q3 about -y maps
    (u, w) to (u cos q3 - w sin q3, u sin q3 + w cos q3). Link 2 does not
    move with q3: its centre is at x = a2 + r2x, z = r2y. The base-y
    inertias are Izz for links 2 and 4 (their z is -y0) and, since q3 only
    turns them about y, Iyy for links 3, 5 and 6.
    """
    table = PUBLISHED_PUMA560
    _, a2, a3 = table["a"][:3]
    d4 = table["d"][3]
    mass, com, inertia = table["mass"], table["com"], table["inertia"]
    c3, s3 = math.cos(q3), math.sin(q3)
    forearm = [(a3 + com[2][0], com[2][2]), (a3, d4 + com[3][1]), (a3, d4),
               (a3, d4 + com[5][2])]
    bodies = [(mass[1], a2 + com[1][0], com[1][1], inertia[1][2])]
    for link, (u, w) in zip(range(2, 6), forearm):
        iyy = inertia[link][2] if link == 3 else inertia[link][1]
        bodies.append((mass[link], a2 + u * c3 - w * s3, u * s3 + w * c3,
                       iyy))
    return bodies


@pytest.mark.parametrize("q3", [0.0, -math.pi / 2])
def test_gravity_and_mass_matrix_by_hand(q3):
    # q = 0 is the Toolbox's "qz" (L-shaped), q3 = -90 deg its "qs"
    # (stretched out along x). The gravity torque that the motors must
    # supply is g times the sum of mass times horizontal lever arm (G =
    # dV/dq with V = m g z and dz/dq2 = x for a turn about -y); joint 1's
    # axis is vertical, so G1 = 0. At qs the forearm lies horizontal, so
    # d4 is a lever arm there (at qz it is vertical and only M sees it).
    table = PUBLISHED_PUMA560
    a2 = table["a"][1]
    bodies = hand_bodies(q3)
    q = np.array([0.0, 0.0, q3])
    expected_gravity = [
        0.0,
        G0 * sum(m * x for m, x, _, _ in bodies),
        G0 * sum(m * (x - a2) for m, x, _, _ in bodies[1:])]
    np.testing.assert_allclose(robot.gravity(q), expected_gravity,
                               rtol=1e-10, atol=1e-10)
    # M_jk = sum of Iyy + m (c - o_j) . (c - o_k) in the x-z plane, link
    # inertias only: design.md keeps the armature Jm G^2 out of M.
    m22 = sum(i + m * (x ** 2 + z ** 2) for m, x, z, i in bodies)
    m23 = sum(i + m * ((x - a2) * x + z ** 2) for m, x, z, i in bodies[1:])
    m33 = sum(i + m * ((x - a2) ** 2 + z ** 2) for m, x, z, i in bodies[1:])
    np.testing.assert_allclose(robot.mass_matrix(q)[1:, 1:],
                               [[m22, m23], [m23, m33]], rtol=1e-10)


@pytest.mark.parametrize("q3", [0.0, -math.pi / 2])
def test_wrist_centre_by_hand(q3):
    # At qz the wrist centre is o3 + d4 z0 = (a2 + a3, -d3, d1 + d4); at qs
    # the forearm points along x0: (a2 + d4, -d3, d1 - a3).
    table = PUBLISHED_PUMA560
    _, a2, a3 = table["a"][:3]
    d1, _, d3, d4 = table["d"][:4]
    expected = ((a2 + a3, -d3, d1 + d4) if q3 == 0.0
                else (a2 + d4, -d3, d1 - a3))
    np.testing.assert_allclose(robot.wrist_position([0.0, 0.0, q3]),
                               expected, rtol=0, atol=1e-14)


# -- Mass matrix and the Lagrangian structure --------------------------------

@given(joint_angles, payloads)
def test_mass_matrix_symmetric_positive_definite(q, payload):
    mass = robot.mass_matrix(q, payload=payload)
    np.testing.assert_allclose(mass, mass.T, rtol=0, atol=1e-12)
    # Smallest eigenvalue bounded away from zero: link 1's 0.35 kg m^2
    # about the vertical axis alone keeps M11 large, and the links' own
    # inertias keep the others positive.
    assert np.linalg.eigvalsh(mass)[0] > 1e-3


@given(joint_angles, joint_rates, payloads)
def test_mass_matrix_derivative_minus_twice_coriolis_is_skew(q, dq, payload):
    step = 1e-6
    mass_dot = (robot.mass_matrix(q + step * dq, payload=payload)
                - robot.mass_matrix(q - step * dq, payload=payload)) / (2 * step)
    coriolis = robot.coriolis_matrix(q, dq, payload=payload)
    skew = mass_dot - 2.0 * coriolis
    scale = 1.0 + np.abs(mass_dot).max()
    np.testing.assert_allclose(skew + skew.T, 0.0, atol=1e-7 * scale)
    # The Christoffel C must also reproduce the Coriolis vector.
    np.testing.assert_allclose(coriolis @ dq,
                               robot.coriolis(q, dq, payload=payload),
                               rtol=1e-10, atol=1e-10)


# -- Dynamics against the base-frame Newton-Euler reference ------------------

@given(joint_angles, payloads)
def test_mass_matrix_matches_reference_column_by_column(q, payload):
    arm = ReferenceArm(PUMA560, payload=payload)
    mass = robot.mass_matrix(q, payload=payload)
    for j, unit in enumerate(np.eye(3)):
        np.testing.assert_allclose(mass[:, j],
                                   arm.rnea(q, ZERO, unit, gravity=ZERO),
                                   rtol=1e-10, atol=1e-12)


@given(joint_angles, joint_rates, payloads)
def test_coriolis_and_gravity_match_reference(q, dq, payload):
    arm = ReferenceArm(PUMA560, payload=payload)
    np.testing.assert_allclose(robot.coriolis(q, dq, payload=payload),
                               arm.rnea(q, dq, ZERO, gravity=ZERO),
                               rtol=1e-10, atol=1e-11)
    np.testing.assert_allclose(robot.gravity(q, payload=payload),
                               arm.rnea(q, ZERO, ZERO),
                               rtol=1e-10, atol=1e-11)


@given(joint_angles, joint_rates, joint_rates, payloads)
def test_inverse_and_forward_dynamics_match_reference(q, dq, ddq, payload):
    arm = ReferenceArm(PUMA560, payload=payload)
    torque = arm.rnea(q, dq, ddq)
    np.testing.assert_allclose(robot.inverse_dynamics(q, dq, ddq,
                                                      payload=payload),
                               torque, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(robot.forward_dynamics(q, dq, torque,
                                                      payload=payload),
                               ddq, rtol=1e-8, atol=1e-8)


wrist_forces = st.tuples(*[st.floats(-300.0, 300.0, allow_nan=False)] * 3
                         ).map(np.array)


@given(joint_angles, joint_rates, joint_rates, wrist_forces, payloads)
def test_wrist_force_adds_jacobian_transpose_torque(q, dq, ddq, force,
                                                    payload):
    # By virtual work, f . dp = tau . dq for a force f at the wrist centre:
    # tau = J^T f, with J of the independent reference arm.
    jac = ReferenceArm(PUMA560).jacobian(q)
    free = robot.inverse_dynamics(q, dq, ddq, payload=payload)
    pushing = robot.inverse_dynamics(q, dq, ddq, payload=payload,
                                     wrist_force=force)
    np.testing.assert_allclose(pushing - free, jac.T @ force,
                               rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(
        robot.forward_dynamics(q, dq, pushing, payload=payload,
                               wrist_force=force), ddq, rtol=1e-8, atol=1e-8)


def test_a_scaled_model_scales_every_torque(rng):
    # Newton-Euler torques are linear in the inertial parameters (m, m c,
    # I): scaling them all by 1.2 scales M ddq + C dq + G by 1.2, which a
    # model that left the inertias out would miss (ddq must not vanish).
    arm = ReferenceArm(PUMA560)
    heavy = PUMA560.scaled(1.2)
    for _ in range(20):
        q, dq, ddq = rng.uniform(-3, 3, (3, 3))
        np.testing.assert_allclose(
            robot.inverse_dynamics(q, dq, ddq, robot=heavy),
            1.2 * arm.rnea(q, dq, ddq), rtol=1e-10, atol=1e-10)


def test_wrist_force_broadcasts_over_batch(rng):
    q = rng.uniform(-math.pi, math.pi, (4, 2, 3))
    force = rng.normal(0.0, 100.0, (2, 3))
    batch = robot.inverse_dynamics(q, ZERO, ZERO, wrist_force=force)
    one = robot.inverse_dynamics(q[3, 1], ZERO, ZERO, wrist_force=force[1])
    np.testing.assert_allclose(batch[3, 1], one, rtol=0, atol=1e-12)


@given(joint_angles, payloads)
def test_gravity_is_gradient_of_potential_energy(q, payload):
    arm = ReferenceArm(PUMA560, payload=payload)
    gradient = central_difference(arm.potential_energy, q)
    np.testing.assert_allclose(robot.gravity(q, payload=payload), gradient,
                               rtol=1e-7, atol=1e-7)


@given(joint_angles, joint_rates, payloads)
def test_kinetic_energy_matches_body_velocities(q, dq, payload):
    arm = ReferenceArm(PUMA560, payload=payload)
    energy = 0.5 * dq @ robot.mass_matrix(q, payload=payload) @ dq
    np.testing.assert_allclose(energy, arm.kinetic_energy(q, dq),
                               rtol=1e-11, atol=1e-13)


# -- Payload: a point mass at the wrist centre -------------------------------

@given(joint_angles, joint_rates, payloads)
def test_payload_adds_point_mass_terms(q, dq, payload):
    # With V_payload = m g0 z(p(q)), G = dV/dq gains m g0 J^T e_z (the
    # torque that the motors must add to hold the mass); a point mass also
    # adds m J^T J to M and m J^T (J' dq) to C dq.
    jac = ReferenceArm(PUMA560).jacobian(q)
    gravity_increment = (robot.gravity(q, payload=payload)
                         - robot.gravity(q))
    np.testing.assert_allclose(gravity_increment,
                               payload * G0 * jac.T @ np.array([0, 0, 1.0]),
                               rtol=1e-10, atol=1e-11)
    np.testing.assert_allclose(
        robot.mass_matrix(q, payload=payload) - robot.mass_matrix(q),
        payload * jac.T @ jac, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(
        robot.coriolis(q, dq, payload=payload) - robot.coriolis(q, dq),
        payload * jac.T @ robot.wrist_jacobian_dot(q, dq),
        rtol=1e-9, atol=1e-10)


# -- Kinematics of the wrist centre ------------------------------------------

@given(joint_angles)
def test_wrist_position_matches_reference_fk(q):
    np.testing.assert_allclose(robot.wrist_position(q),
                               ReferenceArm(PUMA560).wrist_position(q),
                               rtol=0, atol=1e-13)


@given(joint_angles, joint_rates)
def test_jacobian_is_derivative_of_position(q, dq):
    jac = robot.wrist_jacobian(q)
    np.testing.assert_allclose(jac, central_difference(robot.wrist_position, q),
                               rtol=0, atol=1e-8)
    np.testing.assert_allclose(robot.wrist_velocity(q, dq), jac @ dq,
                               rtol=0, atol=1e-12)


@given(joint_angles, joint_rates)
def test_jacobian_dot_is_derivative_of_jacobian_along_dq(q, dq):
    step = 1e-6
    jac_dot = (robot.wrist_jacobian(q + step * dq)
               - robot.wrist_jacobian(q - step * dq)) / (2 * step)
    np.testing.assert_allclose(robot.wrist_jacobian_dot(q, dq), jac_dot @ dq,
                               rtol=0, atol=1e-7)


# -- Inverse kinematics ------------------------------------------------------

BRANCHES = [(True, True), (True, False), (False, True), (False, False)]


def poses_by_branch(count_per_branch=30, seed=7, model=PUMA560):
    """Random poses sorted into branches by geometry, away from boundaries.

    The branch comes from ``ReferenceArm.arm_configuration``, not from the
    inverse kinematics under test.
    """
    arm = ReferenceArm(model)
    rng = np.random.default_rng(seed)
    found = {branch: [] for branch in BRANCHES}
    while min(len(v) for v in found.values()) < count_per_branch:
        q = rng.uniform(-np.pi, np.pi, 3)
        right, elbow_up, ahead, above = arm.arm_configuration(q)
        # Margins: 5 cm off the shoulder-axis plane, 2 cm off a straight arm.
        if abs(ahead) > 0.05 and abs(above) > 0.02:
            found[(right, elbow_up)].append(q)
    return {branch: np.array(v[:count_per_branch])
            for branch, v in found.items()}


POSES = poses_by_branch()


@pytest.mark.parametrize("right, elbow_up", BRANCHES)
def test_inverse_kinematics_returns_pose_of_each_branch(right, elbow_up):
    arm = ReferenceArm(PUMA560)
    poses = POSES[(right, elbow_up)]
    points = np.array([arm.wrist_position(q) for q in poses])
    solved = robot.inverse_kinematics(points, right=right, elbow_up=elbow_up)
    np.testing.assert_allclose(wrapped(solved - poses), 0.0, atol=1e-9)
    # The other flags give a different pose through the same point.
    other = robot.inverse_kinematics(points, right=right,
                                     elbow_up=not elbow_up)
    assert np.all(np.abs(wrapped(other - poses)).max(axis=-1) > 1e-3)
    np.testing.assert_allclose(robot.wrist_position(other), points, atol=1e-12)


@pytest.mark.parametrize("right, elbow_up", BRANCHES)
def test_inverse_kinematics_jet_inverts_the_reference_position_jet(
        right, elbow_up):
    # The Taylor coefficients of p(q(s)) along a joint path come from the
    # reference arm's forward kinematics by a polynomial fit in s.
    arm = ReferenceArm(PUMA560)
    rng = np.random.default_rng(11)
    joint_jet = np.column_stack([POSES[(right, elbow_up)][0],
                                 rng.normal(0.0, 0.5, (3, 4))])
    half_width = 0.05
    u = np.linspace(-1.0, 1.0, 41)
    s = half_width * u
    path = np.array([arm.wrist_position(
        sum(joint_jet[:, k] * t ** k for k in range(5))) for t in s])
    fit = np.polynomial.polynomial.polyfit(u, path, 12)
    position_jet = (fit[:5] / half_width ** np.arange(5)[:, None]).T
    solved, status = robot.inverse_kinematics_jet(
        np.array(PUMA560.as_array()), np.ascontiguousarray(position_jet),
        right, elbow_up)
    assert status == robot.IK_OK
    solved[:, 0] = joint_jet[:, 0] + wrapped(solved[:, 0] - joint_jet[:, 0])
    np.testing.assert_allclose(solved, joint_jet, rtol=0, atol=1e-6)


@pytest.mark.parametrize("point, reason", [
    ((2.0, 0.0, 0.67), "out of reach"),
    ((0.1, 0.3, 2.0), "out of reach"),
    ((0.05, 0.0, 0.9), "out of reach: it lies inside the cylinder"),
])
def test_unreachable_point_raises(point, reason):
    with pytest.raises(ValueError, match=reason):
        robot.inverse_kinematics(point)


def test_unreachable_point_in_batch_names_index():
    points = np.array([[0.5, -0.15, 0.65], [3.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"out of reach.*") as error:
        robot.inverse_kinematics(points)
    assert "batch index (1,)" in str(error.value)


def test_paper_circle_is_reachable_right_elbow_up_and_well_conditioned():
    arm = ReferenceArm(PUMA560)
    points = circle_points()
    poses = robot.inverse_kinematics(points, right=True, elbow_up=True)
    for q, point in zip(poses, points):
        right, elbow_up, _, _ = arm.arm_configuration(q)
        assert right and elbow_up
        np.testing.assert_allclose(arm.wrist_position(q), point, atol=1e-12)
    condition = np.array([np.linalg.cond(arm.jacobian(q)) for q in poses])
    # design.md section 4: the condition number stays in [2.05, 2.30].
    assert condition.min() >= 2.05 and condition.max() <= 2.30
    np.testing.assert_allclose(robot.jacobian_condition(poses), condition,
                               rtol=1e-9)


@pytest.mark.parametrize("changes, entry", [
    (dict(alpha=(-math.pi / 2, 0.0, -math.pi / 2, math.pi / 2,
                 -math.pi / 2, 0.0)), "alpha[0] = -1.5708"),
    (dict(alpha=(math.pi / 2, 0.0, math.pi / 2, math.pi / 2,
                 -math.pi / 2, 0.0)), "alpha[2] = 1.5708"),
    (dict(a=(0.1, 0.4318, 0.0203, 0.0, 0.0, 0.0)), "a[0] = 0.1"),
    (dict(d=(0.67183, 0.1, 0.15005, 0.4318, 0.0, 0.0)), "d[1] = 0.1"),
    (dict(a=(0.0, 0.0, 0.0203, 0.0, 0.0, 0.0)), "a[1] = 0"),
])
def test_inverse_kinematics_refuses_an_arm_it_cannot_solve(changes, entry):
    # Before the check, these arms got poses that missed the point by up
    # to 1.7 m, or "out of reach" for points of their workspace.
    other = dataclasses.replace(PUMA560, **changes)
    point = robot.wrist_position([0.3, -0.5, 0.4], other)
    with pytest.raises(ValueError) as error:
        robot.inverse_kinematics(point, other)
    message = str(error.value)
    assert message.startswith("robot: ") and entry in message
    assert "alpha[0:3] = (pi/2, 0, -pi/2)" in message
    from flexforce.blocks.ikm import IKMParams
    with pytest.raises(ValueError, match=r"^ikm_robot: .*" + re.escape(entry)):
        IKMParams(robot=other)


def test_a_twist_given_modulo_two_pi_is_the_same_arm():
    turned = dataclasses.replace(PUMA560, alpha=(
        math.pi / 2 - 2 * math.pi, 0.0, -math.pi / 2 + 2 * math.pi,
        math.pi / 2, -math.pi / 2, 0.0))
    point = robot.wrist_position([0.3, -0.5, 0.4])
    np.testing.assert_allclose(robot.inverse_kinematics(point, turned),
                               robot.inverse_kinematics(point), atol=1e-12)



# -- Batches -----------------------------------------------------------------

def test_batch_shapes_equal_per_pose_results(rng):
    shape = (4, 5)
    q = rng.uniform(-np.pi, np.pi, shape + (3,))
    dq = rng.normal(size=shape + (3,))
    ddq = rng.normal(size=shape + (3,))
    payload = rng.uniform(0, 3, shape)
    points = robot.wrist_position(q)
    batched = {
        "mass_matrix": robot.mass_matrix(q, payload=payload),
        "coriolis": robot.coriolis(q, dq, payload=payload),
        "coriolis_matrix": robot.coriolis_matrix(q, dq, payload=payload),
        "gravity": robot.gravity(q, payload=payload),
        "inverse_dynamics": robot.inverse_dynamics(q, dq, ddq,
                                                   payload=payload),
        "forward_dynamics": robot.forward_dynamics(q, dq, ddq,
                                                   payload=payload),
        "wrist_position": points,
        "wrist_velocity": robot.wrist_velocity(q, dq),
        "wrist_jacobian": robot.wrist_jacobian(q),
        "wrist_jacobian_dot": robot.wrist_jacobian_dot(q, dq),
        "jacobian_condition": robot.jacobian_condition(q),
    }
    for index in np.ndindex(shape):
        a, b, c, m = q[index], dq[index], ddq[index], payload[index]
        single = {
            "mass_matrix": robot.mass_matrix(a, payload=m),
            "coriolis": robot.coriolis(a, b, payload=m),
            "coriolis_matrix": robot.coriolis_matrix(a, b, payload=m),
            "gravity": robot.gravity(a, payload=m),
            "inverse_dynamics": robot.inverse_dynamics(a, b, c, payload=m),
            "forward_dynamics": robot.forward_dynamics(a, b, c, payload=m),
            "wrist_position": robot.wrist_position(a),
            "wrist_velocity": robot.wrist_velocity(a, b),
            "wrist_jacobian": robot.wrist_jacobian(a),
            "wrist_jacobian_dot": robot.wrist_jacobian_dot(a, b),
            "jacobian_condition": robot.jacobian_condition(a),
        }
        for name, value in single.items():
            assert batched[name].shape == shape + np.shape(value), name
            np.testing.assert_allclose(batched[name][index], value,
                                       rtol=1e-13, atol=1e-13, err_msg=name)


def test_inverse_kinematics_batch_shape():
    poses = POSES[(True, False)][:20].reshape(4, 5, 3)
    points = robot.wrist_position(poses)
    solved = robot.inverse_kinematics(points, right=True, elbow_up=False)
    assert solved.shape == (4, 5, 3)
    for index in np.ndindex(4, 5):
        np.testing.assert_array_equal(
            solved[index],
            robot.inverse_kinematics(points[index], right=True,
                                     elbow_up=False))


# -- Bad input ---------------------------------------------------------------

@pytest.mark.parametrize("call, substrings", [
    (lambda: robot.mass_matrix(np.zeros(2)), ["q:", "(..., 3)", "(2,)"]),
    (lambda: robot.gravity(np.zeros((4, 2))), ["q:", "(..., 3)", "(4, 2)"]),
    (lambda: robot.coriolis(ZERO, np.zeros(4)), ["dq:", "(..., 3)"]),
    (lambda: robot.inverse_kinematics(np.zeros(2)), ["p:", "(..., 3)"]),
    (lambda: robot.mass_matrix(ZERO, payload=-1.0), ["payload", ">= 0", "-1"]),
    (lambda: robot.gravity(ZERO, payload=np.nan), ["payload", "finite", "nan"]),
    (lambda: robot.gravity(ZERO, g=(0, -9.81)), ["g:", "3 numbers"]),
    (lambda: robot.mass_matrix(ZERO, robot=np.zeros(5)),
     ["robot", str(robot.ROBOT_VECTOR_SIZE)]),
    (lambda: PUMA560.scaled(0.0), ["mass_factor", "> 0", "0"]),
])
def test_bad_input_raises_value_error(call, substrings):
    with pytest.raises(ValueError) as error:
        call()
    for text in substrings:
        assert text in str(error.value)


def test_bad_robot_data_raises_value_error():
    with pytest.raises(ValueError, match=r"robot\.mass: must be >= 0"):
        dataclasses.replace(PUMA560, mass=(0, -1, 0, 0, 0, 0))
    with pytest.raises(ValueError, match=r"robot\.com: must be 6 rows of 3"):
        dataclasses.replace(PUMA560, com=((0, 0, 0),) * 5)
    with pytest.raises(ValueError, match=r"robot\.inertia\[1\].*semidefinite"):
        dataclasses.replace(PUMA560, inertia=(
            (0,) * 6, (-1, 1, 1, 0, 0, 0)) + ((0,) * 6,) * 4)


@pytest.mark.parametrize("changes, message", [
    (dict(mass=5.0), r"robot\.mass: must be a list of 6 numbers, one per "
                     r"link, got 5\.0"),
    (dict(a=0.3), r"robot\.a: must be a list of 6"),
    (dict(d=(0.6, 0.0, 0.1, 0.4, 0.0)), r"robot\.d: .*6 numbers.*\(5,\)"),
    (dict(alpha=(np.nan,) * 6), r"robot\.alpha: must be finite"),
    (dict(inertia=((0.0,) * 6,) * 5 + ((np.nan,) * 6,)),
     r"robot\.inertia: must be 6 rows of 6 finite"),
    (dict(a=(0.0, 0.4318, 0.0203, 0.05, 0.0, 0.0)),
     r"robot\.a\[3\]: must be 0 .*wrist centre.*got 0\.05"),
    (dict(name=3), r"robot\.name: must be a string, got 3"),
])
def test_bad_robot_fields_are_named(changes, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(PUMA560, **changes)


def test_a_model_from_lists_is_stored_as_tuples_and_hashable():
    # As a TOML file gives it: lists, which left the model unhashable and
    # open to edits that its cached packed vector would not see.
    listed = dataclasses.replace(
        PUMA560, **{field: np.asarray(getattr(PUMA560, field)).tolist()
                    for field in ("a", "d", "alpha", "mass", "com",
                                  "inertia")})
    assert listed == PUMA560 and hash(listed) == hash(PUMA560)
    assert isinstance(listed.com, tuple) and isinstance(listed.com[0], tuple)


def test_batch_loops_are_called_with_their_declared_signature():
    from numba.core.sigutils import normalize_signature
    q = np.array([0.1, -0.4, 0.3])
    frozen = np.broadcast_to(q, (2, 3))          # a read-only view
    robot.inverse_kinematics(robot.wrist_position(q))
    robot.inverse_kinematics([[0.5, 0.2, 0.1]], right=False)
    robot.gravity(frozen)
    robot.inverse_dynamics(q, (0.0, 0.0, 0.0), [1.0, 2.0, 3.0],
                           payload=[1.0, 2.0], wrist_force=frozen)
    robot.wrist_jacobian(frozen)
    robot.wrist_jacobian(q.tolist())
    for name, (loop, signature) in robot.BATCH_LOOPS.items():
        declared = tuple(normalize_signature(signature)[0])
        assert loop.signatures == [declared], name


# -- A robot of other data ---------------------------------------------------
#
# Everything above is checked on the PUMA 560, where zero products of
# inertia, a1 = 0, twists of +-pi/2 and a centre of mass on an axis hide
# terms (a swapped index, a dropped product of inertia) that vanish for it.
# This arm has every DH entry nonzero except a4, centres of mass off the
# axes and full inertia tensors (products included), carries a payload,
# and is compared with the same independent references. The numbers are
# made up; only the inertias' positive definiteness matters.

OTHER_ARM = robot.RobotModel(
    name="made-up arm",
    a=(0.12, 0.35, -0.04, 0.0, 0.03, -0.02),
    d=(0.5, 0.07, -0.11, 0.38, 0.05, 0.09),
    alpha=(-1.2, 0.4, 2.0, -0.7, 1.1, 0.3),
    mass=(3.0, 9.5, 4.2, 1.3, 0.6, 0.4),
    com=((0.01, -0.02, 0.05), (-0.17, 0.03, 0.04), (0.02, -0.05, 0.12),
         (0.01, 0.03, -0.02), (0.0, 0.02, 0.01), (0.01, 0.0, 0.03)),
    inertia=((0.05, 0.04, 0.03, 0.005, -0.004, 0.003),
             (0.12, 0.31, 0.29, -0.02, 0.01, 0.015),
             (0.07, 0.06, 0.02, 0.004, -0.003, 0.006),
             (2e-3, 1.5e-3, 1.2e-3, 2e-4, -1e-4, 1e-4),
             (4e-4, 5e-4, 3e-4, 0.0, 5e-5, 0.0),
             (2e-4, 2e-4, 6e-5, 1e-5, 0.0, -1e-5)),
)
OTHER_PAYLOAD = 1.5


def other_arm_states(count=15, seed=3):
    """Random (q, dq, ddq, wrist force) of the made-up arm."""
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-np.pi, np.pi, 3), rng.uniform(-3, 3, 3),
             rng.uniform(-3, 3, 3), rng.normal(0.0, 100.0, 3))
            for _ in range(count)]


@pytest.mark.parametrize("payload", [0.0, OTHER_PAYLOAD])
def test_dynamics_of_another_arm_match_the_reference(payload):
    arm = ReferenceArm(OTHER_ARM, payload=payload)
    for q, dq, ddq, force in other_arm_states():
        mass = robot.mass_matrix(q, OTHER_ARM, payload)
        np.testing.assert_allclose(mass, arm.mass_matrix(q), rtol=1e-10,
                                   atol=1e-12)
        assert np.linalg.eigvalsh(mass)[0] > 0.0
        # Kinetic energy from the bodies' velocities, gravity from the
        # gradient of their potential energy.
        np.testing.assert_allclose(0.5 * dq @ mass @ dq,
                                   arm.kinetic_energy(q, dq), rtol=1e-11)
        np.testing.assert_allclose(
            robot.gravity(q, OTHER_ARM, payload),
            central_difference(arm.potential_energy, q), rtol=1e-7,
            atol=1e-7)
        np.testing.assert_allclose(
            robot.inverse_dynamics(q, dq, ddq, OTHER_ARM, payload,
                                   wrist_force=force),
            arm.rnea(q, dq, ddq) + arm.jacobian(q).T @ force,
            rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("payload", [0.0, OTHER_PAYLOAD])
def test_coriolis_matrix_of_another_arm_makes_mass_rate_skew(payload):
    step = 1e-6
    for q, dq, _, _ in other_arm_states():
        mass_dot = (robot.mass_matrix(q + step * dq, OTHER_ARM, payload)
                    - robot.mass_matrix(q - step * dq, OTHER_ARM, payload)
                    ) / (2 * step)
        coriolis = robot.coriolis_matrix(q, dq, OTHER_ARM, payload)
        skew = mass_dot - 2.0 * coriolis
        np.testing.assert_allclose(skew + skew.T, 0.0,
                                   atol=1e-7 * (1 + np.abs(mass_dot).max()))
        np.testing.assert_allclose(coriolis @ dq,
                                   robot.coriolis(q, dq, OTHER_ARM, payload),
                                   rtol=1e-10, atol=1e-10)


def test_kinematics_of_another_arm_match_the_reference():
    arm = ReferenceArm(OTHER_ARM)
    for q, dq, _, _ in other_arm_states():
        np.testing.assert_allclose(robot.wrist_position(q, OTHER_ARM),
                                   arm.wrist_position(q), rtol=0, atol=1e-13)
        jac = robot.wrist_jacobian(q, OTHER_ARM)
        np.testing.assert_allclose(
            jac, central_difference(arm.wrist_position, q), rtol=0,
            atol=1e-8)
        step = 1e-6
        jac_dot = (robot.wrist_jacobian(q + step * dq, OTHER_ARM)
                   - robot.wrist_jacobian(q - step * dq, OTHER_ARM)
                   ) / (2 * step)
        np.testing.assert_allclose(robot.wrist_jacobian_dot(q, dq, OTHER_ARM),
                                   jac_dot @ dq, rtol=0, atol=1e-7)


# A PUMA-structured arm of other lengths, with the shoulder offset d3 on
# the other side, for the closed-form inverse kinematics.
LONG_ARM = dataclasses.replace(PUMA560, name="long arm",
                               a=(0.0, 0.55, -0.03, 0.0, 0.0, 0.0),
                               d=(0.4, 0.0, -0.12, 0.5, 0.02, 0.0))
LONG_ARM_POSES = poses_by_branch(count_per_branch=20, seed=5, model=LONG_ARM)


@pytest.mark.parametrize("right, elbow_up", BRANCHES)
def test_inverse_kinematics_of_another_arm_returns_pose_of_each_branch(
        right, elbow_up):
    arm = ReferenceArm(LONG_ARM)
    poses = LONG_ARM_POSES[(right, elbow_up)]
    points = np.array([arm.wrist_position(q) for q in poses])
    solved = robot.inverse_kinematics(points, LONG_ARM, right, elbow_up)
    np.testing.assert_allclose(wrapped(solved - poses), 0.0, atol=1e-9)
