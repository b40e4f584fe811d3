"""The outer force loop of Figure 3: a PI on the normal force, design.md §5.

::

    e_F = F_d - F        dx_raw = (Kp e_F + Ki int e_F) / K_env

dx is a correction of the desired contact point along the wall normal,
``x_cd = x_d + dx n`` (:mod:`flexforce.blocks.ikm`): a force that is too
small gives e_F > 0 and pushes deeper (the sign of design.md §5 fixes the
paper's). Dividing by the wall stiffness K_env makes Kp and Ki
dimensionless loop gains (N of force per N of error, and per second).

The inner loop needs the fourth time derivative of the reference, so dx_raw
passes through the unit-DC-gain filter ``w_f^4 / (s + w_f)^4`` (design.md
§6) in controllable canonical form: its four states are dx and its first
three derivatives, and the filter equation gives the fourth,

    dx'''' = w_f^4 (dx_raw - dx) - 4 w_f^3 dx' - 6 w_f^2 dx'' - 4 w_f dx'''

so all five outputs are exact time derivatives of each other. The filter
delays dx by its group delay 4 / w_f (27 ms at the default 150 rad/s);
the circle itself is not filtered.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import numpy as np
from numba import njit

from .params import BlockParams, Layout, as_vector

__all__ = ["ForcePIParams", "force_pi", "force_pi_update", "force_pi_output",
           "force_pi_initial_state", "DX_OUTPUTS"]

DX_OUTPUTS = ["dx", "dx_d1", "dx_d2", "dx_d3", "dx_d4"]
"""Output names: dx and its time derivatives 1 to 4."""


@dataclasses.dataclass(frozen=True)
class ForcePIParams(BlockParams):
    """Parameters of the force PI (keys ``force_*``).

    Parameters
    ----------
    kp : float
        Proportional gain Kp, dimensionless, >= 0.
    ki : float
        Integral gain Ki, 1/s, >= 0.
    env_stiffness : float
        Wall stiffness K_env that scales the gains, N/m, > 0; the diagram
        builder sets it equal to the wall's ``env_stiffness``.
    filter_bandwidth : float
        Corner w_f of the fourth-order filter on dx, rad/s, > 0.
    """

    prefix: ClassVar[str] = "force_"
    layout: ClassVar[Layout] = Layout(("kp", 1), ("ki", 1),
                                      ("env_stiffness", 1),
                                      ("filter_bandwidth", 1))

    kp: float = 0.5
    ki: float = 15.0
    env_stiffness: float = 1e4
    filter_bandwidth: float = 150.0

    def __post_init__(self):
        for name, bounds in (("kp", dict(nonnegative=True)),
                             ("ki", dict(nonnegative=True)),
                             ("env_stiffness", dict(positive=True)),
                             ("filter_bandwidth", dict(positive=True))):
            object.__setattr__(self, name, float(as_vector(
                self.key(name), getattr(self, name), 1, **bounds)[0]))


_L = ForcePIParams.layout
_KP, _KI = _L.start["kp"], _L.start["ki"]
_KENV, _WF = _L.start["env_stiffness"], _L.start["filter_bandwidth"]


@njit(cache=True)
def _fourth_derivative(t, x, u, p):
    """dx'''' from the filter equation.

    x = (integral, dx, dx', dx'', dx''').
    """
    force_error = u[1] - u[0]
    raw = (p[_KP] * force_error + p[_KI] * x[0]) / p[_KENV]
    w = p[_WF]
    return (w ** 4 * (raw - x[1]) - 4.0 * w ** 3 * x[2]
            - 6.0 * w ** 2 * x[3] - 4.0 * w * x[4])


@njit(cache=True)
def force_pi_update(t, x, u, p):
    """State derivative from inputs ``F, F_d``.

    Parameters
    ----------
    t : float
    x : ndarray, shape (5,)
        ``integral`` (of F_d - F, N s), then ``dx, dx_d1, dx_d2, dx_d3``.
    u : ndarray, shape (2,)
        ``F, F_d``, N.
    p : ndarray
        :meth:`ForcePIParams.pack <flexforce.blocks.params.BlockParams.pack>`.
    """
    dx = np.empty(5)
    dx[0] = u[1] - u[0]
    for i in range(1, 4):
        dx[i] = x[i + 1]
    dx[4] = _fourth_derivative(t, x, u, p)
    return dx


@njit(cache=True)
def force_pi_output(t, x, u, p):
    """Outputs ``dx, dx_d1, dx_d2, dx_d3, dx_d4`` (m, m/s, ... m/s^4)."""
    y = np.empty(5)
    for i in range(4):
        y[i] = x[i + 1]
    y[4] = _fourth_derivative(t, x, u, p)
    return y


def force_pi_initial_state(params=None, dx=0.0):
    """State of the force PI at rest with correction `dx` and no force error.

    The filter sits at `dx` with zero derivatives and the integral holds
    ``K_env dx / Ki``, so that with ``F = F_d`` the block stays at rest.
    The default ``dx = 0`` (all states zero) is design.md §4's start: when
    the run then begins with F = 0 and F_d > 0, the raw correction jumps
    to ``Kp F_d / K_env`` at t = 0 and the filter smooths the jump
    (dx_d4 jumps, dx to dx_d3 are continuous).

    Parameters
    ----------
    params : ForcePIParams, optional
    dx : float, optional
        Correction along the wall normal, m.

    Returns
    -------
    ndarray, shape (5,)
        ``integral, dx, dx_d1, dx_d2, dx_d3``.

    Raises
    ------
    ValueError
        If `dx` is nonzero while ``force_ki`` is 0 (no integral can hold it).
    """
    params = params or ForcePIParams()
    dx = float(as_vector("dx", dx, 1)[0])
    state = np.zeros(5)
    if dx != 0.0:
        if params.ki == 0.0:
            raise ValueError(
                f"dx: a PI with {params.key('ki')} = 0 cannot rest at "
                f"dx = {dx!r} m with zero force error; use dx = 0")
        state[0] = params.env_stiffness * dx / params.ki
        state[1] = dx
    return state


def force_pi(params=None, name="force", **overrides):
    """Create the force PI with its fourth-order dx filter.

    Parameters
    ----------
    params : ForcePIParams, optional
        Defaults of design.md §12 (Kp = 0.5, Ki = 15 1/s, w_f = 150 rad/s).
    name : str, optional
    **overrides
        Fields of :class:`ForcePIParams` to change.

    Returns
    -------
    KernelSystem
        Inputs ``F`` (measured normal force) and ``F_d``; outputs ``dx``
        (correction along the wall normal, m) and its time derivatives
        ``dx_d1 .. dx_d4``; states ``integral, dx, dx_d1, dx_d2, dx_d3``
        (start them with :func:`force_pi_initial_state`). Feedthrough:
        dx_d4 depends on F at the same instant.

    Examples
    --------
    >>> block = force_pi(kp=1.0)
    >>> block.ninputs, block.noutputs, block.nstates
    (2, 5, 5)
    """
    params = ForcePIParams.replaced(params, **overrides)
    from .system import KernelSystem
    return KernelSystem(params, update=force_pi_update,
                        output=force_pi_output, inputs=["F", "F_d"],
                        outputs=DX_OUTPUTS,
                        states=["integral"] + DX_OUTPUTS[:4], name=name,
                        feedthrough=True)
