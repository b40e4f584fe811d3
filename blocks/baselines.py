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
  plain sign or a boundary layer are that block's ``stc_sign`` mode. The
  default k = 10 N m is an empirical choice, about 1.5 times what the
  perturbation reaches in the paper's task (see
  :class:`SlidingModeParams`), not the result of a rule shared with the
  other controllers.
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
  ``sgn`` are not used.

  It has no integral action: whatever the feed-forward gets wrong stays
  as a static offset held by the proportional term. The payload of the
  paper's task, which the IDM's model does not have, is such a torque
  dG(q) = G(q; payload) - G(q): at rest the motors sit ``-dG / Kp`` off
  theta_d and the links ``-(1/Kp + 1/K) dG`` off q_d. In the ideal 6-s
  run (compiled engine) the links' mean error from 3 s on was -0.21 mrad
  on joint 2 and -0.40 mrad on joint 3 (up to 0.22 and 0.49 mrad along
  the circle), as that formula gives along the path (-0.21 and -0.40
  mrad on average); the super-twisting controllers' integral w takes it
  up (fstsmc: -0.014 and -0.023 mrad).

  Its output ``S = e' + w e`` (w the bandwidth, 150 1/s by default, not
  the super-twisting surface's beta = 60 1/s) goes to the switching block,
  whose ``sgn`` it does not use, and to the logs; its ``sup |S|`` metric
  is therefore on a different scale from the sliding controllers'.
