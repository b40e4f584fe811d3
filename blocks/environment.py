"""The compliant wall of paper eq. (6), design.md section 3.

A plane with unit normal n through the rest point p_e. The penetration is
``d = n . (p - p_e)`` and the wall pushes back only while touched::

    F = max(K_env d + D_env d', 0)  if d > 0, else 0        f = F n

F >= 0 is the normal force that the robot exerts on the wall (what a wrist
force sensor reports) and f the force vector on the wall; the damping term
never makes the wall pull.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import numpy as np
from numba import njit

from .params import BlockParams, Layout, as_trailing, as_vector, signals

__all__ = ["WallParams", "wall", "wall_output"]


@dataclasses.dataclass(frozen=True)
class WallParams(BlockParams):
    """Parameters of the wall (keys ``env_*``).

    Parameters
    ----------
    normal : array_like of 3
        Unit normal n of the wall, pointing into the wall from the robot's
        side (the direction in which the robot pushes); normalised here.
    rest_position : array_like of 3
        A point p_e on the undeformed wall surface, m.
    stiffness : float
        K_env, N/m, > 0.
    damping : float
        D_env, N s/m, >= 0.
    """

    prefix: ClassVar[str] = "env_"
    layout: ClassVar[Layout] = Layout(("normal", 3), ("rest_position", 3),
                                      ("stiffness", 1), ("damping", 1))

    normal: object = (1.0, 0.0, 0.0)
    rest_position: object = (0.5, 0.0, 0.0)
    stiffness: float = 1e4
    damping: float = 0.0

    def __post_init__(self):
        normal = as_vector(self.key("normal"), self.normal, 3)
        length = float(np.linalg.norm(normal))
        if length < 1e-12:
            raise ValueError(f"{self.key('normal')}: must be a nonzero "
                             f"vector, got {self.normal!r}")
        normal = normal / length
        normal.setflags(write=False)
        object.__setattr__(self, "normal", normal)
        object.__setattr__(self, "rest_position", as_vector(
            self.key("rest_position"), self.rest_position, 3))
        object.__setattr__(self, "stiffness", float(as_vector(
            self.key("stiffness"), self.stiffness, 1, positive=True)[0]))
        object.__setattr__(self, "damping", float(as_vector(
            self.key("damping"), self.damping, 1, nonnegative=True)[0]))

    def penetration(self, p):
        """Penetration ``n . (p - p_e)`` of points `p` (..., 3), m."""
        return (as_trailing("p", p, 3) - self.rest_position) @ self.normal


_NORMAL, _REST, _STIFFNESS, _DAMPING = (
    WallParams.layout.start[name]
    for name in ("normal", "rest_position", "stiffness", "damping"))


@njit(cache=True)
def wall_output(t, x, u, p):
    """Outputs ``F, f[0..2]`` from inputs ``p[0..2], v[0..2]``."""
    normal, rest = p[_NORMAL:_NORMAL + 3], p[_REST:_REST + 3]
    depth, depth_rate = 0.0, 0.0
    for i in range(3):
        depth += normal[i] * (u[i] - rest[i])
        depth_rate += normal[i] * u[3 + i]
    force = 0.0
    if depth > 0.0:
        force = max(p[_STIFFNESS] * depth + p[_DAMPING] * depth_rate, 0.0)
    y = np.empty(4)
    y[0] = force
    for i in range(3):
        y[1 + i] = force * normal[i]
    return y


def wall(params=None, name="wall", **overrides):
    """Create the wall as a static NonlinearIOSystem.

    Parameters
    ----------
    params : WallParams, optional
    name : str, optional
    **overrides
        Fields of :class:`WallParams` to change.

    Returns
    -------
    KernelSystem
        Inputs ``p[0..2], v[0..2]`` (contact point and its velocity);
        outputs ``F`` (normal force, N) and ``f[0..2]`` (force vector on
        the wall).
    """
    params = WallParams.replaced(params, **overrides)
    from .system import KernelSystem
    return KernelSystem(params, update=None, output=wall_output,
                        inputs=signals("p") + signals("v"),
                        outputs=["F"] + signals("f"), name=name,
                        feedthrough=True)
