"""The super-twisting motor controller: paper eqs. (15)-(23), design.md sec. 9.

Per joint, with the motor tracking error ``e = theta - theta_d``::

    S    = beta e + e'
    tau  = B (-beta e' + theta_d'') + K (theta - q_hat)
           - lambda |S|^(1/2) sgn - w
    w'   = alpha sgn

The first two terms are the equivalent control: they cancel the motor's
inertia along the reference and the spring torque as the observer sees it
(q_hat); the last two are the super-twisting term. ``sgn`` is an input: the
switching block ("sign") turns S into the plain sign, a boundary-layer
``sat(S / phi)`` or the fuzzy sign.

Closing the loop with the motor equation ``b theta'' + K (theta - q) = tau +
...`` (b the true motor inertia) gives, per joint::

    b S' = -lambda |S|^(1/2) sgn(S) - w + d(t)

where the lumped perturbation ``d`` collects what the equivalent control
gets wrong: the spring-torque estimation error ``K (q - q_hat)``, joint
damping and motor friction (which the controller does not model), and the
mismatch between the controller's B and K and the plant's. In the
coordinates ``x1 = S``, ``x2 = (d - w) / b`` this is the perturbed
super-twisting algorithm ``x1' = -k1 |x1|^(1/2) sgn(x1) + x2``, ``x2' = -k2
sgn(x1) + d' / b`` with ``k1 = lambda / b``, ``k2 = alpha / b``; its
convergence hinges on a bound ``L >= |d'| / b``, which :func:`check_gains`
tests the gains against.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np
from numba import njit

from .params import BlockParams, Layout, as_vector, signals
from .plant import JOINT_STIFFNESS, MOTOR_INERTIA

__all__ = ["SuperTwistingParams", "super_twisting", "super_twisting_update",
           "super_twisting_output", "sliding_variable", "equivalent_control",
           "twisting_term", "twisting_rate", "check_gains", "GainCheck",
           "GainReport"]


@dataclasses.dataclass(frozen=True)
class SuperTwistingParams(BlockParams):
    """Parameters of the super-twisting controller (keys ``stc_*``).

    Every field is a scalar (the same for all joints) or one value per
    joint.

    Parameters
    ----------
    beta : float or array_like of 3
        Slope of the sliding surface ``S = beta e + e'``, 1/s, > 0.
    lam : float or array_like of 3
        lambda, gain of the ``|S|^(1/2)`` term, N m (s/rad)^(1/2), > 0;
        key ``stc_lambda``.
    alpha : float or array_like of 3
        Gain of the integral term, ``w' = alpha sgn``, N m/s, > 0.
    motor_inertia : float or array_like of 3
        The controller's model of the reflected motor inertia B, kg m^2,
        > 0; the plant's value by default. Set it apart from
        ``plant_motor_inertia`` to study model mismatch.
    joint_stiffness : float or array_like of 3
        The controller's model of the joint stiffness K, N m/rad, > 0; the
        plant's value by default.
    """

    prefix: ClassVar[str] = "stc_"
    renamed: ClassVar[dict] = {"lam": "lambda"}
    layout: ClassVar[Layout] = Layout(
        ("beta", 3), ("lam", 3), ("alpha", 3), ("motor_inertia", 3),
        ("joint_stiffness", 3))

    beta: object = 60.0
    lam: object = 40.0
    alpha: object = 600.0
    motor_inertia: object = MOTOR_INERTIA
    joint_stiffness: object = JOINT_STIFFNESS

    def __post_init__(self):
        for name in ("beta", "lam", "alpha", "motor_inertia",
                     "joint_stiffness"):
            object.__setattr__(self, name, as_vector(
                self.key(name), getattr(self, name), 3, positive=True))


_L = SuperTwistingParams.layout
_BETA, _LAMBDA, _ALPHA = (_L.start[name] for name in ("beta", "lam", "alpha"))
_B, _K = _L.start["motor_inertia"], _L.start["joint_stiffness"]

# Input offsets, in the order of the factory's ``inputs``.
_THETA, _DTHETA, _THETA_D, _DTHETA_D, _DDTHETA_D, _Q_HAT, _SGN = (
    3 * i for i in range(7))


@njit(cache=True)
def sliding_variable(beta, error, error_rate):
    """Sliding variable ``S = beta e + e'`` (scalars or arrays)."""
    return beta * error + error_rate


