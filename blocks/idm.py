"""Inverse dynamics of the flexible-joint model, paper eqs. (8), (9).

design.md §7: the motor angles that make the links follow q_d while
pressing with F_ff along the wall normal n::

    theta_d = q_d + K^-1 b(t),   b = M(q_d) q_d'' + C(q_d, q_d') q_d'
                                     + G(q_d) + J(q_d)^T n F_ff

(the paper's eq. 9 misplaces the bracket and the force term's sign).

theta_d' and theta_d'' are the time derivatives of this along the
reference. One Newton-Euler pass gives the bracket's dynamic part at any
(q, q', q''); it is evaluated on the Taylor expansion of the reference,
known to fourth order from :mod:`flexforce.blocks.ikm`::

    Q(s)   = q + s q' + s^2/2 q'' + s^3/6 q''' + s^4/24 q''''
    Q'(s)  = q' + s q'' + s^2/2 q''' + s^3/6 q''''
    Q''(s) = q'' + s q''' + s^2/2 q''''

``b(s) = b(Q(s), Q'(s), Q''(s))`` has exactly the first and second time
derivatives of b at s = 0 (they involve q_d up to its fourth derivative
only), and the central differences

    b' ~ (b(h) - b(-h)) / 2h,     b'' ~ (b(h) - 2 b(0) + b(-h)) / h^2

are exact up to ``h^2/6 b'''`` and ``h^2/12 b''''`` (the odd terms cancel)
plus rounding of about ``eps |b| / h`` and ``4 eps |b| / h^2`` (``|b|`` ~ 200
N m). The part of b that is linear in the acceleration with the pose held,
``M(q) Q''(s)``, is a quadratic in s, which both differences reproduce
exactly: the truncation comes only from how M, C, G and J change with the
pose, which moves slowly even while q_d'''' is large. Measured against a
12th-order time stencil along an analytic trajectory with a 150 rad/s
component (the dx filter's corner; tests/test_ikm_idm.py), the relative
errors of b' and b'' are 4e-7 and 3e-7 at h = 1e-4 s and fall as h^2 down
to h ~ 1e-5 s, where rounding in b'' takes over; the default h = 1e-4 s
keeps a decade clear of that floor.

F_ff is treated as constant in the derivatives (its time derivatives are
taken as zero): exact for the default feed-forward F_d, which is constant;
with the measured force as feed-forward, theta_d' and theta_d'' miss the
terms ``K^-1 J^T n F'`` and ``K^-1 (2 (J^T)' n F' + J^T n F'')``.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import numpy as np
from numba import njit

from .ikm import ORDERS, check_robot, unit_vector
from .params import BlockParams, Layout, as_vector, signals
from .plant import JOINT_STIFFNESS
from .robot import (GRAVITY, PUMA560, ROBOT_VECTOR_SIZE, RobotModel,
                    rnea_poses)

__all__ = ["IDMParams", "idm", "idm_output"]


@dataclasses.dataclass(frozen=True)
class IDMParams(BlockParams):
    """Parameters of the IDM (keys ``idm_*``).

    Parameters
    ----------
    robot : RobotModel
        The controller's nominal model (no payload).
    joint_stiffness : float or array_like of 3
        The controller's K, N m/rad, > 0.
    normal : array_like of 3
        Wall normal n of the force feed-forward; normalised here. The
        diagram builder sets it equal to the wall's ``env_normal``.
    gravity : array_like of 3
        Gravity vector of the nominal model, m/s^2.
    stencil_step : float
        Step h of the central differences along the reference's Taylor
        expansion, s, > 0 (see the module notes for the choice 1e-4).
    """

    prefix: ClassVar[str] = "idm_"
    layout: ClassVar[Layout] = Layout(
        ("robot", ROBOT_VECTOR_SIZE), ("joint_stiffness", 3), ("normal", 3),
        ("gravity", 3), ("stencil_step", 1))

    robot: RobotModel = PUMA560
    joint_stiffness: object = JOINT_STIFFNESS
    normal: object = (1.0, 0.0, 0.0)
    gravity: object = GRAVITY
    stencil_step: float = 1e-4

    def __post_init__(self):
        check_robot(self.key("robot"), self.robot)
        object.__setattr__(self, "joint_stiffness", as_vector(
            self.key("joint_stiffness"), self.joint_stiffness, 3,
            positive=True))
        object.__setattr__(self, "normal",
                           unit_vector(self.key("normal"), self.normal))
        object.__setattr__(self, "gravity",
                           as_vector(self.key("gravity"), self.gravity, 3))
        object.__setattr__(self, "stencil_step", float(as_vector(
            self.key("stencil_step"), self.stencil_step, 1,
            positive=True)[0]))

    def packed_field(self, name):
        if name == "robot":
            return self.robot.as_array()
        return super().packed_field(name)


_L = IDMParams.layout
_ROBOT, _K = _L.start["robot"], _L.start["joint_stiffness"]
_NORMAL, _G, _H = (_L.start["normal"], _L.start["gravity"],
                   _L.start["stencil_step"])


@njit(cache=True)
def _brackets(p, u):
    """``M q'' + C q' + G + J^T n F`` of the nominal model at time offsets
    0, h and -h along the reference's Taylor series, rows 0 to 2."""
    h = p[_H]
    # Rows: position, rate, acceleration, force, each at the three offsets.
    expansion = np.empty((4, 3, 3))
    for row, s in enumerate((0.0, h, -h)):
        for i in range(3):
            q, d1, d2 = u[i], u[3 + i], u[6 + i]
            d3, d4 = u[9 + i], u[12 + i]
            expansion[0, row, i] = q + s * (d1 + s / 2.0 * (
                d2 + s / 3.0 * (d3 + s / 4.0 * d4)))
            expansion[1, row, i] = d1 + s * (d2 + s / 2.0 * (
                d3 + s / 3.0 * d4))
            expansion[2, row, i] = d2 + s * (d3 + s / 2.0 * d4)
            expansion[3, row, i] = u[15] * p[_NORMAL + i]
    return rnea_poses(p[_ROBOT:_ROBOT + ROBOT_VECTOR_SIZE], 0.0,
                      expansion[0], expansion[1], expansion[2],
                      p[_G:_G + 3], expansion[3])


