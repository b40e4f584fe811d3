"""Baseline inner-loop controllers to compare the paper's against.

Each controller has the super-twisting controller's signals (inputs
``theta, dtheta, theta_d, dtheta_d, ddtheta_d, q_hat, sgn``; outputs ``tau,
S``; the PD adds the input ``q_d``, which the diagram carries), so that it
swaps in with ``hybrid_force_position(scenario, replace={"controller":
block})``. The equations reuse the kernels of
:mod:`flexforce.blocks.super_twisting`. Per joint, with ``e = theta -
theta_d``:

- :func:`sliding_mode`, classical first-order sliding mode control::

      S = beta e + e',    tau = B (-beta e' + theta_d'') + K (theta - q_hat)
                                - k sgn

  The equivalent control of the super-twisting controller plus a constant
  switching gain k. The sliding variable obeys ``b S' = -k sgn(S) + d``
  (d the lumped perturbation of :mod:`~flexforce.blocks.super_twisting`):
  it reaches ``S = 0`` in finite time when ``k > |d|``, and then switches
  at the integrator's rate. ``sgn`` comes from the switching block, so the
  plain sign or a boundary layer are that block's ``stc_sign`` mode.
- :func:`motor_pd`, a motor-side PD with gravity and elastic-torque
  feed-forward::

      tau = B theta_d'' + K (theta_d - q_d) - Kp e - Kd e'

  ``K (theta_d - q_d)`` is the spring torque of the desired state, which
  the IDM made ``M(q_d) q_d'' + C q_d' + G(q_d) + J^T n F_ff``: the
  gravity, contact and link-inertia torque that the motors must pass to
  the links. With the links on their reference (q = q_d) each motor's
  error obeys ``b e'' + Kd e' + (Kp + K) e = 0``: the spring adds its
  stiffness to the PD's, and no model or observer enters the feedback,
  which is what makes this PD robust (the classical PD-plus-feed-forward
  regulator of elastic-joint robots, P. Tomei, "A simple PD controller
  for robots with elastic joints", IEEE TAC 36(10), 1991). The
  observer-based alternative ``K (theta - q_hat)`` (the equivalent
  control's spring term, computable from the super-twisting inputs alone)
  feeds K times the observer's error into a loop with only the PD's
  finite gain against it; in the paper's task (compiled engine, dt = 1e-4
  s) it diverged after the payload at Kp = B (150 rad/s)^2, oscillated to
  kilonewton-metres by 6 s at B (300 rad/s)^2 and diverged within a second
  there with a 20 % heavy model; this form ran all three cases. ``q_hat`` and
  ``sgn`` are not used; ``S = e' + w e`` is output for the switching block
  and the logs.
- :func:`rigid_idm` and :func:`rigid_observer` turn the diagram into one
  that ignores the joints' flexibility: the motors are sent straight to
  the link reference (``theta_d = q_d``, its derivatives q_d's) and the
  link angle is taken to be the motor angle (``q_hat = theta``). The
  super-twisting law runs on top unchanged. Its equivalent control then
  loses the spring term (``K (theta - q_hat) = 0``), so gravity and the
  contact force reach it as a perturbation that the integral term w has to
  build up, and the links settle ``K^-1 (G + J^T f)`` away from q_d.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np
from numba import njit

from .params import BlockParams, Layout, as_vector, signals
from .plant import JOINT_STIFFNESS, MOTOR_INERTIA
from .super_twisting import equivalent_control, sliding_variable

__all__ = ["SlidingModeParams", "sliding_mode", "sliding_mode_output",
           "MotorPDParams", "motor_pd", "motor_pd_output", "RigidParams",
           "rigid_idm", "rigid_idm_output", "rigid_observer",
           "rigid_observer_output", "CONTROLLER_INPUTS"]

CONTROLLER_INPUTS = ("theta", "dtheta", "theta_d", "dtheta_d", "ddtheta_d",
                     "q_hat", "sgn")
"""Vector inputs of every inner-loop controller, in kernel order."""

# Input offsets, in the order of CONTROLLER_INPUTS.
_THETA, _DTHETA, _THETA_D, _DTHETA_D, _DDTHETA_D, _Q_HAT, _SGN = (
    3 * i for i in range(7))


def _controller_inputs():
    inputs = []
    for signal in CONTROLLER_INPUTS:
        inputs += signals(signal)
    return inputs


def _positive_fields(params):
    for name, _ in params.layout.fields:
        object.__setattr__(params, name, as_vector(
            params.key(name), getattr(params, name), 3, positive=True))


@dataclasses.dataclass(frozen=True)
class SlidingModeParams(BlockParams):
    """Parameters of the first-order sliding-mode controller (``smc_*``).

    Every field is a scalar (the same for all joints) or one value per
    joint, > 0.

    Parameters
    ----------
    beta : float or array_like of 3
        Slope of the sliding surface ``S = beta e + e'``, 1/s; the
        super-twisting controller's default.
    gain : float or array_like of 3
        Switching gain k, N m. It must exceed the lumped perturbation
        torque ``|d|``; the default is several times the largest integral
        torque ``|w|`` that the super-twisting controller needs in the paper's
        task (under 2 N m, at the start).
    motor_inertia, joint_stiffness : float or array_like of 3
        The controller's model of B (kg m^2) and K (N m/rad).
    """

    prefix: ClassVar[str] = "smc_"
    layout: ClassVar[Layout] = Layout(
        ("beta", 3), ("gain", 3), ("motor_inertia", 3),
        ("joint_stiffness", 3))

    beta: object = 60.0
    gain: object = 10.0
    motor_inertia: object = MOTOR_INERTIA
    joint_stiffness: object = JOINT_STIFFNESS

    def __post_init__(self):
        _positive_fields(self)


_L = SlidingModeParams.layout
_SMC_BETA, _SMC_GAIN, _SMC_B, _SMC_K = (
    _L.start[name] for name in ("beta", "gain", "motor_inertia",
                                "joint_stiffness"))


@njit(cache=True)
def sliding_mode_output(t, x, u, p):
    """Outputs ``tau[0..2], S[0..2]`` of the sliding-mode controller.

    Parameters
    ----------
    t : float
    x : ndarray, shape (0,)
    u : ndarray, shape (21,)
        ``theta, dtheta, theta_d, dtheta_d, ddtheta_d, q_hat, sgn``.
    p : ndarray
        ``SlidingModeParams.pack()``.
    """
    y = np.empty(6)
    for i in range(3):
        beta, theta = p[_SMC_BETA + i], u[_THETA + i]
        error_rate = u[_DTHETA + i] - u[_DTHETA_D + i]
        y[i] = (equivalent_control(p[_SMC_B + i], p[_SMC_K + i], beta,
                                   error_rate, u[_DDTHETA_D + i], theta,
                                   u[_Q_HAT + i])
                - p[_SMC_GAIN + i] * u[_SGN + i])
        y[3 + i] = sliding_variable(beta, theta - u[_THETA_D + i],
                                    error_rate)
    return y


def sliding_mode(params=None, name="controller", **overrides):
    """Create the first-order sliding-mode controller.

    Parameters
    ----------
    params : SlidingModeParams, optional
    name : str, optional
    **overrides
        Fields of :class:`SlidingModeParams` to change, e.g. ``gain=20``.

    Returns
    -------
    KernelSystem
        The super-twisting controller's inputs and outputs (see
        :data:`CONTROLLER_INPUTS`), no states; params ``smc_*``.

    Examples
    --------
    >>> block = sliding_mode(gain=(10, 20, 10))
    >>> block.nstates, block.ninputs, block.noutputs
    (0, 21, 6)
    """
    params = dataclasses.replace(params or SlidingModeParams(), **overrides)
    from .system import KernelSystem
    return KernelSystem(params, update=None, output=sliding_mode_output,
                        inputs=_controller_inputs(),
                        outputs=signals("tau") + signals("S"), name=name,
                        feedthrough=True)


@dataclasses.dataclass(frozen=True)
class MotorPDParams(BlockParams):
    """Parameters of the motor-side PD controller (keys ``pd_*``).

    The gains follow from the motor error's closed loop ``b e'' + Kd e' +
    (Kp + K) e = 0`` (links on their reference): ``Kp = B w^2`` and ``Kd =
    2 zeta sqrt((Kp + K) B)``. Each field is a scalar or one value per
    joint, > 0.

    Parameters
    ----------
    bandwidth : float or array_like of 3
        w, rad/s: the PD's own stiffness is that of a motor loop at w; the
        spring adds K to it. 150 rad/s by default, the same order as the
        super-twisting surface's 60 1/s.
    damping_ratio : float or array_like of 3
        zeta of the motor against the spring and the PD's stiffness, whose
        frequency ``sqrt((Kp + K) / B)`` (575 to 1000 rad/s with the
        defaults) lies near the joints' modes (520 to 900 rad/s in the
        paper's task): the PD's damping is all that damps them. 0.5 by
        default.
    motor_inertia, joint_stiffness : float or array_like of 3
        The controller's model of B (kg m^2) and K (N m/rad).
    """

    prefix: ClassVar[str] = "pd_"
    layout: ClassVar[Layout] = Layout(
        ("bandwidth", 3), ("damping_ratio", 3), ("motor_inertia", 3),
        ("joint_stiffness", 3))

    bandwidth: object = 150.0
    damping_ratio: object = 0.5
    motor_inertia: object = MOTOR_INERTIA
    joint_stiffness: object = JOINT_STIFFNESS

    def __post_init__(self):
        _positive_fields(self)

    @property
    def stiffness_gain(self):
        """Kp = B w^2 per joint, N m/rad."""
        return self.motor_inertia * self.bandwidth ** 2

    @property
    def damping_gain(self):
        """Kd = 2 zeta sqrt((Kp + K) B) per joint, N m s/rad."""
        return 2.0 * self.damping_ratio * np.sqrt(
            (self.stiffness_gain + self.joint_stiffness) * self.motor_inertia)


_L = MotorPDParams.layout
_PD_W, _PD_ZETA, _PD_B, _PD_K = (
    _L.start[name] for name in ("bandwidth", "damping_ratio",
                                "motor_inertia", "joint_stiffness"))
_Q_D = 3 * len(CONTROLLER_INPUTS)


@njit(cache=True)
def motor_pd_output(t, x, u, p):
    """Outputs ``tau[0..2], S[0..2]`` of the motor-side PD controller.

    Parameters
    ----------
    t : float
    x : ndarray, shape (0,)
    u : ndarray, shape (24,)
        The inputs of :func:`sliding_mode_output`, then ``q_d``.
    p : ndarray
        ``MotorPDParams.pack()``.
    """
    y = np.empty(6)
    for i in range(3):
        bandwidth, inertia = p[_PD_W + i], p[_PD_B + i]
        stiffness = p[_PD_K + i]
        theta_d = u[_THETA_D + i]
        error = u[_THETA + i] - theta_d
        error_rate = u[_DTHETA + i] - u[_DTHETA_D + i]
        stiffness_gain = inertia * bandwidth * bandwidth
        damping_gain = 2.0 * p[_PD_ZETA + i] * math.sqrt(
            (stiffness_gain + stiffness) * inertia)
        # beta = 0 and the desired angles: the equivalent control's
        # feed-forward at the desired state, B theta_d'' + K (theta_d - q_d).
        feedforward = equivalent_control(inertia, stiffness, 0.0, error_rate,
                                         u[_DDTHETA_D + i], theta_d,
                                         u[_Q_D + i])
        y[i] = feedforward - stiffness_gain * error - damping_gain * error_rate
        y[3 + i] = sliding_variable(bandwidth, error, error_rate)
    return y


def motor_pd(params=None, name="controller", **overrides):
    """Create the motor-side PD controller with elastic-torque feed-forward.

    Parameters
    ----------
    params : MotorPDParams, optional
    name : str, optional
    **overrides
        Fields of :class:`MotorPDParams` to change, e.g. ``bandwidth=100``.

    Returns
    -------
    KernelSystem
        The super-twisting controller's inputs (``q_hat`` and ``sgn`` are
        unused) plus ``q_d[0..2]`` (from the IKM), its outputs ``tau, S``;
        no states; params ``pd_*``.

    Examples
    --------
    >>> block = motor_pd(bandwidth=100.0)
    >>> block.params["pd_bandwidth"]
    array([100., 100., 100.])
    >>> block.input_labels[-3:]
    ['q_d[0]', 'q_d[1]', 'q_d[2]']
    """
    params = dataclasses.replace(params or MotorPDParams(), **overrides)
    from .system import KernelSystem
    return KernelSystem(params, update=None, output=motor_pd_output,
                        inputs=_controller_inputs() + signals("q_d"),
                        outputs=signals("tau") + signals("S"), name=name,
                        feedthrough=True)


@dataclasses.dataclass(frozen=True)
class RigidParams(BlockParams):
    """The rigid-model blocks have no parameters."""

    prefix: ClassVar[str] = "rigid_"


@njit(cache=True)
def rigid_idm_output(t, x, u, p):
    """Outputs ``theta_d, dtheta_d, ddtheta_d``: the inputs ``q_d, dq_d,
    ddq_d``."""
    y = np.empty(9)
    for i in range(9):
        y[i] = u[i]
    return y


@njit(cache=True)
def rigid_observer_output(t, x, u, p):
    """Outputs ``q_hat, dq_hat`` = inputs ``theta, dtheta``."""
    y = np.empty(6)
    for i in range(6):
        y[i] = u[i]
    return y


def rigid_idm(name="idm"):
    """Create the IDM of a rigid-joint model: ``theta_d = q_d``.

    Returns
    -------
    KernelSystem
        Inputs ``q_d, dq_d, ddq_d``; outputs ``theta_d, dtheta_d,
        ddtheta_d`` (copies); it replaces the ``idm`` block.
    """
    from .system import KernelSystem
    return KernelSystem(
        RigidParams(), update=None, output=rigid_idm_output,
        inputs=signals("q_d") + signals("dq_d") + signals("ddq_d"),
        outputs=signals("theta_d") + signals("dtheta_d")
        + signals("ddtheta_d"), name=name, feedthrough=True)


def rigid_observer(name="observer"):
    """Create the link "estimate" of a rigid-joint model: ``q_hat = theta``.

    Returns
    -------
    KernelSystem
        Inputs ``theta, dtheta``; outputs ``q_hat, dq_hat`` (copies); it
        replaces the ``observer`` block.
    """
    from .system import KernelSystem
    return KernelSystem(
        RigidParams(), update=None, output=rigid_observer_output,
        inputs=signals("theta") + signals("dtheta"),
        outputs=signals("q_hat") + signals("dq_hat"), name=name,
        feedthrough=True)