@njit(cache=True)
def equivalent_control(motor_inertia, joint_stiffness, beta, error_rate,
                       ddtheta_d, theta, q_hat):
    """Motor torque that holds ``S' = 0`` on the nominal model.

    ``B (-beta e' + theta_d'') + K (theta - q_hat)``: it makes the motor
    follow ``theta'' = theta_d'' - beta e'`` against the spring torque as
    estimated from the observer's link angle ``q_hat``.
    """
    return (motor_inertia * (ddtheta_d - beta * error_rate)
            + joint_stiffness * (theta - q_hat))


@njit(cache=True)
def twisting_term(lam, sliding, sgn, w):
    """Super-twisting torque ``-lambda |S|^(1/2) sgn - w``.

    `sgn` is the switching function's value (the plain sign of S, or a
    smoothed one) and `w` the integral state of :func:`twisting_rate`.
    """
    return -lam * math.sqrt(abs(sliding)) * sgn - w


@njit(cache=True)
def twisting_rate(alpha, sgn):
    """Rate ``w' = alpha sgn`` of the super-twisting integral state."""
    return alpha * sgn


@njit(cache=True)
def super_twisting_update(t, x, u, p):
    """State derivative ``w'[0..2]`` of the controller.

    Parameters
    ----------
    t : float
    x : ndarray, shape (3,)
        w.
    u : ndarray, shape (21,)
        ``theta, dtheta, theta_d, dtheta_d, ddtheta_d, q_hat, sgn``.
    p : ndarray
        ``SuperTwistingParams.pack()``.
    """
    dx = np.empty(3)
    for i in range(3):
        dx[i] = twisting_rate(p[_ALPHA + i], u[_SGN + i])
    return dx


@njit(cache=True)
def super_twisting_output(t, x, u, p):
    """Outputs ``tau[0..2], S[0..2]``.

    Arguments as in :func:`super_twisting_update`.
    """
    y = np.empty(6)
    for i in range(3):
        beta, theta = p[_BETA + i], u[_THETA + i]
        error_rate = u[_DTHETA + i] - u[_DTHETA_D + i]
        sliding = sliding_variable(beta, theta - u[_THETA_D + i], error_rate)
        y[i] = (equivalent_control(p[_B + i], p[_K + i], beta, error_rate,
                                   u[_DDTHETA_D + i], theta, u[_Q_HAT + i])
                + twisting_term(p[_LAMBDA + i], sliding, u[_SGN + i], x[i]))
        y[3 + i] = sliding
    return y


def super_twisting(params=None, name="controller", **overrides):
    """Create the super-twisting motor controller as a NonlinearIOSystem.

    Parameters
    ----------
    params : SuperTwistingParams, optional
        Defaults of design.md section 12 (beta = 60, lambda = 40, alpha =
        600 on every joint) and the plant's B and K.
    name : str, optional
        System name.
    **overrides
        Fields of :class:`SuperTwistingParams` to change, e.g.
        ``alpha=(600, 900, 600)``.

    Returns
    -------
    KernelSystem
        Inputs ``theta, dtheta`` (measured motor angles and rates),
        ``theta_d, dtheta_d, ddtheta_d`` (from the IDM), ``q_hat`` (from the
        observer) and ``sgn`` (from the switching block), each ``[0..2]``;
        states ``w[0..2]``; outputs ``tau[0..2]`` (motor torque) and
        ``S[0..2]`` (sliding variable, for the switching block and for
        logging). The output depends on the input at the same instant.
        Its params are the ``stc_*`` keys.

    See Also
    --------
    check_gains : Convergence certificates for lambda and alpha.

    Examples
    --------
    >>> controller = super_twisting(lam=50.0)
    >>> controller.nstates, controller.ninputs, controller.noutputs
    (3, 21, 6)
    >>> controller.params["stc_lambda"]
    array([50., 50., 50.])
    """
    params = SuperTwistingParams.replaced(params, **overrides)
    inputs = []
    for signal in ("theta", "dtheta", "theta_d", "dtheta_d", "ddtheta_d",
                   "q_hat", "sgn"):
        inputs += signals(signal)
    from .system import KernelSystem
    return KernelSystem(
        params, update=super_twisting_update, output=super_twisting_output,
        inputs=inputs, outputs=signals("tau") + signals("S"),
        states=signals("w"), name=name, feedthrough=True)


