"""Reference shaping and inverse kinematics of Figure 4, design.md §6.

The force correction moves the desired contact point along the wall
normal n::

    x_cd = p_d + dx n,      x_cd^(k) = p_d^(k) + dx^(k) n,   k = 1..4

and ``q_d = IKM(x_cd)`` is the closed-form inverse kinematics of the wrist
centre (:func:`~flexforce.blocks.robot.inverse_kinematics_pose`).

The inner loop needs q_d's derivatives up to the fourth. They follow
exactly from the Taylor jet of x_cd: with ``X_k = x_cd^(k) / k!``, ``q_0 =
IK(X_0)`` and ``J_0 = J(q_0)``, coefficient k of ``p(q_0 + q_1 s + ... +
q_k s^k)`` is ``J_0 q_k`` plus terms in ``q_1 .. q_{k-1}`` only, so::

    r_k = [p(q_0 + ... + q_{k-1} s^{k-1})]_k      q_k = J_0^-1 (X_k - r_k)

and ``q_d^(k) = k! q_k``
(:func:`~flexforce.blocks.robot.inverse_kinematics_jet`, one order at a
time on the same frames). This is exact (no finite differences, no filter
on q_d), so the block adds no lag: the only delay between the force loop
and q_d is the dx filter's group delay 4 / w_f on dx alone
(:mod:`flexforce.blocks.force_pi`), while the circle p_d enters
undelayed. A fourth-order filter on q_d as a whole would delay the circle
by the same 4 / w_f and cost millimetres of tracking.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np
from numba import njit

from .params import BlockParams, Layout, as_vector, check_flag, signals
from .robot import (IK_OK, PUMA560, ROBOT_VECTOR_SIZE, RobotModel,
                    check_inverse_kinematics_structure,
                    inverse_kinematics_failure, inverse_kinematics_jet,
                    inverse_kinematics_pose, wrist_jacobian_pose)

__all__ = ["IKMParams", "ikm", "ikm_output", "check_path", "ORDERS"]

ORDERS = ("", "d", "dd", "ddd", "dddd")
"""Prefixes of a signal and its time derivatives 1 to 4 (``ddq_d``, ...)."""

_FACTORIAL = np.array([1.0, 1.0, 2.0, 6.0, 24.0])


def unit_vector(key, value):
    """Return `value` as a read-only unit 3-vector.

    Raises
    ------
    ValueError
        If `value` is not 3 finite numbers or is zero; the message names
        `key`.
    """
    vector = as_vector(key, value, 3)
    length = float(np.linalg.norm(vector))
    if length < 1e-12:
        raise ValueError(f"{key}: must be a nonzero vector, got {value!r}")
    vector = vector / length
    vector.setflags(write=False)
    return vector


def check_robot(key, value):
    """Return `value` if it is a RobotModel, else raise a ValueError."""
    if not isinstance(value, RobotModel):
        raise ValueError(f"{key}: must be a RobotModel, got {value!r}")
    return value


@dataclasses.dataclass(frozen=True)
class IKMParams(BlockParams):
    """Parameters of the IKM (keys ``ikm_*``).

    Parameters
    ----------
    robot : RobotModel
        The controller's nominal kinematics, of the PUMA 560's structure
        (:func:`~flexforce.blocks.robot.check_inverse_kinematics_structure`).
    right : bool
        Right-handed arm branch of the inverse kinematics.
    elbow_up : bool
        Elbow-up branch.
    normal : array_like of 3
        Wall normal n along which dx moves the reference; normalised here.
        The diagram builder sets it equal to the wall's ``env_normal``.
    max_condition : float
        Largest 2-norm condition number of the Jacobian accepted along the
        path by :func:`check_path`, >= 1.
    """

    prefix: ClassVar[str] = "ikm_"
    layout: ClassVar[Layout] = Layout(
        ("robot", ROBOT_VECTOR_SIZE), ("right", 1), ("elbow_up", 1),
        ("normal", 3), ("max_condition", 1))

    robot: RobotModel = PUMA560
    right: bool = True
    elbow_up: bool = True
    normal: object = (1.0, 0.0, 0.0)
    max_condition: float = 50.0

    def __post_init__(self):
        check_robot(self.key("robot"), self.robot)
        check_inverse_kinematics_structure(self.key("robot"), self.robot)
        for name in ("right", "elbow_up"):
            object.__setattr__(self, name, check_flag(self.key(name),
                                                      getattr(self, name)))
        object.__setattr__(self, "normal",
                           unit_vector(self.key("normal"), self.normal))
        object.__setattr__(self, "max_condition", float(as_vector(
            self.key("max_condition"), self.max_condition, 1,
            minimum=1.0)[0]))

    def packed_field(self, name):
        if name == "robot":
            return self.robot.as_array()
        return super().packed_field(name)


_L = IKMParams.layout
_ROBOT, _RIGHT, _ELBOW = (_L.start["robot"], _L.start["right"],
                          _L.start["elbow_up"])
_NORMAL = _L.start["normal"]


@njit(cache=True)
def _any_nonzero(values):
    for value in values:
        if value != 0.0:
            return True
    return False


@njit(cache=True)
def ikm_output(t, x, u, p):
    """Outputs ``q_d`` and its derivatives 1 to 4 (15 values).

    Parameters
    ----------
    t : float
    x : ndarray, shape (0,)
    u : ndarray, shape (20,)
        ``p_d, dp_d, ddp_d, dddp_d, ddddp_d`` (each 3), then ``dx,
        dx_d1 .. dx_d4``.
    p : ndarray
        :meth:`IKMParams.pack <flexforce.blocks.params.BlockParams.pack>`.

    Returns
    -------
    ndarray, shape (15,)
        All NaN when x_cd is out of reach (kernels cannot raise), so that
        the simulators' divergence checks stop the run. The path is checked
        when the block is built (:func:`check_path`), so this happens only
        when the force loop drives x_cd beyond the checked penetration
        range. Under python-control a NaN output spreads to every signal of
        the interconnection (its connection matrix multiplies it by zeros)
        and ``input_output_response`` stops with "algebraic loop detected".

    Notes
    -----
    python-control's ``interconnect`` evaluates each block once with all
    internal signals at zero before it propagates them. All-zero inputs ask
    for the base origin, which is never a valid target (it lies inside the
    shoulder-offset cylinder), so for them the kernel returns zeros rather
    than NaN, which would poison that first sweep of every step.
    """
    y = np.zeros(15)
    if not _any_nonzero(u):
        return y
    robot = p[_ROBOT:_ROBOT + ROBOT_VECTOR_SIZE]
    normal = p[_NORMAL:_NORMAL + 3]
    # Normalised Taylor coefficients of x_cd.
    target = np.empty((3, 5))
    for k in range(5):
        for i in range(3):
            target[i, k] = ((u[3 * k + i] + u[15 + k] * normal[i])
                            / _FACTORIAL[k])
    jet, _ = inverse_kinematics_jet(robot, target, p[_RIGHT] > 0.5,
                                    p[_ELBOW] > 0.5)
    for k in range(5):
        for i in range(3):
            y[3 * k + i] = _FACTORIAL[k] * jet[i, k]
    return y


def check_path(params, path, penetration_range=(-0.05, 0.05)):
    """Check that the IKM is well defined along a path and its offsets.

    Every point of `path`, shifted along the normal by offsets that cover
    `penetration_range` (in steps of at most 5 mm, both ends included),
    must be reachable on the chosen branch, with a Jacobian condition
    number at most ``max_condition``; consecutive points (path order) must
    not jump by more than pi on any joint (a branch cut of the closed-form
    solution would make q_d jump by 2 pi).

    Parameters
    ----------
    params : IKMParams
    path : array_like, shape (N, 3)
        Desired contact points on the undeformed wall, in path order, m.
    penetration_range : (float, float), optional
        Smallest and largest dx expected, m.

    Returns
    -------
    float
        The largest condition number met.

    Raises
    ------
    ValueError
        Naming the first bad point, its offset and the reason.
    """
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] != 3 or path.shape[0] == 0:
        raise ValueError(f"path: must have shape (N, 3), got shape "
                         f"{path.shape}")
    finite = np.all(np.isfinite(path), axis=1)
    if not np.all(finite):
        i = int(np.argmin(finite))
        raise ValueError(f"path: must be finite, got "
                         f"{np.array2string(path[i], precision=4)} at path "
                         f"point {i}")
    if np.shape(penetration_range) != (2,):
        raise ValueError(f"penetration_range: must be (low, high) in m, "
                         f"got {penetration_range!r}")
    low, high = as_vector("penetration_range", penetration_range, 2)
    if low > high:
        raise ValueError(f"penetration_range: must be (low, high) with "
                         f"low <= high, got {penetration_range!r}")
    offsets = np.linspace(low, high, max(2, math.ceil((high - low) / 5e-3)
                                         + 1))
    # The per-pose kernels, with the argument types ikm_output gives them,
    # so that building a diagram compiles little the IKM does not need
    # anyway (wrist_jacobian_pose is a thin wrapper over its kinematics).
    robot = np.array(params.robot.as_array())
    worst = 1.0
    for offset in offsets:
        points = path + offset * params.normal
        shifted = f"the path shifted by dx = {offset:+.4f} m along ikm_normal"
        q = np.empty_like(points)
        jacobians = np.empty((len(points), 3, 3))
        for i, point in enumerate(points):
            q[i], status = inverse_kinematics_pose(
                robot, point.copy(), params.right, params.elbow_up)
            if status != IK_OK:
                raise ValueError(
                    f"{shifted}: p: the point "
                    f"{np.array2string(point, precision=4)} m (path point "
                    f"{i}) {inverse_kinematics_failure(status, robot)}")
            jacobians[i] = wrist_jacobian_pose(robot, q[i])
        condition = np.linalg.cond(jacobians)
        i = int(np.argmax(condition))
        if condition[i] > params.max_condition:
            raise ValueError(
                f"{shifted}: at path point {i} "
                f"{np.array2string(points[i], precision=4)} m the arm is "
                f"too near a singularity, the Jacobian's condition number "
                f"{condition[i]:.4g} exceeds {params.key('max_condition')} "
                f"= {params.max_condition:g}")
        worst = max(worst, float(condition[i]))
        jumps = np.flatnonzero(np.any(np.abs(np.diff(q, axis=0)) > math.pi,
                                      axis=1))
        if jumps.size:
            i = jumps[0] + 1
            raise ValueError(
                f"{shifted}: at path point {i} "
                f"{np.array2string(points[i], precision=4)} m the joint "
                f"angles jump by more than pi from the previous point (a "
                f"branch cut of the inverse kinematics); the path must not "
                f"cross it")
    return worst


def ikm(params=None, name="ikm", path=None, penetration_range=(-0.05, 0.05),
        **overrides):
    """Create the reference shaping and IKM as a static NonlinearIOSystem.

    Parameters
    ----------
    params : IKMParams, optional
    name : str, optional
    path : array_like, shape (N, 3), optional
        Points of the desired path, e.g.
        :func:`~flexforce.blocks.reference.circle_points`; when given, the
        path is checked with :func:`check_path` now, so that a bad path is
        an error when the diagram is built, never in a simulation.
    penetration_range : (float, float), optional
        Range of dx over which the path is checked, m.
    **overrides
        Fields of :class:`IKMParams` to change.

    Returns
    -------
    KernelSystem
        Inputs ``p_d, dp_d, ddp_d, dddp_d, ddddp_d`` (each ``[0..2]``) and
        ``dx, dx_d1 .. dx_d4``; outputs ``q_d, dq_d, ddq_d, dddq_d,
        ddddq_d`` (each ``[0..2]``), exact derivatives of each other. No
        state; feedthrough.

    Raises
    ------
    ValueError
        If a parameter is invalid or the path fails :func:`check_path`.

    Notes
    -----
    The block adds no lag of its own; dx reaches it through the force PI's
    filter, whose group delay is 4 / w_f (27 ms at 150 rad/s).
    """
    params = IKMParams.replaced(params, **overrides)
    if path is not None:
        check_path(params, path, penetration_range)
    inputs = []
    for order in ORDERS:
        inputs += signals(f"{order}p_d")
    inputs += ["dx", "dx_d1", "dx_d2", "dx_d3", "dx_d4"]
    outputs = []
    for order in ORDERS:
        outputs += signals(f"{order}q_d")
    from .system import KernelSystem
    return KernelSystem(params, update=None, output=ikm_output,
                        inputs=inputs, outputs=outputs, name=name,
                        feedthrough=True)