- :func:`rigid_idm` and :func:`rigid_observer` replace the IDM and the
  observer so that the paper's super-twisting controller (unchanged, with
  the scenario's sign) runs without any knowledge of the link side: the
  motors are sent straight to the link reference (``theta_d = q_d``, its
  derivatives q_d's) and the link angle is taken to be the motor angle
  (``q_hat = theta``). This is *not* a rigid-model design such as computed
  torque or PD + G(q), which feed the model's gravity (and M(q) q'') forward.
  What it drops:

  - the equivalent control's spring term: ``K (theta - q_hat)`` is
    identically 0, so the law is ``tau = B (-beta e' + q_d'') - lambda
    |S|^(1/2) sgn - w``;
  - the IDM's ``K^-1 (M(q_d) q_d'' + C q_d' + G(q_d) + J^T n F_ff)``: no
    gravity, contact-force or link-inertia torque reaches the motors except
    through the integral term w, which builds up at most at alpha N m/s.

  The task starts at rest with the springs carrying gravity, ``theta(0) =
  q0 + K^-1 G(q0)``, while ``theta_d(0) = q0``: S(0) = beta K^-1 G(q0)
  (0, 2.2e-3, 1.3e-3 rad/s in the paper's task) and w(0) = 0. The motors
  then get only ``-lambda |S|^(1/2) sgn`` (under 2 N m) instead of the
  G(q0) that the springs carry (25.9 N m on joint 2), and sag until w has
  built it up (at least ``|G| / alpha`` = 43 ms on joint 2, as ``|w'| <=
  alpha``): in the ideal 6-s run the links left q_d by up to 5.1 mrad on
  joint 2 in the first 0.5 s (fstsmc: 0.19 mrad, on joint 3). Being off
  the surface is not the cause: fstsmc starts further off it on joint 3
  (S(0) = -0.020 rad/s, from the IDM's force feed-forward while F(0) =
  0), but with the load fed forward.

  At rest on the surface (S = 0, sgn = 0, so ``theta = theta_d = q_d``)
  the torque is ``-w = K (theta - q) = G(q) + J(q)^T f``: the links settle
  ``K^-1 (G(q) + J(q)^T f)`` short of q_d (K the plant's stiffness,
  ``q = q_d - K^-1 (G + J^T f)``) and w holds the whole load. In the ideal
  run that offset averaged 0.032 / 0.055 / 0.364 mrad from 3 s on, within
  0.6 urad of the formula evaluated on the run's q and f.
"""

from __future__ import annotations

import dataclasses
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
        torque ``|d|`` to hold the surface. The default 10 N m is about 1.5
        times the largest integral torque ``|w|`` (the super-twisting
        controller's estimate of d on the surface) that ``fstsmc`` builds
        in the ideal 6-s task (compiled engine): 1.26 / 6.51 / 4.87 N m on
        joints 1 / 2 / 3 within 0.5 s of the payload (2 s), 5.18 N m (joint
        2) from 2.5 s on, under 1.6 N m before the payload. Part of d, the
        observer's error term ``K (q - q_hat)``, reaches 7.26 N m after the
        payload, and 25.9 N m at t = 0 (the observer starts at ``q_hat =
        theta``; about 1 N m after 5 ms, under 0.1 N m after 10 ms), so k
        does not dominate d for the first milliseconds. Measured on the
        same task with the plain sign: k = 4 diverged at t = 3.02 s, k = 7
        completed. It is not matched to the other controllers by bandwidth
        or torque.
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
    params = SlidingModeParams.replaced(params, **overrides)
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
    2 zeta sqrt((Kp + K) B)``. There is no integral gain: a torque that the
    feed-forward misses (the payload's gravity dG in the paper's task)
    leaves the links ``-(1/Kp + 1/K) dG`` off q_d for good (see
    :mod:`~flexforce.blocks.baselines`). Each field is a scalar or one
    value per joint, > 0.

    Parameters
    ----------
    bandwidth : float or array_like of 3
        w, rad/s: the PD's own stiffness is that of a motor loop at w; the
        spring adds K to it. 150 rad/s by default, the same order as the
        super-twisting surface's 60 1/s.
    damping_ratio : float or array_like of 3
        zeta of the motor against the spring and the PD's stiffness, whose
        frequency ``sqrt((Kp + K) / B)`` (575 to 1000 rad/s with the
        defaults) lies near the joints' modes (the links against motors
        held still: 510 to 920 rad/s along the paper's circle, 450 to 760
        with its payload): the PD's damping is all that damps them. 0.5
        by default.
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
        return _pd_gains(self.motor_inertia, self.joint_stiffness,
                         self.bandwidth, self.damping_ratio)[0]

    @property
    def damping_gain(self):
        """Kd = 2 zeta sqrt((Kp + K) B) per joint, N m s/rad."""
        return _pd_gains(self.motor_inertia, self.joint_stiffness,
                         self.bandwidth, self.damping_ratio)[1]


@njit(cache=True)
def _pd_gains(motor_inertia, joint_stiffness, bandwidth, damping_ratio):
    """``Kp = B w^2`` and ``Kd = 2 zeta sqrt((Kp + K) B)``, per joint or
    of all three (the kernel's and :class:`MotorPDParams`' one
    definition)."""
    stiffness_gain = motor_inertia * bandwidth * bandwidth
    return stiffness_gain, 2.0 * damping_ratio * np.sqrt(
        (stiffness_gain + joint_stiffness) * motor_inertia)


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
        stiffness_gain, damping_gain = _pd_gains(inertia, stiffness,
                                                 bandwidth, p[_PD_ZETA + i])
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

    ``tau = B theta_d'' + K (theta_d - q_d) - Kp e - Kd e'``, no integral
    action: a torque missing from the feed-forward stays as a static offset
    (after the paper's payload, -0.21 / -0.40 mrad on joints 2 / 3). The
    output ``S = e' + w e`` uses the PD's bandwidth w (``pd_bandwidth``,
    150 1/s by default), not the super-twisting surface's beta.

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
    params = MotorPDParams.replaced(params, **overrides)
    from .system import KernelSystem
    return KernelSystem(params, update=None, output=motor_pd_output,
                        inputs=_controller_inputs() + signals("q_d"),
                        outputs=signals("tau") + signals("S"), name=name,
                        feedthrough=True)


@dataclasses.dataclass(frozen=True)
class RigidParams(BlockParams):
    """The blocks of :func:`rigid_idm` and :func:`rigid_observer` have no
    parameters."""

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
    """Create the "IDM" that ignores the joints: ``theta_d = q_d``.

    It drops the IDM's whole spring deflection ``K^-1 (M(q_d) q_d'' + C
    q_d' + G(q_d) + J^T n F_ff)``: the motors are sent to the link
    reference, with no gravity, contact-force or link-inertia term. With
    :func:`rigid_observer` it makes the ``rigid`` controller of ``flexforce
    compare`` (see :mod:`~flexforce.blocks.baselines`): not a rigid-model
    design such as computed torque, which would feed G(q) and M(q) q''
    forward, but the super-twisting law with the link side left to its
    integral term.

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
    """Create the link "estimate" that ignores the joints: ``q_hat = theta``.

    With it the super-twisting controller's spring term ``K (theta -
    q_hat)`` is identically 0, so its torque has no spring, gravity or
    contact-force part at all (see :func:`rigid_idm`); at rest the links
    then sit ``K^-1 (G(q) + J(q)^T f)`` short of q_d, the load held by
    the integral term w.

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