@njit(cache=True)
def idm_output(t, x, u, p):
    """Outputs ``theta_d, dtheta_d, ddtheta_d`` (9 values).

    Parameters
    ----------
    t : float
    x : ndarray, shape (0,)
    u : ndarray, shape (16,)
        ``q_d, dq_d, ddq_d, dddq_d, ddddq_d`` (each 3), then ``F_ff``.
    p : ndarray
        :meth:`IDMParams.pack <flexforce.blocks.params.BlockParams.pack>`.
    """
    h = p[_H]
    brackets = _brackets(p, u)
    y = np.empty(9)
    for i in range(3):
        centre, ahead, behind = (brackets[0, i], brackets[1, i],
                                 brackets[2, i])
        stiffness = p[_K + i]
        y[i] = u[i] + centre / stiffness
        y[3 + i] = u[3 + i] + (ahead - behind) / (2.0 * h) / stiffness
        y[6 + i] = (u[6 + i] + (ahead - 2.0 * centre + behind) / (h * h)
                    / stiffness)
    return y


def idm(params=None, name="idm", **overrides):
    """Create the IDM as a static NonlinearIOSystem.

    Parameters
    ----------
    params : IDMParams, optional
    name : str, optional
    **overrides
        Fields of :class:`IDMParams` to change.

    Returns
    -------
    KernelSystem
        Inputs ``q_d, dq_d, ddq_d, dddq_d, ddddq_d`` (each ``[0..2]``) and
        ``F_ff`` (force feed-forward, N: the diagram connects F_d by
        default, the measured F as an option); outputs ``theta_d,
        dtheta_d, ddtheta_d`` (each ``[0..2]``). No state; feedthrough.

    Examples
    --------
    >>> block = idm(stencil_step=5e-5)
    >>> block.ninputs, block.noutputs
    (16, 9)
    """
    params = IDMParams.replaced(params, **overrides)
    inputs = []
    for order in ORDERS:
        inputs += signals(f"{order}q_d")
    outputs = []
    for order in ORDERS[:3]:
        outputs += signals(f"{order}theta_d")
    from .system import KernelSystem
    return KernelSystem(params, update=None, output=idm_output,
                        inputs=inputs + ["F_ff"], outputs=outputs, name=name,
                        feedthrough=True)
