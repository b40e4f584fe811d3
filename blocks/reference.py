"""The task reference: a circle on the wall and the desired force.

design.md section 4::

    p_d(t) = c + r (cos phi(t) u + sin phi(t) w),     F_d constant

with (u, w) the plane's axes and phi0 = ``start_phase``. The phase rate
ramps in over ``ramp_time`` T with a smoothstep, ``phi' = s omega (3
tau^2 - 2 tau^3)``, ``tau = t / T``, with s = ``direction`` and omega = 2
pi / ``period``. The phase is its exact integral: ``phi = phi0 + s omega
T (tau^3 - tau^4 / 2)`` during the ramp, ``phi = phi0 + s omega (t - T /
2)`` after it, and phi0 at rest before t = 0. p_d and its four time
derivatives are exact (Faa di Bruno's formula on phi's derivatives) on
either side of t = T. Across it p_d, its velocity and its acceleration
are continuous, but phi''' drops from -6 s omega / T^2 to 0: the jerk
steps by ``6 r s omega / T^2`` along the tangent (3.8 m/s^3 in the
paper's task), and the snap output, which holds no impulse, is not the
jerk's derivative at that instant.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np
from numba import njit

from .params import BlockParams, Layout, as_vector, check_choice, signals

__all__ = ["CircleParams", "circle", "circle_output", "circle_points",
           "PLANES"]

PLANES = {"yz": (1, 2), "zy": (2, 1), "xz": (0, 2), "zx": (2, 0),
          "xy": (0, 1), "yx": (1, 0)}
"""Plane names: the base axes along which cos and sin of the phase act."""


@dataclasses.dataclass(frozen=True)
class CircleParams(BlockParams):
    """Parameters of the circle reference (keys ``ref_*``).

    Parameters
    ----------
    centre : array_like of 3
        Circle centre, m.
    radius : float
        m, > 0.
    plane : str
        One of :data:`PLANES`; ``"yz"``: cos along y, sin along z.
    period : float
        Time of one turn at full speed, s, > 0.
    start_phase : float
        Phase at t = 0, rad.
    direction : int
        +1 (from the plane's first axis towards its second) or -1.
    ramp_time : float
        Time over which the phase rate ramps in, s, >= 0; 0 starts at full
        speed.
    force : float
        Desired normal force F_d, N, >= 0.
    """

    prefix: ClassVar[str] = "ref_"
    layout: ClassVar[Layout] = Layout(
        ("centre", 3), ("radius", 1), ("plane", 6), ("period", 1),
        ("start_phase", 1), ("direction", 1), ("ramp_time", 1), ("force", 1))

    centre: object = (0.50, -0.15, 0.65)
    radius: float = 0.10
    plane: str = "yz"
    period: float = 4.0
    start_phase: float = 0.0
    direction: int = 1
    ramp_time: float = 0.5
    force: float = 200.0

    def __post_init__(self):
        object.__setattr__(self, "centre",
                           as_vector(self.key("centre"), self.centre, 3))
        for name, bounds in (("radius", dict(positive=True)),
                             ("period", dict(positive=True)),
                             ("start_phase", {}),
                             ("ramp_time", dict(nonnegative=True)),
                             ("force", dict(nonnegative=True))):
            object.__setattr__(self, name, float(as_vector(
                self.key(name), getattr(self, name), 1, **bounds)[0]))
        check_choice(self.key("plane"), self.plane, tuple(PLANES))
        check_choice(self.key("direction"), self.direction, (1, -1))

    def packed_field(self, name):
        if name == "plane":
            axes = np.zeros(6)
            first, second = PLANES[self.plane]
            axes[first] = 1.0
            axes[3 + second] = 1.0
            return axes
        return super().packed_field(name)


_CENTRE, _RADIUS, _AXES, _PERIOD, _START_PHASE, _DIRECTION, _RAMP, _FORCE = (
    CircleParams.layout.start[name]
    for name in ("centre", "radius", "plane", "period", "start_phase",
                 "direction", "ramp_time", "force"))


@njit(cache=True)
def _phase(t, p):
    """Phase and its first four time derivatives."""
    omega = p[_DIRECTION] * 2.0 * math.pi / p[_PERIOD]
    ramp = p[_RAMP]
    out = np.zeros(5)
    out[0] = p[_START_PHASE]
    if t < 0.0:
        # At rest before the start (and no division by a zero ramp).
        return out
    if t < ramp:
        s = t / ramp
        out[0] += omega * ramp * (s ** 3 - 0.5 * s ** 4)
        out[1] = omega * (3.0 * s ** 2 - 2.0 * s ** 3)
        out[2] = omega * (6.0 * s - 6.0 * s ** 2) / ramp
        out[3] = omega * (6.0 - 12.0 * s) / ramp ** 2
        out[4] = -12.0 * omega / ramp ** 3
    else:
        out[0] += omega * (t - 0.5 * ramp)
        out[1] = omega
    return out


@njit(cache=True)
def circle_output(t, x, u, p):
    """Outputs ``p_d``, its derivatives 1 to 4 and ``F_d`` (16 values)."""
    phi = _phase(t, p)
    c, s = math.cos(phi[0]), math.sin(phi[0])
    p1, p2, p3, p4 = phi[1], phi[2], phi[3], phi[4]
    r = p[_RADIUS]
    y = np.empty(16)
    for i in range(3):
        # g(phi) = cos(phi) u + sin(phi) w; g' below, g'' = -g.
        g = c * p[_AXES + i] + s * p[_AXES + 3 + i]
        dg = -s * p[_AXES + i] + c * p[_AXES + 3 + i]
        y[i] = p[_CENTRE + i] + r * g
        y[3 + i] = r * dg * p1
        y[6 + i] = r * (-g * p1 ** 2 + dg * p2)
        y[9 + i] = r * (-dg * p1 ** 3 - 3.0 * g * p1 * p2 + dg * p3)
        y[12 + i] = r * (g * p1 ** 4 - 6.0 * dg * p1 ** 2 * p2
                         - g * (3.0 * p2 ** 2 + 4.0 * p1 * p3) + dg * p4)
    y[15] = p[_FORCE]
    return y


def circle_points(params=None, count=361):
    """Points of the whole circle, shape (count, 3), for reachability checks."""
    params = params or CircleParams()
    first, second = PLANES[params.plane]
    phase = params.start_phase + np.linspace(0.0, 2 * np.pi, count)
    points = np.tile(params.centre, (count, 1))
    points[:, first] += params.radius * np.cos(phase)
    points[:, second] += params.radius * np.sin(phase)
    return points


def circle(params=None, name="reference", robot=None, right=True,
           elbow_up=True, **overrides):
    """Create the circle reference as a static NonlinearIOSystem.

    Parameters
    ----------
    params : CircleParams, optional
        The paper's task by default (design.md section 4).
    name : str, optional
    robot : RobotModel, optional
        When given, the whole circle is checked to be reachable with the
        arm configuration `right`, `elbow_up`.
    right, elbow_up : bool, optional
        The arm configuration of that check: right-handed and elbow up by
        default; unused without `robot`.
    **overrides
        Fields of :class:`CircleParams` to change.

    Returns
    -------
    KernelSystem
        No inputs; outputs ``p_d, dp_d, ddp_d, dddp_d, ddddp_d`` (each
        ``[0..2]``) and ``F_d``.

    Raises
    ------
    ValueError
        If the circle leaves the robot's workspace.
    """
    params = CircleParams.replaced(params, **overrides)
    if robot is not None:
        from .robot import inverse_kinematics
        try:
            inverse_kinematics(circle_points(params), robot, right, elbow_up)
        except ValueError as error:
            raise ValueError(
                f"ref_centre, ref_radius: the circle of radius "
                f"{params.radius} m about {params.centre.tolist()} leaves "
                f"the workspace: {error}") from None
    outputs = []
    for order in ("", "d", "dd", "ddd", "dddd"):
        outputs += signals(f"{order}p_d")
    from .system import KernelSystem
    return KernelSystem(params, update=None, output=circle_output,
                        inputs=[], outputs=outputs + ["F_d"], name=name,
                        feedthrough=False)
