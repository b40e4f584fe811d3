"""Rigid links on flexible joints: the plant of paper eqs. (3), (4), (7).

::

    M(q) q'' + C(q, q') q' + G(q) = K (theta - q) + D (theta' - q') - J(q)^T f
    B theta'' + K (theta - q) + D (theta' - q') = tau - F_v theta' - F_c sgn(theta')

q and theta are link and motor angles (motor side reflected through the
gearbox, N = 1), K the joint stiffness, B the reflected motor inertia, D an
optional physical joint damping, F_v and F_c optional motor friction, and f
the force that the contact point exerts on the environment (design.md
section 2: the environment pushes back with -f). A point-mass payload at
the wrist centre is attached at ``payload_time``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np
from numba import njit

from .params import BlockParams, Layout, as_trailing, as_vector, signals
from .robot import (GRAVITY, PUMA560, ROBOT_VECTOR_SIZE, RobotModel,
                    forward_dynamics_pose, wrist_velocity_pose)

__all__ = ["PlantParams", "JOINT_STIFFNESS", "MOTOR_INERTIA",
           "flexible_joint_plant", "plant_update", "plant_output",
           "plant_energy", "static_motor_angles"]

JOINT_STIFFNESS = (7.61e5, 7.16e5, 2.16e5)
"""Joint stiffness K of the paper's section 4, N m/rad."""

MOTOR_INERTIA = (0.78403, 2.32481, 0.57687)
"""Reflected motor inertia ``Jm G^2`` of the PUMA 560, kg m^2."""


@dataclasses.dataclass(frozen=True)
class PlantParams(BlockParams):
    """Parameters of the flexible-joint plant (keys ``plant_*``).

    Parameters
    ----------
    joint_stiffness : float or array_like of 3
        K, N m/rad, > 0.
    motor_inertia : float or array_like of 3
        B, kg m^2, > 0.
    joint_damping : float or array_like of 3
        D between motor and link, N m s/rad, >= 0; 0 by default.
    viscous_friction : float or array_like of 3
        Motor viscous friction F_v, N m s/rad, >= 0; 0 by default.
    coulomb_friction : float or array_like of 3
        Motor Coulomb friction F_c, N m, >= 0; 0 by default.
    coulomb_velocity : float
        Motor speed over which ``sgn`` is smoothed as ``tanh(w / v)``,
        rad/s, > 0 (a hard sign would make the plant itself switch).
    payload_mass : float
        Point mass at the wrist centre, kg, >= 0; 0 disables it.
    payload_time : float
        Time at which the payload is attached, s.
    gravity : array_like of 3
        Gravity vector in the base frame, m/s^2.
    robot : RobotModel
        The true links.
    """

    prefix: ClassVar[str] = "plant_"
    layout: ClassVar[Layout] = Layout(
        ("joint_stiffness", 3), ("motor_inertia", 3), ("joint_damping", 3),
        ("viscous_friction", 3), ("coulomb_friction", 3),
        ("coulomb_velocity", 1), ("payload_mass", 1), ("payload_time", 1),
        ("gravity", 3), ("robot", ROBOT_VECTOR_SIZE))

    joint_stiffness: object = JOINT_STIFFNESS
    motor_inertia: object = MOTOR_INERTIA
    joint_damping: object = 0.0
    viscous_friction: object = 0.0
    coulomb_friction: object = 0.0
    coulomb_velocity: float = 1e-2
    payload_mass: float = 2.0
    payload_time: float = 2.0
    gravity: object = GRAVITY
    robot: RobotModel = PUMA560

    def __post_init__(self):
        rules = {"joint_stiffness": dict(positive=True),
                 "motor_inertia": dict(positive=True),
                 "joint_damping": dict(nonnegative=True),
                 "viscous_friction": dict(nonnegative=True),
                 "coulomb_friction": dict(nonnegative=True)}
        for name, bounds in rules.items():
            object.__setattr__(self, name, as_vector(
                self.key(name), getattr(self, name), 3, **bounds))
        object.__setattr__(self, "gravity",
                           as_vector(self.key("gravity"), self.gravity, 3))
        for name, bounds in (("coulomb_velocity", dict(positive=True)),
                             ("payload_mass", dict(nonnegative=True)),
                             ("payload_time", {})):
            object.__setattr__(self, name, float(as_vector(
                self.key(name), getattr(self, name), 1, **bounds)[0]))
        if not isinstance(self.robot, RobotModel):
            raise ValueError(f"{self.key('robot')}: must be a RobotModel, "
                             f"got {self.robot!r}")

    def packed_field(self, name):
        if name == "robot":
            return self.robot.as_array()
        return super().packed_field(name)


_L = PlantParams.layout
_K, _B, _DAMP = _L.start["joint_stiffness"], _L.start["motor_inertia"], \
    _L.start["joint_damping"]
_FV, _FC, _VC = _L.start["viscous_friction"], _L.start["coulomb_friction"], \
    _L.start["coulomb_velocity"]
_MP, _TP, _G, _ROBOT = _L.start["payload_mass"], _L.start["payload_time"], \
    _L.start["gravity"], _L.start["robot"]


@njit(cache=True)
def _payload(t, p):
    return p[_MP] if t >= p[_TP] else 0.0


