"""High-gain observer of the link states, paper eqs. (10) to (14).

design.md section 8. With the motor angle and speed measured,
``y1 = theta`` and ``y2 = theta'``, and the coordinates ``z1 = K^-1 B
theta'``, ``z2 = q``, ``z3 = q'``, the flexible-joint plant reads::

    z1' = z2 - y1 + K^-1 tau                 (B theta'' = tau - K (theta - q))
    z2' = z3
    z3' = Psi(z2, z3, y1) = M(z2)^-1 [K (y1 - z2) - J(z2)^T f
                                      - C(z2, z3) z3 - G(z2)]
    y2  = B^-1 K z1

(f is the force on the environment, so the links feel -J^T f). The
observer copies these equations and corrects them with the innovation::

    zhat' = A zhat + g(zbar, y1, tau) + Gamma Kbar_G (y2 - B^-1 K zhat1)

with ``Kbar_G = K_G K^-1 B`` and ``Gamma = diag(G I, G^2 I, G^3 I)``.
Because ``y2 - B^-1 K zhat1 = B^-1 K (z1 - zhat1)``, the correction is
``Gamma K_G (z1 - zhat1)``: the linear part of the error dynamics is
``A - Gamma K_G C``, whose characteristic polynomial per joint is
``s^3 + G k1 s^2 + G^2 k2 s + G^3 k3``, the K_G polynomial with its roots
scaled by G. The error dynamics also carry Psi's Jacobian, and with
stiff joints that is not small: at rest it is about ``-M^-1 K``, and in
each eigenvector of ``M^-1 K`` (eigenvalue w^2) the polynomial becomes
``s^3 + G k1 s^2 + (G^2 k2 + w^2) s + G^3 k3 + G k1 w^2``. The springs
count beside the gains unless ``G^2 >> k1 w^2 / k3``. For the PUMA 560
at rest at the circle's first point (w = 530, 620, 890 rad/s) and the
default K_G, ``k1 w^2 / k3`` is 340 to 960, so at the default G = 20
(G^2 = 400) the error poles are not a triple pole at -1000 rad/s but
-1945, -1777, -1711, -644 +- 812j, -612 +- 914j and -528 +- 1212j
rad/s: the slowest error decays at about 530 1/s. ``zbar`` saturates
the estimates inside Psi (eq. 14) with the known bounds ``|q'| < M_s``
and ``|theta - q| < N_s``, which limits how far the peaking of the
estimates during the transient reaches into the model.

The observer has its own nominal model (robot, K, B, gravity), separate
from the plant's, so that model mismatch and the unmodelled payload can be
studied; it never includes a payload. A model error delta = Psi_true -
Psi_nominal biases the estimates: at rest the linear error dynamics
settle at ``e1 = (G^3 k3 I - G k1 S)^-1 delta``, ``q - q_hat = G k1 e1``
and ``q' - q_hat' = G^2 k2 e1`` (S = d Psi / d q, about ``-M^-1 K``). For
the task's 2 kg payload at the circle's first point that is (0.03, 0.65,
1.16) 1e-5 rad and (0.03, 0.65, 1.16) 1e-2 rad/s: the speed estimate's
bias is G k2 / k1 = 1000 1/s times the angle's.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np
from numba import njit

from .params import BlockParams, Layout, as_vector, check_flag, signals
from .plant import JOINT_STIFFNESS, MOTOR_INERTIA
from .robot import (GRAVITY, PUMA560, ROBOT_VECTOR_SIZE, RobotModel, dot3,
                    forward_dynamics_pose)

__all__ = ["ObserverParams", "high_gain_observer", "observer_update",
           "observer_output", "observer_initial_state"]


@dataclasses.dataclass(frozen=True)
class ObserverParams(BlockParams):
    """Parameters of the high-gain observer (keys ``obs_*``).

    Parameters
    ----------
    gain : float
        High gain G, >= 1. The error poles tend to G times `poles` as G
        grows; at moderate G the joint springs move them (see the module
        notes: at the default G = 20 the slowest decays at about 530 1/s,
        not 1000). A large G makes the diagram stiff.
    poles : float or array_like of 3
        Roots of ``s^3 + k1 s^2 + k2 s + k3``, which fix K_G = [k1 I; k2 I;
        k3 I]: three negative reals, or one negative real and a
        complex-conjugate pair with negative real part. A scalar puts all
        three roots there. Default: all at -50, so k = 150, 7500, 125000.
        A scenario file writes a complex pole as a string:
        ``poles = ["-40+30j", "-40-30j", -50]``.
    speed_bound : float
        M_s, rad/s, > 0: the bound on the norm of q' used by the
        saturation of eq. 14.
    deflection_bound : float
        N_s, rad, > 0: the bound on the norm of theta - q.
    saturate : bool
        Use the saturations of eq. 14 (True) or feed the raw estimates to
        the model (False).
    joint_stiffness : float or array_like of 3
        Nominal K, N m/rad, > 0.
    motor_inertia : float or array_like of 3
        Nominal B, kg m^2, > 0.
    gravity : array_like of 3
        Nominal gravity vector in the base frame, m/s^2.
    robot : RobotModel
        Nominal links (no payload).

    Notes
    -----
    In the packed vector the poles are stored as the coefficients
    ``k1, k2, k3`` (:attr:`coefficients`), which is what the kernel uses.
    """

    prefix: ClassVar[str] = "obs_"
    layout: ClassVar[Layout] = Layout(
        ("gain", 1), ("poles", 3), ("speed_bound", 1),
        ("deflection_bound", 1), ("saturate", 1), ("joint_stiffness", 3),
        ("motor_inertia", 3), ("gravity", 3), ("robot", ROBOT_VECTOR_SIZE))

    gain: float = 20.0
    poles: object = (-50.0, -50.0, -50.0)
    speed_bound: float = 5.0
    deflection_bound: float = 0.02
    saturate: bool = True
    joint_stiffness: object = JOINT_STIFFNESS
    motor_inertia: object = MOTOR_INERTIA
    gravity: object = GRAVITY
    robot: RobotModel = PUMA560

    def __post_init__(self):
        for name, bounds in (("gain", dict(minimum=1.0)),
                             ("speed_bound", dict(positive=True)),
                             ("deflection_bound", dict(positive=True))):
            object.__setattr__(self, name, float(as_vector(
                self.key(name), getattr(self, name), 1, **bounds)[0]))
        object.__setattr__(self, "poles", _hurwitz_poles(self.key("poles"),
                                                         self.poles))
        object.__setattr__(self, "saturate", check_flag(
            self.key("saturate"), self.saturate))
        for name in ("joint_stiffness", "motor_inertia"):
            object.__setattr__(self, name, as_vector(
                self.key(name), getattr(self, name), 3, positive=True))
        object.__setattr__(self, "gravity",
                           as_vector(self.key("gravity"), self.gravity, 3))
        if not isinstance(self.robot, RobotModel):
            raise ValueError(f"{self.key('robot')}: must be a RobotModel, "
                             f"got {self.robot!r}")

    @property
    def coefficients(self):
        """``(k1, k2, k3)`` of ``s^3 + k1 s^2 + k2 s + k3`` from the poles."""
        return np.real(np.poly(self.poles))[1:]

    def packed_field(self, name):
        if name == "poles":
            return self.coefficients
        if name == "robot":
            return self.robot.as_array()
        return super().packed_field(name)


def _hurwitz_poles(key, value):
    """Validate three Hurwitz poles closed under conjugation."""
    accepted = ("three negative reals, or a negative real and a "
                "complex-conjugate pair with negative real part")
    try:
        poles = np.asarray(value, dtype=complex)
    except (TypeError, ValueError):
        raise ValueError(f"{key}: must be {accepted}, got {value!r}") from None
    if poles.ndim == 0:
        poles = np.full(3, complex(poles))
    if poles.shape != (3,):
        raise ValueError(f"{key}: must be {accepted}, got shape "
                         f"{poles.shape}: {value!r}")
    if not np.all(np.isfinite(poles)):
        raise ValueError(f"{key}: must be finite, got {value!r}")
    if np.any(poles.real >= 0):
        raise ValueError(f"{key}: K_G is not Hurwitz, every pole needs a "
                         f"negative real part, got {value!r}")
    scale = float(np.max(np.abs(poles)))
    complex_poles = poles[np.abs(poles.imag) > 1e-12 * scale]
    # Of three poles, none or two are complex, and the two are conjugates:
    # checking each against its conjugate's presence alone lets (a, a,
    # conj a) through, whose polynomial has complex coefficients.
    if complex_poles.size not in (0, 2) or (
            complex_poles.size == 2 and abs(complex_poles[0]
                                            - np.conj(complex_poles[1]))
            > 1e-9 * scale):
        raise ValueError(f"{key}: complex poles must come in one conjugate "
                         f"pair, got {value!r}")
    stored = poles.real.copy() if complex_poles.size == 0 else poles.copy()
    stored.setflags(write=False)
    return stored


_L = ObserverParams.layout
_GAIN, _KG, _MS, _NS = _L.start["gain"], _L.start["poles"], \
    _L.start["speed_bound"], _L.start["deflection_bound"]
_SAT, _K, _B = _L.start["saturate"], _L.start["joint_stiffness"], \
    _L.start["motor_inertia"]
_G, _ROBOT = _L.start["gravity"], _L.start["robot"]


@njit(cache=True)
def _saturated(theta, q_hat, dq_hat, p):
    """``zbar2, zbar3`` of eq. 14: estimates clipped to the known bounds.

    The deflection ``theta - q_hat`` and the speed ``dq_hat`` are scaled
    back onto their balls as vectors (direction kept); a zero vector is
    inside the ball and passes unchanged.
    """
    deflection = np.empty(3)
    for i in range(3):
        deflection[i] = theta[i] - q_hat[i]
    deflection_scale, speed_scale = 1.0, 1.0
    if p[_SAT] != 0.0:
        size = math.sqrt(dot3(deflection, deflection))
        if size > p[_NS]:
            deflection_scale = p[_NS] / size
        size = math.sqrt(dot3(dq_hat, dq_hat))
        if size > p[_MS]:
            speed_scale = p[_MS] / size
    q_bar, dq_bar = np.empty(3), np.empty(3)
    for i in range(3):
        q_bar[i] = theta[i] - deflection[i] * deflection_scale
        dq_bar[i] = dq_hat[i] * speed_scale
    return q_bar, dq_bar


@njit(cache=True)
def observer_update(t, x, u, p):
    """State derivative of the observer, zhat'.

    Parameters
    ----------
    t : float
    x : ndarray, shape (9,)
        ``zhat1 = K^-1 B theta'`` estimate, ``q_hat``, ``dq_hat``.
    u : ndarray, shape (12,)
        ``theta, dtheta, tau, f`` (f: force on the environment).
    p : ndarray
        :meth:`ObserverParams.pack <flexforce.blocks.params.BlockParams.pack>`.
    """
    theta, force = u[0:3], u[9:12]
    robot = p[_ROBOT:_ROBOT + ROBOT_VECTOR_SIZE]
    q_bar, dq_bar = _saturated(theta, x[3:6], x[6:9], p)
    spring = np.empty(3)
    for i in range(3):
        spring[i] = p[_K + i] * (theta[i] - q_bar[i])
    psi = forward_dynamics_pose(robot, 0.0, q_bar, dq_bar, spring,
                                p[_G:_G + 3], force)
    gain = p[_GAIN]
    dx = np.empty(9)
    for i in range(3):
        z1_hat, q_hat, dq_hat = x[i], x[3 + i], x[6 + i]
        dtheta, tau = u[3 + i], u[6 + i]
        stiffness, inertia = p[_K + i], p[_B + i]
        # Kbar_G (y2 - B^-1 K zhat1) = K_G K^-1 B (y2 - B^-1 K zhat1)
        innovation = (inertia / stiffness) * dtheta - z1_hat
        dx[i] = (q_hat - theta[i] + tau / stiffness
                 + gain * p[_KG] * innovation)
        dx[3 + i] = dq_hat + gain ** 2 * p[_KG + 1] * innovation
        dx[6 + i] = psi[i] + gain ** 3 * p[_KG + 2] * innovation
    return dx


@njit(cache=True)
def observer_output(t, x, u, p):
    """Outputs ``q_hat, dq_hat`` (no feedthrough)."""
    y = np.empty(6)
    for i in range(6):
        y[i] = x[3 + i]
    return y


def observer_initial_state(theta, dtheta, q_guess=None, dq_guess=None,
                           params=None):
    """Observer state that starts from the measurements.

    Parameters
    ----------
    theta, dtheta : array_like of 3
        Measured motor angles and speeds.
    q_guess, dq_guess : array_like of 3, optional
        Initial link angle and speed estimates; ``theta`` and ``dtheta``
        (a rigid-joint guess) by default.
    params : ObserverParams, optional
        Supplies the nominal K and B of ``z1 = K^-1 B theta'``.

    Returns
    -------
    ndarray, shape (9,)
        ``zhat1 = K^-1 B dtheta``, ``q_hat``, ``dq_hat``.

    Raises
    ------
    ValueError
        If a vector is not 3 finite numbers or `params` is not an
        ObserverParams; the message names the argument.
    """
    params = ObserverParams() if params is None else params
    if not isinstance(params, ObserverParams):
        raise ValueError(f"params: must be an ObserverParams, got "
                         f"{params!r}")
    theta = as_vector("theta", theta, 3)
    dtheta = as_vector("dtheta", dtheta, 3)
    q_hat = theta if q_guess is None else as_vector("q_guess", q_guess, 3)
    dq_hat = dtheta if dq_guess is None else as_vector("dq_guess",
                                                       dq_guess, 3)
    return np.concatenate([params.motor_inertia / params.joint_stiffness
                           * dtheta, q_hat, dq_hat])


def high_gain_observer(params=None, name="observer", **overrides):
    """Create the high-gain observer as a NonlinearIOSystem.

    Parameters
    ----------
    params : ObserverParams, optional
        Defaults of design.md sections 8 and 12.
    name : str, optional
        System name.
    **overrides
        Fields of :class:`ObserverParams` to change, e.g. ``gain=30``.

    Returns
    -------
    KernelSystem
        Inputs ``theta[0..2], dtheta[0..2], tau[0..2], f[0..2]``; states
        ``z1_hat[0..2]`` (estimate of ``K^-1 B theta'``), ``q_hat[0..2]``,
        ``dq_hat[0..2]``; outputs ``q_hat[0..2], dq_hat[0..2]``. Its
        params are the ``obs_*`` keys. Start it with
        :func:`observer_initial_state`.

    Examples
    --------
    >>> observer = high_gain_observer(gain=20)
    >>> observer.nstates, observer.ninputs, observer.noutputs
    (9, 12, 6)
    """
    params = ObserverParams.replaced(params, **overrides)
    from .system import KernelSystem
    return KernelSystem(
        params, update=observer_update, output=observer_output,
        inputs=(signals("theta") + signals("dtheta") + signals("tau")
                + signals("f")),
        outputs=signals("q_hat") + signals("dq_hat"),
        states=signals("z1_hat") + signals("q_hat") + signals("dq_hat"),
        name=name, feedthrough=False)