@dataclasses.dataclass(frozen=True)
class GainCheck:
    """Both convergence certificates for one joint.

    Attributes
    ----------
    joint : int
    k1, k2 : float
        ``lambda / b`` and ``alpha / b``.
    bound : float
        L, the bound on ``|d'| / b``.
    levant : bool
        Levant's sufficient condition holds.
    levant_k1_min : float
        Smallest k1 that Levant's condition accepts at this k2 (inf when
        ``k2 <= L``).
    moreno_osorio : bool
        The Moreno-Osorio Lyapunov condition holds.
    moreno_osorio_k2_min : float
        k2 must exceed this at this k1.
    """

    joint: int
    k1: float
    k2: float
    bound: float
    levant: bool
    levant_k1_min: float
    moreno_osorio: bool
    moreno_osorio_k2_min: float

    def __str__(self):
        def verdict(ok):
            return "satisfied" if ok else "VIOLATED"
        if math.isinf(self.levant_k1_min):
            levant = f"k2 = {self.k2:.4g} <= L"
        else:
            levant = (f"k2 > L {'and' if self.levant else 'but'} "
                      f"k1 = {self.k1:.4g} {'>=' if self.levant else '<'} "
                      f"{self.levant_k1_min:.4g}")
        moreno = (f"k2 = {self.k2:.4g} {'>' if self.moreno_osorio else '<='} "
                  f"3L + 2L^2/k1^2 = {self.moreno_osorio_k2_min:.4g}")
        return (f"joint {self.joint} (k1 = {self.k1:.4g}, k2 = {self.k2:.4g}, "
                f"L = {self.bound:.4g}): Levant {verdict(self.levant)} "
                f"({levant}); Moreno-Osorio {verdict(self.moreno_osorio)} "
                f"({moreno})")


@dataclasses.dataclass(frozen=True)
class GainReport:
    """The result of :func:`check_gains`: one :class:`GainCheck` per joint.

    Iterate over it or index it for the joints; :attr:`levant` and
    :attr:`moreno_osorio` give the verdicts as boolean arrays.
    """

    joints: tuple

    @property
    def levant(self):
        """Levant's condition per joint, boolean array."""
        return np.array([check.levant for check in self.joints])

    @property
    def moreno_osorio(self):
        """The Moreno-Osorio condition per joint, boolean array."""
        return np.array([check.moreno_osorio for check in self.joints])

    def __iter__(self):
        return iter(self.joints)

    def __getitem__(self, index):
        return self.joints[index]

    def __len__(self):
        return len(self.joints)

    def __str__(self):
        return "\n".join(str(check) for check in self.joints)