@njit(cache=True)
def plant_update(t, x, u, p):
    """State derivative of the plant.

    Parameters
    ----------
    t : float
    x : ndarray, shape (12,)
        ``q, dq, theta, dtheta``.
    u : ndarray, shape (6,)
        Motor torque ``tau`` and contact force ``f`` (on the environment).
    p : ndarray
        :meth:`PlantParams.pack <flexforce.blocks.params.BlockParams.pack>`.
    """
    q, dq, dtheta = x[0:3], x[3:6], x[9:12]
    robot = p[_ROBOT:_ROBOT + ROBOT_VECTOR_SIZE]
    dx = np.empty(12)
    spring = dx[9:12]
    for i in range(3):
        spring[i] = (p[_K + i] * (x[6 + i] - q[i])
                     + p[_DAMP + i] * (dtheta[i] - dq[i]))
    ddq = forward_dynamics_pose(robot, _payload(t, p), q, dq, spring,
                                p[_G:_G + 3], u[3:6])
    for i in range(3):
        dx[3 + i] = ddq[i]
        friction = (p[_FV + i] * dtheta[i]
                    + p[_FC + i] * math.tanh(dtheta[i] / p[_VC]))
        dx[9 + i] = (u[i] - spring[i] - friction) / p[_B + i]
        dx[i] = dq[i]
        dx[6 + i] = dtheta[i]
    return dx


@njit(cache=True)
def plant_output(t, x, u, p):
    """Outputs ``theta, dtheta, q, dq, p, v`` of the plant (no feedthrough)."""
    robot = p[_ROBOT:_ROBOT + ROBOT_VECTOR_SIZE]
    position, velocity = wrist_velocity_pose(robot, x[0:3], x[3:6])
    y = np.empty(18)
    for i in range(6):
        y[i] = x[6 + i]
        y[6 + i] = x[i]
    for i in range(3):
        y[12 + i] = position[i]
        y[15 + i] = velocity[i]
    return y


def plant_energy(t, x, params=None):
    """Total mechanical energy of the plant's state, J.

    Kinetic energy of links and motors, spring energy and gravitational
    potential energy relative to q = 0 (computed as the work of G along
    the straight joint path from 0, by Gauss-Legendre quadrature).

    Parameters
    ----------
    t : float
        Time (decides whether the payload is on).
    x : array_like, shape (..., 12)
    params : PlantParams, optional
    """
    from .robot import gravity, mass_matrix
    params = PlantParams() if params is None else params
    x = as_trailing("x", x, 12)
    q, dq, theta, dtheta = (x[..., 3 * i:3 * i + 3] for i in range(4))
    payload = params.payload_mass if t >= params.payload_time else 0.0
    kinetic = 0.5 * np.einsum("...i,...ij,...j->...", dq,
                              mass_matrix(q, params.robot, payload), dq)
    kinetic += 0.5 * np.sum(params.motor_inertia * dtheta ** 2, axis=-1)
    spring = 0.5 * np.sum(params.joint_stiffness * (theta - q) ** 2, axis=-1)
    nodes, weights = np.polynomial.legendre.leggauss(12)
    potential = 0.0
    for s, w in zip(0.5 * (nodes + 1), 0.5 * weights):
        potential = potential + w * np.sum(
            gravity(s * q, params.robot, payload, params.gravity) * q, axis=-1)
    return kinetic + spring + potential


def static_motor_angles(q, force=(0.0, 0.0, 0.0), params=None, time=None):
    """Motor angles that hold the links at rest at `q`.

    ``theta = q + K^-1 (G(q) + J(q)^T f)``: the springs carry gravity and
    the contact force.

    Parameters
    ----------
    q : array_like, shape (..., 3)
    force : array_like, shape (..., 3), optional
        Force on the environment, N.
    params : PlantParams, optional
    time : float, optional
        Time of the rest, s: the payload's weight counts from
        ``params.payload_time`` on. None (the default) leaves it out.
    """
    from .robot import gravity, wrist_jacobian
    params = PlantParams() if params is None else params
    q = as_trailing("q", q, 3)
    payload = (params.payload_mass if time is not None
               and time >= params.payload_time else 0.0)
    torque = gravity(q, params.robot, payload, params.gravity) + np.einsum(
        "...ji,...j->...i", wrist_jacobian(q, params.robot),
        as_trailing("force", force, 3))
    return q + torque / params.joint_stiffness


def flexible_joint_plant(params=None, name="plant", **overrides):
    """Create the flexible-joint plant as a NonlinearIOSystem.

    Parameters
    ----------
    params : PlantParams, optional
        Defaults of design.md section 2.
    name : str, optional
        System name.
    **overrides
        Fields of :class:`PlantParams` to change, e.g. ``payload_mass=0``.

    Returns
    -------
    KernelSystem
        States ``q[0..2], dq[0..2], theta[0..2], dtheta[0..2]``; inputs
        ``tau[0..2], f[0..2]``; outputs ``theta, dtheta`` (measured),
        ``q, dq`` (true link signals), ``p, v`` (contact point). Its
        params are the ``plant_*`` keys.

    Examples
    --------
    >>> import control as ct
    >>> plant = flexible_joint_plant(payload_mass=0.0)
    >>> plant.nstates, plant.ninputs, plant.noutputs
    (12, 6, 18)
    """
    params = PlantParams.replaced(params, **overrides)
    from .system import KernelSystem
    return KernelSystem(
        params, update=plant_update, output=plant_output,
        inputs=signals("tau") + signals("f"),
        outputs=(signals("theta") + signals("dtheta") + signals("q")
                 + signals("dq") + signals("p") + signals("v")),
        states=(signals("q") + signals("dq") + signals("theta")
                + signals("dtheta")),
        name=name, feedthrough=False)