def check_gains(lam, alpha, b, L):
    """Test super-twisting gains against two convergence certificates.

    With ``k1 = lam / b`` and ``k2 = alpha / b``, the sliding variable obeys
    the perturbed super-twisting algorithm (see the module docstring)::

        x1' = -k1 |x1|^(1/2) sgn(x1) + x2,    x2' = -k2 sgn(x1) + rho(t),
        |rho| = |d'| / b <= L

    with ``x1 = S``. Two sufficient conditions for ``S = S' = 0`` to be
    reached in finite time are reported separately; neither is necessary,
    and they accept different gains. Both are for the plain sign, ``sgn =
    sign(S)``: with the boundary layer or the fuzzy sign, sgn differs from
    sign(S) inside ``|S| < phi``, and neither certificate covers the motion
    there.

    - Levant's condition (design.md section 9)::

          k2 > L   and   k1^2 >= 4 L (k2 + L) / (k2 - L)

    - The Moreno-Osorio Lyapunov condition (J. A. Moreno and M. Osorio,
      "A Lyapunov approach to second-order sliding mode controllers and
      observers", 47th IEEE CDC, 2008, pp. 2856-2861; and "Strict Lyapunov
      functions for the super-twisting algorithm", IEEE TAC 57(4), 2012,
      pp. 1035-1040). For perturbations ``x1' = ... + rho1``, ``x2' = ... +
      rho2`` bounded as ``|rho1| <= delta1 |x1|^(1/2)`` and ``|rho2| <=
      delta2``, the quadratic-form Lyapunov function ``V = zeta^T P zeta``,
      ``zeta = (|x1|^(1/2) sgn(x1), x2)``, proves finite-time convergence
      when::

          k1 > 2 delta1,
          k2 > k1 (5 delta1 k1 + 6 delta2 + 4 (delta1 + delta2 / k1)^2)
               / (2 (k1 - 2 delta1))

      Here the perturbation enters only the second equation (``rho1 = 0``,
      so ``delta1 = 0``, ``delta2 = L``), and the condition reduces to
      ``k2 > 3 L + 2 L^2 / k1^2`` (k1 > 0 always holds).

    Parameters
    ----------
    lam, alpha : float or array_like
        Controller gains lambda and alpha, N m (s/rad)^(1/2) and N m/s,
        > 0.
    b : float or array_like
        The true motor inertia (the control gain of ``S'``), kg m^2, > 0;
        e.g. :data:`~flexforce.blocks.plant.MOTOR_INERTIA`.
    L : float or array_like
        Bound on ``|d'| / b``, rad/s^3, >= 0, where d is the motor-side
        lumped perturbation torque: what the equivalent control leaves
        uncancelled, chiefly the spring-torque estimation error ``K (q -
        q_hat)``, so that ``L`` is about ``K |q' - q_hat'| / b``, plus the
        rates of unmodelled joint damping and viscous motor friction and of
        any mismatch between the controller's B, K and the plant's. Coulomb
        friction steps by ``2 F_c`` whenever theta' changes sign, which no
        finite L bounds: each reversal restarts the convergence from a new
        x2, outside what the check certifies.

    Returns
    -------
    GainReport
        One :class:`GainCheck` per joint, after broadcasting the four
        arguments to one 1-D shape.

    Raises
    ------
    ValueError
        If an argument is empty, not finite, breaks its bound, or the
        arguments do not broadcast; the message names the argument.

    Examples
    --------
    >>> report = check_gains(40.0, 600.0, 1.0, 100.0)
    >>> bool(report[0].levant), bool(report[0].moreno_osorio)
    (True, True)
    """
    arrays = {}
    for name, value, bound in (("lam", lam, "positive"),
                               ("alpha", alpha, "positive"),
                               ("b", b, "positive"), ("L", L, "nonnegative")):
        try:
            array = np.atleast_1d(np.asarray(value, dtype=float))
        except (TypeError, ValueError):
            raise ValueError(f"{name}: must be a number or an array of "
                             f"numbers, got {value!r}") from None
        if array.ndim != 1:
            raise ValueError(f"{name}: must be a number or a 1-D array (one "
                             f"value per joint), got shape {array.shape}")
        if array.size == 0:
            raise ValueError(f"{name}: must hold at least one value (one "
                             f"per joint), got {value!r}")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{name}: must be finite, got {value!r}")
        if bound == "positive" and np.any(array <= 0):
            raise ValueError(f"{name}: must be > 0, got {value!r}")
        if bound == "nonnegative" and np.any(array < 0):
            raise ValueError(f"{name}: must be >= 0, got {value!r}")
        arrays[name] = array
    try:
        lam, alpha, b, L = np.broadcast_arrays(*arrays.values())
    except ValueError:
        shapes = ", ".join(f"{k} {v.shape}" for k, v in arrays.items())
        raise ValueError(f"lam, alpha, b, L: must broadcast to one shape "
                         f"(one value per joint), got {shapes}") from None
    k1, k2 = lam / b, alpha / b
    # k2 <= L fails outright: no k1 is enough.
    with np.errstate(divide="ignore", invalid="ignore"):
        levant_k1_sq_min = np.where(k2 > L, 4 * L * (k2 + L) / (k2 - L),
                                    np.inf)
    levant = k1 ** 2 >= levant_k1_sq_min
    levant_k1_min = np.sqrt(levant_k1_sq_min)
    moreno_k2_min = 3 * L + 2 * L ** 2 / k1 ** 2
    moreno = k2 > moreno_k2_min
    return GainReport(tuple(
        GainCheck(joint=i, k1=float(k1[i]), k2=float(k2[i]),
                  bound=float(L[i]), levant=bool(levant[i]),
                  levant_k1_min=float(levant_k1_min[i]),
                  moreno_osorio=bool(moreno[i]),
                  moreno_osorio_k2_min=float(moreno_k2_min[i]))
        for i in range(k1.size)))
