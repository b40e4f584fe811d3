"""Rigid-link model of the PUMA 560's first three joints, wrist locked.

The robot is data: :class:`RobotModel` holds a standard Denavit-Hartenberg
table and the links' inertial parameters, and :data:`PUMA560` is the
default of design.md section 2. Joints 4 to 6 are locked at zero, so links
4 to 6 ride on link 3 and are lumped into it once, when the model is made.

The dynamics come from one recursive Newton-Euler pass (:func:`rnea_pose`),
which gives ``M(q) ddq + C(q, dq) dq + G(q) + J(q)^T f`` in one sweep (f,
a force at the wrist centre, enters the backward sweep); the mass matrix,
the Coriolis vector, gravity and the contact torques are that pass with
parts switched off. The kinematics of the contact point (the wrist
centre) are evaluated on truncated Taylor series ("jets"), so that one
function gives the position, the velocity ``J dq``, ``J'(q, dq) dq`` and,
in :mod:`flexforce.blocks.ikm`, exact fourth derivatives of the inverse
kinematics; the Jacobian matrix comes from the transforms of one
order-0 pass.

Every ``*_pose`` function is compiled with numba and works on one pose;
the public functions take ``q`` of shape ``(..., 3)`` and loop over the
leading axes in compiled code. The engine calls the ``*_pose`` kernels.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from numba import njit

from .params import as_trailing, as_vector

__all__ = [
    "RobotModel", "PUMA560", "GRAVITY", "ROBOT_VECTOR_SIZE",
    "mass_matrix", "coriolis", "coriolis_matrix", "gravity",
    "inverse_dynamics", "forward_dynamics", "wrist_position",
    "wrist_velocity", "wrist_jacobian", "wrist_jacobian_dot",
    "inverse_kinematics", "inverse_kinematics_pose",
    "check_inverse_kinematics_structure",
    "inverse_kinematics_jet", "jacobian_condition", "rnea_pose",
]

GRAVITY = (0.0, 0.0, -9.81)
"""Default gravity vector in the base frame, m/s^2."""

# Packed robot vector (see RobotModel.as_array): DH a, d, alpha of joints
# 1-3, the wrist-centre offset d4 along z3, then link masses, centres of
# mass (3x3, row per link) and inertias about the centres (3x6: xx yy zz
# xy yz xz), all in the link frames, links 4-6 lumped into link 3; last the
# cosines and sines of the twists, which every kinematic pass needs.
_A, _D, _ALPHA, _D4 = 0, 3, 6, 9
_MASS, _COM, _INERTIA = 10, 13, 22
_COS_ALPHA, _SIN_ALPHA = 40, 43
ROBOT_VECTOR_SIZE = 46


def _dh_transform(a, d, alpha, theta):
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def _inertia_matrix(six):
    xx, yy, zz, xy, yz, xz = six
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


@dataclasses.dataclass(frozen=True)
class RobotModel:
    """Kinematic and inertial data of a six-joint arm, standard DH.

    Only joints 1 to 3 move; joints 4 to 6 are locked at zero and their
    links are lumped into link 3 (:meth:`as_array`). The wrist centre,
    where the contact force and the payload act, is frame 4's origin,
    which needs ``a4 = 0``. The dynamics and kinematics take any other DH
    table; the closed-form :func:`inverse_kinematics`, and with it the
    IKM and a scenario's task, need the PUMA structure
    (:func:`check_inverse_kinematics_structure`).

    Parameters
    ----------
    name : str
        Model name.
    a, d, alpha : sequence of 6 float
        DH link lengths (m), offsets (m) and twists (rad), the Robotics
        Toolbox's ``a``, ``d``, ``alpha`` of a ``DHRobot`` (no joint
        offsets: q = 0 is the DH zero pose).
    mass : sequence of 6 float
        Link masses, kg, >= 0 (the Toolbox's ``m``).
    com : 6 sequences (x, y, z)
        Centre of mass of each link in its own frame, m (``r``).
    inertia : 6 sequences (xx, yy, zz, xy, yz, xz)
        Inertia of each link about its centre of mass, in its frame, kg
        m^2, positive semidefinite (``I``, same order).

    Raises
    ------
    ValueError
        Naming the field (``robot.mass``, ``robot.inertia[2]``, ...) when
        a field has the wrong shape, is not finite, or breaks a bound.

    Notes
    -----
    The fields are stored as tuples of floats. The inertias are the
    links' alone: motor armature inertia is a separate parameter of the
    flexible-joint plant (design.md section 2).

    Examples
    --------
    A heavier forearm, from the default model:

    >>> import dataclasses
    >>> heavy = dataclasses.replace(
    ...     PUMA560, name="heavy forearm",
    ...     mass=(0.0, 17.4, 6.0, 0.82, 0.34, 0.09))
    >>> heavy.mass[2]
    6.0
    """

    name: str
    a: tuple
    d: tuple
    alpha: tuple
    mass: tuple
    com: tuple
    inertia: tuple

    def __post_init__(self):
        if not isinstance(self.name, str):
            raise ValueError(f"robot.name: must be a string, got "
                             f"{self.name!r}")
        # The fields are stored as tuples of floats: lists from a TOML
        # file would make the model unhashable and mutable behind its
        # packed vector, and a scalar, which as_vector would broadcast,
        # has no entry per link to index.
        for field in ("a", "d", "alpha", "mass"):
            value = getattr(self, field)
            vector = as_vector(f"robot.{field}", value, 6,
                               nonnegative=field == "mass")
            if np.ndim(value) == 0:
                raise ValueError(f"robot.{field}: must be a list of 6 "
                                 f"numbers, one per link, got {value!r}")
            object.__setattr__(self, field, tuple(float(v) for v in vector))
        for field in ("com", "inertia"):
            width = 3 if field == "com" else 6
            try:
                values = np.asarray(getattr(self, field), dtype=float)
            except (TypeError, ValueError):
                values = np.empty(0)   # ragged or not numbers
            if values.shape != (6, width) or not np.all(np.isfinite(values)):
                raise ValueError(
                    f"robot.{field}: must be 6 rows of {width} finite "
                    f"numbers, got {getattr(self, field)!r}")
            object.__setattr__(self, field, tuple(
                tuple(float(v) for v in row) for row in values))
        if self.a[3] != 0.0:
            # Frame 4's origin, the wrist centre at q4 = 0, is (a4, 0, d4)
            # in frame 3; the kinematics, the contact force and the
            # payload take it at (0, 0, d4).
            raise ValueError(
                f"robot.a[3]: must be 0 (a spherical wrist: the wrist "
                f"centre, where the contact force and the payload act, is "
                f"d4 along z3), got {self.a[3]!r}")
        for i, six in enumerate(self.inertia):
            eig = np.linalg.eigvalsh(_inertia_matrix(six))
            if eig[0] < -1e-12:
                raise ValueError(
                    f"robot.inertia[{i}]: must be positive semidefinite, "
                    f"got {six!r}")

    def scaled(self, mass_factor):
        """Return the model with every link mass and inertia scaled.

        Parameters
        ----------
        mass_factor : float
            Factor > 0, e.g. 1.1 for a model whose masses are 10% high.
        """
        factor = float(as_vector("mass_factor", mass_factor, 1,
                                 positive=True)[0])
        return dataclasses.replace(
            self, name=f"{self.name} (masses x{factor:g})",
            mass=tuple(m * factor for m in self.mass),
            inertia=tuple(tuple(i * factor for i in six)
                          for six in self.inertia))

    @functools.cached_property
    def _packed(self):
        link3 = np.eye(4)
        mass3, first_moment, inertia_origin = 0.0, np.zeros(3), np.zeros((3, 3))
        # Lump links 3-6 into link 3's frame: sum masses and first moments,
        # and inertias about frame 3's origin (parallel axis), then move the
        # total back to the lumped centre of mass.
        for i in range(2, 6):
            if i > 2:
                link3 = link3 @ _dh_transform(self.a[i], self.d[i],
                                              self.alpha[i], 0.0)
            rot, origin = link3[:3, :3], link3[:3, 3]
            m = self.mass[i]
            c = rot @ np.asarray(self.com[i]) + origin
            inertia = rot @ _inertia_matrix(self.inertia[i]) @ rot.T
            mass3 += m
            first_moment += m * c
            inertia_origin += inertia + m * (c @ c * np.eye(3) - np.outer(c, c))
        com3 = first_moment / mass3 if mass3 > 0 else np.zeros(3)
        inertia3 = inertia_origin - mass3 * (com3 @ com3 * np.eye(3)
                                             - np.outer(com3, com3))
        masses = [self.mass[0], self.mass[1], mass3]
        coms = [self.com[0], self.com[1], com3]
        inertias = [_inertia_matrix(self.inertia[0]),
                    _inertia_matrix(self.inertia[1]), inertia3]
        vec = np.zeros(ROBOT_VECTOR_SIZE)
        vec[_A:_A + 3] = self.a[:3]
        vec[_D:_D + 3] = self.d[:3]
        vec[_ALPHA:_ALPHA + 3] = self.alpha[:3]
        vec[_COS_ALPHA:_COS_ALPHA + 3] = np.cos(self.alpha[:3])
        vec[_SIN_ALPHA:_SIN_ALPHA + 3] = np.sin(self.alpha[:3])
        vec[_D4] = self.d[3]
        vec[_MASS:_MASS + 3] = masses
        vec[_COM:_COM + 9] = np.ravel(coms)
        for k, inertia in enumerate(inertias):
            vec[_INERTIA + 6 * k:_INERTIA + 6 * k + 6] = [
                inertia[0, 0], inertia[1, 1], inertia[2, 2],
                inertia[0, 1], inertia[1, 2], inertia[0, 2]]
        vec.setflags(write=False)
        return vec

    def as_array(self):
        """Return the packed vector that the compiled kernels read.

        Links 4 to 6, locked at zero, are lumped into link 3: masses and
        first moments add, inertias combine by the parallel-axis theorem.
        """
        return self._packed


PUMA560 = RobotModel(
    name="PUMA 560",
    a=(0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0),
    d=(0.67183, 0.0, 0.15005, 0.4318, 0.0, 0.0),
    alpha=(math.pi / 2, 0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, 0.0),
    mass=(0.0, 17.4, 4.8, 0.82, 0.34, 0.09),
    com=((0.0, 0.0, 0.0), (-0.3638, 0.006, 0.2275), (-0.0203, -0.0141, 0.070),
         (0.0, 0.019, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.032)),
    inertia=((0.0, 0.35, 0.0, 0.0, 0.0, 0.0),
             (0.13, 0.524, 0.539, 0.0, 0.0, 0.0),
             (0.066, 0.086, 0.0125, 0.0, 0.0, 0.0),
             (1.8e-3, 1.3e-3, 1.8e-3, 0.0, 0.0, 0.0),
             (0.3e-3, 0.4e-3, 0.3e-3, 0.0, 0.0, 0.0),
             (0.15e-3, 0.15e-3, 0.04e-3, 0.0, 0.0, 0.0)),
)
"""The PUMA 560 of design.md section 2.

Standard DH kinematics and link inertial parameters of Corke and
Armstrong-Helouvry, "A search for consensus among model parameters reported
for the PUMA 560 robot", ICRA 1994, and Armstrong, Khatib and Burdick, "The
explicit dynamic model and inertial parameters of the PUMA 560 arm", ICRA
1986, as tabulated in the Robotics Toolbox's ``Puma560`` (shoulder height
d1 = 0.67183 m). Link inertias only; the reflected motor inertias
``Jm G^2`` are the plant's ``motor_inertia``.
"""


# --------------------------------------------------------------------------
# Recursive Newton-Euler on one pose
# --------------------------------------------------------------------------

# The Newton-Euler pass works on tuples: a vector is a 3-tuple, a 3x3
# matrix a 9-tuple row by row, a link's frame and body tuples of those.
# numba keeps tuples in registers, so the passes allocate nothing: on
# arrays filled per call, a forward-dynamics call (four passes) took 0.93
# to 0.95 us, on tuples 0.79 to 0.84 us, with the same operations in the
# same order (equal results). numba would also send ``@`` on 3x3 arrays to
# BLAS, whose call costs a hundred times the arithmetic.

@njit(cache=True)
def dot3(a, b):
    """Dot product of two 3-vectors."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def _solve_columns(c0, c1, c2, b):
    """Solve ``m x = b`` by Cramer's rule, m given by its columns (3-tuples).

    Returns a 3-tuple, NaN if m is singular or not finite.
    """
    c00 = c1[1] * c2[2] - c2[1] * c1[2]
    c01 = c2[1] * c0[2] - c0[1] * c2[2]
    c02 = c0[1] * c1[2] - c1[1] * c0[2]
    det = c0[0] * c00 + c1[0] * c01 + c2[0] * c02
    if det == 0.0 or not math.isfinite(det):
        return (np.nan, np.nan, np.nan)
    c10 = c2[0] * c1[2] - c1[0] * c2[2]
    c11 = c0[0] * c2[2] - c2[0] * c0[2]
    c12 = c1[0] * c0[2] - c0[0] * c1[2]
    c20 = c1[0] * c2[1] - c2[0] * c1[1]
    c21 = c2[0] * c0[1] - c0[0] * c2[1]
    c22 = c0[0] * c1[1] - c1[0] * c0[1]
    return ((c00 * b[0] + c10 * b[1] + c20 * b[2]) / det,
            (c01 * b[0] + c11 * b[1] + c21 * b[2]) / det,
            (c02 * b[0] + c12 * b[1] + c22 * b[2]) / det)


@njit(cache=True)
def _triple(v):
    """The first three entries of an array as a 3-tuple."""
    return (v[0], v[1], v[2])


@njit(cache=True)
def _array(v):
    """A 3-tuple as a new array."""
    out = np.empty(3)
    for i in range(3):
        out[i] = v[i]
    return out


@njit(cache=True)
def solve3(m, b):
    """Solve ``m x = b`` for a 3x3 array by Cramer's rule (NaN if singular)."""
    return _array(_solve_columns((m[0, 0], m[1, 0], m[2, 0]),
                                 (m[0, 1], m[1, 1], m[2, 1]),
                                 (m[0, 2], m[1, 2], m[2, 2]), _triple(b)))


@njit(cache=True)
def _frame(robot, k, angle):
    """DH frame of joint k at `angle`: ``(R_k, p*_k)``.

    R_k (a 9-tuple, row by row) rotates frame k to frame k-1; p*_k is the
    origin of frame k seen from frame k-1, in frame k coordinates (``p*``
    of Luh, Walker and Paul).
    """
    ct, st = math.cos(angle), math.sin(angle)
    ca, sa = robot[_COS_ALPHA + k], robot[_SIN_ALPHA + k]
    a, d = robot[_A + k], robot[_D + k]
    return ((ct, -st * ca, st * sa, st, ct * ca, -ct * sa, 0.0, sa, ca),
            (a, d * sa, d * ca))


@njit(cache=True)
def _frames(robot, q):
    """The DH frames of the three joints at pose q."""
    return (_frame(robot, 0, q[0]), _frame(robot, 1, q[1]),
            _frame(robot, 2, q[2]))


@njit(cache=True)
def _link_body(robot, k):
    """Mass properties of link k: ``(centre of mass, inertia, mass)``.

    The centre of mass is in frame k, the inertia (a 9-tuple) about it.
    """
    base = _INERTIA + 6 * k
    xx, yy, zz = robot[base], robot[base + 1], robot[base + 2]
    xy, yz, xz = robot[base + 3], robot[base + 4], robot[base + 5]
    com = (robot[_COM + 3 * k], robot[_COM + 3 * k + 1],
           robot[_COM + 3 * k + 2])
    return com, (xx, xy, xz, xy, yy, yz, xz, yz, zz), robot[_MASS + k]


@njit(cache=True)
def _shifted_inertia(inertia, mass, r0, r1, r2):
    """``inertia + mass (|r|^2 E - r r^T)``: parallel-axis shift by r."""
    rr = r0 * r0 + r1 * r1 + r2 * r2
    return (inertia[0] + mass * (rr - r0 * r0), inertia[1] - mass * r0 * r1,
            inertia[2] - mass * r0 * r2, inertia[3] - mass * r0 * r1,
            inertia[4] + mass * (rr - r1 * r1), inertia[5] - mass * r1 * r2,
            inertia[6] - mass * r0 * r2, inertia[7] - mass * r1 * r2,
            inertia[8] + mass * (rr - r2 * r2))


@njit(cache=True)
def _bodies(robot, payload):
    """Mass properties of the three links, the payload folded into link 3.

    The payload, a point mass at the wrist centre ((0, 0, d4) in frame 3),
    moves link 3's centre of mass, and its inertia moves to the new centre
    by the parallel-axis theorem.
    """
    last = _link_body(robot, 2)
    if payload != 0.0:
        com, inertia, mass = last
        point_z = robot[_D4]
        total = mass + payload
        c0, c1 = mass * com[0] / total, mass * com[1] / total
        c2 = (mass * com[2] + payload * point_z) / total
        inertia = _shifted_inertia(inertia, mass, com[0] - c0, com[1] - c1,
                                   com[2] - c2)
        inertia = _shifted_inertia(inertia, payload, -c0, -c1, point_z - c2)
        last = ((c0, c1, c2), inertia, total)
    return _link_body(robot, 0), _link_body(robot, 1), last


@njit(cache=True)
def _cross(a, b):
    """``a x b`` of two 3-tuples."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0])


@njit(cache=True)
def _add(a, b):
    """``a + b`` of 3-tuples."""
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(cache=True)
def _add3(a, b, c):
    """``a + b + c`` of 3-tuples."""
    return (a[0] + b[0] + c[0], a[1] + b[1] + c[1], a[2] + b[2] + c[2])


@njit(cache=True)
def _times(m, v):
    """``M v`` for a 9-tuple matrix M."""
    return (m[0] * v[0] + m[1] * v[1] + m[2] * v[2],
            m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
            m[6] * v[0] + m[7] * v[1] + m[8] * v[2])


@njit(cache=True)
def _times_transpose(m, v):
    """``M^T v`` for a 9-tuple matrix M: with R_k, a frame-(k-1) vector in
    frame k."""
    return (m[0] * v[0] + m[3] * v[1] + m[6] * v[2],
            m[1] * v[0] + m[4] * v[1] + m[7] * v[2],
            m[2] * v[0] + m[5] * v[1] + m[8] * v[2])


@njit(cache=True)
def _outward(frame, body, w, dw, dv, tip, dq, ddq):
    """One link of the outward sweep.

    From the previous link's angular velocity `w`, angular acceleration
    `dw` and origin acceleration `dv` (gravity included), and the wrist
    force `tip` (all in its frame), the same for link k and the force
    ``F = m (dw x s + w x (w x s) + dv)`` and moment ``N = I dw + w x
    (I w)`` that link k's motion needs.
    """
    rotation, pstar = frame
    com, inertia, mass = body
    # dw_k = R^T (dw + z ddq + w x z dq), w x z = (w_y, -w_x, 0).
    dw = _times_transpose(rotation, (dw[0] + w[1] * dq, dw[1] - w[0] * dq,
                                     dw[2] + ddq))
    w = _times_transpose(rotation, (w[0], w[1], w[2] + dq))
    # dv_k = dw x p* + w x (w x p*) + R^T dv.
    dv = _add3(_times_transpose(rotation, dv), _cross(dw, pstar),
               _cross(w, _cross(w, pstar)))
    tip = _times_transpose(rotation, tip)
    force = _add3(dv, _cross(dw, com), _cross(w, _cross(w, com)))
    force = (mass * force[0], mass * force[1], mass * force[2])
    moment = _add(_times(inertia, dw), _cross(w, _times(inertia, w)))
    return w, dw, dv, tip, force, moment


@njit(cache=True)
def _inward(frame, body, force, moment, f, n):
    """One link of the backward sweep: the force `f` and moment `n` (about
    the frame's origin) that link k-1 exerts on link k, and joint k's torque.
    `f` and `n` come in as link k+1's, already in frame k.
    """
    rotation, pstar = frame
    com = body[0]
    n = _add3(n, _cross(_add(pstar, com), force), moment)
    f = _add(f, force)
    # z_{k-1} in frame k is the last row of R_k.
    return f, n, (n[0] * rotation[6] + n[1] * rotation[7]
                  + n[2] * rotation[8])


@njit(cache=True)
def _to_previous(frame_next, pstar, f, n):
    """Link k+1's `f`, `n` in frame k+1 to frame k, `n` moved to frame k's
    origin: ``n = R (n + (R^T p*_k) x f)``, ``f = R f``."""
    rotation = frame_next[0]
    lever = _times_transpose(rotation, pstar)
    return _times(rotation, f), _times(rotation, _add(n, _cross(lever, f)))


@njit(cache=True)
def _newton_euler(robot, frames, bodies, dq, ddq, gravity_vector,
                  wrist_force):
    """One Newton-Euler pass: the joint torques (a 3-tuple).

    Velocities and accelerations go out from the base, forces and moments
    come back; the force the wrist centre exerts on the environment enters
    link 3 at the start of the backward sweep, which adds
    ``J(q)^T wrist_force``. Vectors are 3-tuples.
    """
    zero = (0.0, 0.0, 0.0)
    dv = (-gravity_vector[0], -gravity_vector[1], -gravity_vector[2])
    w, dw, dv, tip, force0, moment0 = _outward(
        frames[0], bodies[0], zero, zero, dv, wrist_force, dq[0], ddq[0])
    w, dw, dv, tip, force1, moment1 = _outward(
        frames[1], bodies[1], w, dw, dv, tip, dq[1], ddq[1])
    w, dw, dv, tip, force2, moment2 = _outward(
        frames[2], bodies[2], w, dw, dv, tip, dq[2], ddq[2])
    # The wrist centre is at p*_3 + (0, 0, d4) from the origin of frame 2.
    pstar = frames[2][1]
    n = _cross((pstar[0], pstar[1], pstar[2] + robot[_D4]), tip)
    f, n, tau2 = _inward(frames[2], bodies[2], force2, moment2, tip, n)
    f, n = _to_previous(frames[2], frames[1][1], f, n)
    f, n, tau1 = _inward(frames[1], bodies[1], force1, moment1, f, n)
    f, n = _to_previous(frames[1], frames[0][1], f, n)
    f, n, tau0 = _inward(frames[0], bodies[0], force0, moment0, f, n)
    return (tau0, tau1, tau2)


@njit(cache=True)
def rnea_pose(robot, payload, q, dq, ddq, gravity_vector, wrist_force):
    """Joint torques ``M(q) ddq + C(q, dq) dq + G(q) + J(q)^T f`` of one pose.

    Recursive Newton-Euler in link coordinates (standard DH).

    Parameters
    ----------
    robot : ndarray, shape (ROBOT_VECTOR_SIZE,)
        Packed model, :meth:`RobotModel.as_array`.
    payload : float
        Point mass at the wrist centre, kg.
    q, dq, ddq : ndarray, shape (3,)
        Joint angles, rates and accelerations.
    gravity_vector : ndarray, shape (3,)
        Gravity in the base frame; zeros switch G off.
    wrist_force : ndarray, shape (3,)
        Force f that the wrist centre exerts on the environment, base
        frame, N (as the Robotics Toolbox's ``fext``); zeros for none.

    Returns
    -------
    ndarray, shape (3,)
    """
    return _array(_newton_euler(
        robot, _frames(robot, q), _bodies(robot, payload), _triple(dq),
        _triple(ddq), _triple(gravity_vector), _triple(wrist_force)))


@njit(cache=True)
def rnea_poses(robot, payload, q, dq, ddq, gravity_vector, wrist_force):
    """:func:`rnea_pose` of several poses of one arm, shape (n, 3).

    The link bodies are made once for all the poses. `q`, `dq`, `ddq` and
    `wrist_force` have shape (n, 3); `payload` and `gravity_vector` are
    shared.
    """
    bodies = _bodies(robot, payload)
    gravity_vector = _triple(gravity_vector)
    tau = np.empty((q.shape[0], 3))
    for i in range(q.shape[0]):
        torque = _newton_euler(robot, _frames(robot, q[i]), bodies,
                               _triple(dq[i]), _triple(ddq[i]),
                               gravity_vector, _triple(wrist_force[i]))
        for j in range(3):
            tau[i, j] = torque[j]
    return tau


@njit(cache=True)
def _mass_columns(robot, frames, bodies):
    """The columns of M(q): one Newton-Euler pass per unit acceleration."""
    zero = (0.0, 0.0, 0.0)
    return (_newton_euler(robot, frames, bodies, zero, (1.0, 0.0, 0.0),
                          zero, zero),
            _newton_euler(robot, frames, bodies, zero, (0.0, 1.0, 0.0),
                          zero, zero),
            _newton_euler(robot, frames, bodies, zero, (0.0, 0.0, 1.0),
                          zero, zero))


@njit(cache=True)
def mass_matrix_pose(robot, payload, q):
    """Link inertia matrix M(q) of one pose, shape (3, 3)."""
    columns = _mass_columns(robot, _frames(robot, q),
                            _bodies(robot, payload))
    mass = np.empty((3, 3))
    for j in range(3):
        for i in range(3):
            mass[i, j] = columns[j][i]
    return mass


@njit(cache=True)
def forward_dynamics_pose(robot, payload, q, dq, torque, gravity_vector,
                          wrist_force):
    """Link accelerations ``M^-1 (torque - C dq - G - J^T f)`` of one pose.

    `wrist_force` is the force the wrist centre exerts on the environment,
    as in :func:`rnea_pose`. Non-finite inputs give NaN rather than an
    error: a kernel cannot raise inside a compiled loop, and the
    simulators' divergence checks stop the run on the NaN.
    """
    frames, bodies = _frames(robot, q), _bodies(robot, payload)
    c0, c1, c2 = _mass_columns(robot, frames, bodies)
    bias = _newton_euler(robot, frames, bodies, _triple(dq), (0.0, 0.0, 0.0),
                         _triple(gravity_vector), _triple(wrist_force))
    return _array(_solve_columns(c0, c1, c2, (
        torque[0] - bias[0], torque[1] - bias[1], torque[2] - bias[2])))


# --------------------------------------------------------------------------
# Kinematics of the wrist centre on Taylor jets
# --------------------------------------------------------------------------
# A jet holds normalised Taylor coefficients f_k = f^(k)(0) / k! along its
# last axis; products are Cauchy products, truncated at the jet's length.

@njit(cache=True)
def _jet_column(robot, q_jet, n, frames, sincos):
    """Coefficient `n` of the link sines and cosines and of the frames.

    The transform from the base to each frame is a 3x4 matrix of jets:
    ``frames[k + 1] = frames[k] A_k`` with the DH link
    ``A = [[c, -ca s, sa s, a c], [s, ca c, -sa c, a s], [0, sa, ca, d]]``
    and, last, the move to the wrist centre (0, 0, d4), of which only the
    position column is kept. Coefficient n needs those below it only, so
    a jet can be built, or solved for, one order at a time.

    Parameters
    ----------
    robot : ndarray, shape (ROBOT_VECTOR_SIZE,)
    q_jet : ndarray, shape (3, K)
        Joint jet; coefficients up to `n` are read.
    n : int
    frames : ndarray, shape (5, 3, 4, K)
        ``frames[0]`` is the identity; coefficient n of the others is
        written.
    sincos : ndarray, shape (3, 2, K)
        Jets of sin q_k and cos q_k; coefficient n is written.
    """
    # Indexed in full rather than through views, which would each cost a
    # reference count in this innermost code.
    for k in range(3):
        if n == 0:
            sincos[k, 0, 0] = math.sin(q_jet[k, 0])
            sincos[k, 1, 0] = math.cos(q_jet[k, 0])
        else:
            # (sin a)' = cos a a',  (cos a)' = -sin a a', coefficient-wise.
            sn = cn = 0.0
            for j in range(1, n + 1):
                sn += j * q_jet[k, j] * sincos[k, 1, n - j]
                cn -= j * q_jet[k, j] * sincos[k, 0, n - j]
            sincos[k, 0, n], sincos[k, 1, n] = sn / n, cn / n
        ca, sa = robot[_COS_ALPHA + k], robot[_SIN_ALPHA + k]
        a, d = robot[_A + k], robot[_D + k]
        for i in range(3):
            fc = fs = gc = gs = 0.0
            for m in range(n + 1):
                s, c = sincos[k, 0, n - m], sincos[k, 1, n - m]
                fc += frames[k, i, 0, m] * c
                fs += frames[k, i, 0, m] * s
                gc += frames[k, i, 1, m] * c
                gs += frames[k, i, 1, m] * s
            third = frames[k, i, 2, n]
            frames[k + 1, i, 0, n] = fc + gs
            frames[k + 1, i, 1, n] = ca * (gc - fs) + sa * third
            frames[k + 1, i, 2, n] = sa * (fs - gc) + ca * third
            frames[k + 1, i, 3, n] = (a * (fc + gs) + d * third
                                      + frames[k, i, 3, n])
    d4 = robot[_D4]
    for i in range(3):
        frames[4, i, 3, n] = d4 * frames[3, i, 2, n] + frames[3, i, 3, n]


# Order 0 as a run-time int64: a literal 0 would make numba compile
# _jet_column a second time, specialised to it.
_FIRST_ORDER = np.int64(0)


@njit(cache=True)
def _jet_workspace(order):
    """Frames and sine/cosine jets for :func:`_jet_column`."""
    frames = np.zeros((5, 3, 4, order))
    for i in range(3):
        frames[0, i, i, 0] = 1.0
    return frames, np.empty((3, 2, order))


@njit(cache=True)
def wrist_position_jet(robot, q_jet):
    """Taylor jet of the wrist-centre position along a joint jet.

    Parameters
    ----------
    robot : ndarray, shape (ROBOT_VECTOR_SIZE,)
    q_jet : ndarray, shape (3, K)
        Normalised Taylor coefficients of the joint angles.

    Returns
    -------
    ndarray, shape (3, K)
        Normalised Taylor coefficients of the position; ``[:, 0]`` is
        p(q), ``[:, 1]`` is J dq, ``2 [:, 2]`` is J ddq + J'(q, dq) dq.
    """
    order = q_jet.shape[1]
    frames, sincos = _jet_workspace(order)
    for n in range(order):
        _jet_column(robot, q_jet, n, frames, sincos)
    return frames[4, :, 3, :]


@njit(cache=True)
def wrist_position_pose(robot, q):
    """Wrist-centre position p(q) of one pose."""
    return wrist_position_jet(robot, q.reshape(3, 1))[:, 0]


@njit(cache=True)
def wrist_velocity_pose(robot, q, dq):
    """Position p and velocity J(q) dq of the wrist centre, one pose."""
    jet = np.empty((3, 2))
    for i in range(3):
        jet[i, 0] = q[i]
        jet[i, 1] = dq[i]
    out = wrist_position_jet(robot, jet)
    return out[:, 0], out[:, 1]


@njit(cache=True)
def _jacobian_from_frames(frames):
    """J(q) from the order-0 transforms of :func:`_jet_column`.

    Column j is ``z_j x (p - o_j)`` in the base frame (revolute joints),
    with z_j and o_j the axis and origin of ``frames[j]``, the transform
    from the base to frame j, and p the wrist centre.
    """
    jac = np.empty((3, 3))
    for j in range(3):
        r0 = frames[4, 0, 3, 0] - frames[j, 0, 3, 0]
        r1 = frames[4, 1, 3, 0] - frames[j, 1, 3, 0]
        r2 = frames[4, 2, 3, 0] - frames[j, 2, 3, 0]
        z0, z1, z2 = frames[j, 0, 2, 0], frames[j, 1, 2, 0], frames[j, 2, 2, 0]
        jac[0, j] = z1 * r2 - z2 * r1
        jac[1, j] = z2 * r0 - z0 * r2
        jac[2, j] = z0 * r1 - z1 * r0
    return jac


@njit(cache=True)
def wrist_jacobian_pose(robot, q):
    """Translational Jacobian J(q) of the wrist centre, shape (3, 3).

    From the transforms of one order-0 pass of the jet kinematics, instead
    of one jet per column.
    """
    frames, sincos = _jet_workspace(1)
    _jet_column(robot, q.reshape(3, 1), _FIRST_ORDER, frames, sincos)
    return _jacobian_from_frames(frames)


@njit(cache=True)
def wrist_jacobian_dot_pose(robot, q, dq):
    """The vector J'(q, dq) dq of one pose."""
    jet = np.zeros((3, 3))
    for i in range(3):
        jet[i, 0] = q[i]
        jet[i, 1] = dq[i]
    position = wrist_position_jet(robot, jet)
    out = np.empty(3)
    for i in range(3):
        out[i] = 2.0 * position[i, 2]
    return out


# Codes returned by inverse_kinematics_pose in place of a solution.
IK_OK, IK_INSIDE_SHOULDER, IK_OUT_OF_REACH, IK_NOT_FINITE = 0, 1, 2, 3


@njit(cache=True)
def inverse_kinematics_pose(robot, p, right, elbow_up):
    """Closed-form joint angles that put the wrist centre at `p`.

    Returns
    -------
    q : ndarray, shape (3,)
    status : int
        IK_OK, or why the point has no solution (then q is NaN).
    """
    d1, a2, a3 = robot[_D + 0], robot[_A + 1], robot[_A + 2]
    d3, d4 = robot[_D + 2], robot[_D4]
    q = np.empty(3)
    for i in range(3):
        q[i] = np.nan
    if not (math.isfinite(p[0]) and math.isfinite(p[1])
            and math.isfinite(p[2])):
        return q, IK_NOT_FINITE
    planar_sq = p[0] * p[0] + p[1] * p[1] - d3 * d3
    if planar_sq < 0.0:
        return q, IK_INSIDE_SHOULDER
    # (p_x, p_y) is Rz(q1) (rho, -d3); rho > 0 is the right-handed arm.
    rho = math.sqrt(planar_sq) if right else -math.sqrt(planar_sq)
    q[0] = math.atan2(p[1], p[0]) - math.atan2(-d3, rho)
    height = p[2] - d1
    # In the arm plane (rho, height) = a2 (c2, s2) + L (cos, sin)(q2+q3+phi)
    forearm = math.sqrt(a3 * a3 + d4 * d4)
    phi = math.atan2(d4, a3)
    reach_sq = rho * rho + height * height
    cos_elbow = (reach_sq - a2 * a2 - forearm * forearm) / (2.0 * a2 * forearm)
    if cos_elbow > 1.0 or cos_elbow < -1.0:
        q[0] = np.nan
        return q, IK_OUT_OF_REACH
    elbow = math.acos(cos_elbow)
    # The elbow lies above the shoulder-wrist line when the forearm turns
    # clockwise from the upper arm for a right-handed arm, and the mirror.
    if elbow_up == right:
        elbow = -elbow
    q[2] = elbow - phi
    q[1] = (math.atan2(height, rho)
            - math.atan2(forearm * math.sin(elbow),
                         a2 + forearm * math.cos(elbow)))
    return q, IK_OK


@njit(cache=True)
def inverse_kinematics_jet(robot, target, right, elbow_up):
    """Joint jet that moves the wrist centre along a position jet.

    Order 0 is the closed-form :func:`inverse_kinematics_pose`. Order k of
    the position is ``J(q_0) q_k + r_k``, where ``r_k`` collects the terms
    in the joint coefficients below k: it is coefficient k of the jet with
    ``q_k`` still zero, so ``q_k = J(q_0)^-1 (X_k - r_k)``, exactly, one
    order at a time on the same frames.

    Parameters
    ----------
    robot : ndarray, shape (ROBOT_VECTOR_SIZE,)
    target : ndarray, shape (3, K)
        Normalised Taylor coefficients X_k of the wrist-centre path.
    right, elbow_up : bool
        The branch, as in :func:`inverse_kinematics_pose`.

    Returns
    -------
    q_jet : ndarray, shape (3, K)
        NaN where the point is out of reach or J(q_0) is singular.
    status : int
        Of the closed-form solution.
    """
    order = target.shape[1]
    q_jet = np.zeros((3, order))
    # A contiguous copy: the same compiled variant as check_path's calls.
    point = np.empty(3)
    for i in range(3):
        point[i] = target[i, 0]
    q0, status = inverse_kinematics_pose(robot, point, right, elbow_up)
    for i in range(3):
        q_jet[i, 0] = q0[i]
    if status != IK_OK:
        for i in range(3):
            for n in range(order):
                q_jet[i, n] = np.nan
        return q_jet, status
    frames, sincos = _jet_workspace(order)
    _jet_column(robot, q_jet, _FIRST_ORDER, frames, sincos)
    jac = _jacobian_from_frames(frames)
    residual = np.empty(3)
    for n in range(1, order):
        _jet_column(robot, q_jet, n, frames, sincos)
        for i in range(3):
            residual[i] = target[i, n] - frames[4, i, 3, n]
        step = solve3(jac, residual)
        for i in range(3):
            q_jet[i, n] = step[i]
        if n + 1 < order:
            _jet_column(robot, q_jet, n, frames, sincos)
    return q_jet, status


# --------------------------------------------------------------------------
# Batched public interface
# --------------------------------------------------------------------------
# The batch loops copy each pose's result element by element: assigning an
# array to a slice (``out[i] = pose(...)``) makes numba compile its
# broadcasting and the formatting of its shape-mismatch message, which
# took 4.1 s of a fresh process's first compilation of _jacobian_batch
# against 0.5 s with the loops.

def _owned(array):
    """A writable, C-contiguous float copy of `array`.

    Every array handed to a batch loop is one: numba compiles a loop once
    per combination of its arguments' layouts and read-only flags, and a
    broadcast view or a model's packed vector is read-only while a
    caller's own array is not (the command line's run compiled the
    gravity and Jacobian loops twice, once for each).
    """
    return np.array(array, dtype=float, order="C")


def _robot_vector(robot):
    if isinstance(robot, RobotModel):
        return _owned(robot.as_array())
    vec = np.asarray(robot, dtype=float)
    if vec.shape != (ROBOT_VECTOR_SIZE,):
        raise ValueError(
            f"robot: must be a RobotModel or its packed vector of "
            f"{ROBOT_VECTOR_SIZE} floats, got {robot!r}")
    return _owned(vec)


def _joint_array(name, value):
    return as_trailing(name, value, 3)


def _flatten(*arrays):
    shape = np.broadcast_shapes(*(a.shape[:-1] for a in arrays))
    flat = [_owned(np.broadcast_to(a, shape + (3,))).reshape(-1, 3)
            for a in arrays]
    return shape, flat


@njit(cache=True)
def _rnea_batch(robot, payload, q, dq, ddq, gravity_vector, wrist_force):
    out = np.empty_like(q)
    for i in range(q.shape[0]):
        torque = rnea_pose(robot, payload[i], q[i], dq[i], ddq[i],
                           gravity_vector, wrist_force[i])
        for j in range(3):
            out[i, j] = torque[j]
    return out


@njit(cache=True)
def _mass_matrix_batch(robot, payload, q):
    out = np.empty((q.shape[0], 3, 3))
    for i in range(q.shape[0]):
        mass = mass_matrix_pose(robot, payload[i], q[i])
        for j in range(3):
            for k in range(3):
                out[i, j, k] = mass[j, k]
    return out


@njit(cache=True)
def _forward_dynamics_batch(robot, payload, q, dq, torque, gravity_vector,
                            wrist_force):
    out = np.empty_like(q)
    for i in range(q.shape[0]):
        ddq = forward_dynamics_pose(robot, payload[i], q[i], dq[i],
                                    torque[i], gravity_vector,
                                    wrist_force[i])
        for j in range(3):
            out[i, j] = ddq[j]
    return out


@njit(cache=True)
def _wrist_jet_batch(robot, q_jet):
    out = np.empty_like(q_jet)
    for i in range(q_jet.shape[0]):
        jet = wrist_position_jet(robot, q_jet[i])
        for j in range(3):
            for k in range(q_jet.shape[2]):
                out[i, j, k] = jet[j, k]
    return out


@njit(cache=True)
def _jacobian_batch(robot, q):
    out = np.empty((q.shape[0], 3, 3))
    for i in range(q.shape[0]):
        jacobian = wrist_jacobian_pose(robot, q[i])
        for j in range(3):
            for k in range(3):
                out[i, j, k] = jacobian[j, k]
    return out


@njit(cache=True)
def _ik_batch(robot, p, right, elbow_up):
    out = np.empty_like(p)
    status = np.empty(p.shape[0], dtype=np.int64)
    for i in range(p.shape[0]):
        q, status[i] = inverse_kinematics_pose(robot, p[i], right, elbow_up)
        for j in range(3):
            out[i, j] = q[j]
    return out, status


_VECTOR, _ROWS = "float64[::1]", "float64[:, ::1]"

BATCH_LOOPS = {
    "inverse_kinematics": (_ik_batch,
                           f"({_VECTOR}, {_ROWS}, boolean, boolean)"),
    "inverse_dynamics": (_rnea_batch, f"({_VECTOR}, {_VECTOR}, {_ROWS}, "
                                      f"{_ROWS}, {_ROWS}, {_VECTOR}, "
                                      f"{_ROWS})"),
    "wrist_jacobian": (_jacobian_batch, f"({_VECTOR}, {_ROWS})"),
}
"""The compiled loop behind some public functions and the one numba
signature the function calls it with (it hands the loop writable
C-contiguous copies), so that a helper process can compile it ahead of
use: these three make the task's initial state."""

POSE_FUNCTIONS = {
    "inverse_kinematics": (inverse_kinematics_pose,
                           f"({_VECTOR}, {_VECTOR}, boolean, boolean)"),
    "wrist_jacobian": (wrist_jacobian_pose, f"({_VECTOR}, {_VECTOR})"),
}
"""The per-pose kernels that building an IKM block runs (its path check),
each with the one numba signature it is called with there and in the
IKM's kernel, so that a helper process can compile them while the
builder of a diagram is still importing (``flexforce run`` does)."""


def _payload_array(payload, shape):
    values = np.asarray(payload, dtype=float)
    if not np.all(np.isfinite(values)) or np.any(values < 0):
        raise ValueError(f"payload: must be finite and >= 0 kg, "
                         f"got {payload!r}")
    return _owned(np.broadcast_to(values, shape)).reshape(-1)


def _gravity_vector(g):
    return _owned(as_vector("g", g, 3))


def inverse_dynamics(q, dq, ddq, robot=PUMA560, payload=0.0, g=GRAVITY,
                     wrist_force=(0.0, 0.0, 0.0)):
    """Joint torques ``M(q) ddq + C(q, dq) dq + G(q) + J(q)^T f``.

    Parameters
    ----------
    q, dq, ddq : array_like, shape (..., 3)
        Joint angles (rad), rates and accelerations; leading axes are a
        batch and broadcast against each other.
    robot : RobotModel, optional
        The model, :data:`PUMA560` by default.
    payload : float or array_like, optional
        Point mass at the wrist centre, kg; broadcasts over the batch.
    g : array_like, shape (3,), optional
        Gravity vector in the base frame, m/s^2.
    wrist_force : array_like, shape (..., 3), optional
        Force f that the wrist centre exerts on the environment, base
        frame, N (the Robotics Toolbox's ``fext``, force part).

    Returns
    -------
    ndarray, shape (..., 3)
    """
    q, dq, ddq, force = (_joint_array(n, v) for n, v in
                         (("q", q), ("dq", dq), ("ddq", ddq),
                          ("wrist_force", wrist_force)))
    shape, (q, dq, ddq, force) = _flatten(q, dq, ddq, force)
    out = _rnea_batch(_robot_vector(robot), _payload_array(payload, shape),
                      q, dq, ddq, _gravity_vector(g), force)
    return out.reshape(shape + (3,))


def mass_matrix(q, robot=PUMA560, payload=0.0):
    """Link-only inertia matrix M(q), shape (..., 3, 3).

    The motor (armature) inertia is not included: it is the plant's
    ``motor_inertia`` B (design.md section 2).

    Parameters
    ----------
    q : array_like, shape (..., 3)
    robot : RobotModel, optional
    payload : float or array_like, optional
        Point mass at the wrist centre, kg.
    """
    q = _joint_array("q", q)
    shape, (flat,) = _flatten(q)
    out = _mass_matrix_batch(_robot_vector(robot),
                             _payload_array(payload, shape), flat)
    return out.reshape(shape + (3, 3))


def coriolis(q, dq, robot=PUMA560, payload=0.0):
    """Coriolis and centripetal torques ``C(q, dq) dq``, shape (..., 3)."""
    return inverse_dynamics(q, dq, np.zeros(3), robot, payload, (0, 0, 0))


def coriolis_matrix(q, dq, robot=PUMA560, payload=0.0):
    """The Christoffel-form C(q, dq), shape (..., 3, 3).

    ``C dq`` is a quadratic form in dq whose symmetric bilinear form
    ``Gamma(u, v)`` has the Christoffel symbols as coefficients, so column
    j of C is ``Gamma(e_j, dq)``, recovered exactly by polarisation:
    ``(c(dq + e_j) - c(dq - e_j)) / 4`` with ``c(v) = C(q, v) v``. This C
    makes ``M' - 2C`` skew-symmetric.
    """
    q = _joint_array("q", q)
    dq = _joint_array("dq", dq)
    shape = np.broadcast_shapes(q.shape, dq.shape)
    columns = []
    for j in range(3):
        unit = np.zeros(3)
        unit[j] = 1.0
        columns.append((coriolis(q, dq + unit, robot, payload)
                        - coriolis(q, dq - unit, robot, payload)) / 4.0)
    return np.broadcast_to(np.stack(columns, axis=-1), shape[:-1] + (3, 3))


def gravity(q, robot=PUMA560, payload=0.0, g=GRAVITY):
    """Gravity torques G(q), shape (..., 3)."""
    zero = np.zeros(3)
    return inverse_dynamics(q, zero, zero, robot, payload, g)


def forward_dynamics(q, dq, torque, robot=PUMA560, payload=0.0, g=GRAVITY,
                     wrist_force=(0.0, 0.0, 0.0)):
    """Link accelerations ``M^-1 (torque - C(q, dq) dq - G(q) - J^T f)``.

    The arguments are those of :func:`inverse_dynamics`, with the joint
    torques `torque` in place of `ddq`.
    """
    q, dq, torque, force = (_joint_array(n, v) for n, v in
                            (("q", q), ("dq", dq), ("torque", torque),
                             ("wrist_force", wrist_force)))
    shape, (q, dq, torque, force) = _flatten(q, dq, torque, force)
    out = _forward_dynamics_batch(
        _robot_vector(robot), _payload_array(payload, shape), q, dq, torque,
        _gravity_vector(g), force)
    return out.reshape(shape + (3,))


def _wrist_jet(q_jet, robot):
    q_jet = np.asarray(q_jet, dtype=float)
    flat = _owned(q_jet).reshape((-1,) + q_jet.shape[-2:])
    return _wrist_jet_batch(_robot_vector(robot), flat).reshape(q_jet.shape)


def wrist_position(q, robot=PUMA560):
    """Position p(q) of the wrist centre in the base frame, shape (..., 3)."""
    q = _joint_array("q", q)
    return _wrist_jet(q[..., None], robot)[..., 0]


def wrist_velocity(q, dq, robot=PUMA560):
    """Velocity ``J(q) dq`` of the wrist centre, shape (..., 3)."""
    q, dq = _joint_array("q", q), _joint_array("dq", dq)
    q, dq = np.broadcast_arrays(q, dq)
    return _wrist_jet(np.stack([q, dq], axis=-1), robot)[..., 1]


def wrist_jacobian(q, robot=PUMA560):
    """Translational Jacobian J(q) of the wrist centre, shape (..., 3, 3)."""
    q = _joint_array("q", q)
    shape, (flat,) = _flatten(q)
    return _jacobian_batch(_robot_vector(robot), flat).reshape(shape + (3, 3))


def wrist_jacobian_dot(q, dq, robot=PUMA560):
    """The vector ``J'(q, dq) dq``, shape (..., 3).

    With it, the wrist acceleration is ``J ddq + J'(q, dq) dq``.
    """
    q, dq = _joint_array("q", q), _joint_array("dq", dq)
    q, dq = np.broadcast_arrays(q, dq)
    jet = np.stack([q, dq, np.zeros_like(q)], axis=-1)
    return 2.0 * _wrist_jet(jet, robot)[..., 2]


def jacobian_condition(q, robot=PUMA560):
    """2-norm condition number of J(q), shape (...)."""
    return np.linalg.cond(wrist_jacobian(q, robot))


_IK_REASONS = {
    IK_INSIDE_SHOULDER: "is out of reach: it lies inside the cylinder of "
                        "radius d3 around the shoulder axis",
    IK_OUT_OF_REACH: "is out of reach of the arm",
    IK_NOT_FINITE: "is not finite",
}


# The DH entries that the closed form of inverse_kinematics_pose takes
# as the PUMA 560's, (packed index, name, value, period): with a1 or d2
# nonzero it calls reachable points out of reach; with other twists it
# returns poses that miss the point by up to a metre.
_IK_STRUCTURE = ((_A, "a[0]", 0.0, math.inf), (_D + 1, "d[1]", 0.0, math.inf),
                 (_ALPHA, "alpha[0]", math.pi / 2, 2 * math.pi),
                 (_ALPHA + 1, "alpha[1]", 0.0, 2 * math.pi),
                 (_ALPHA + 2, "alpha[2]", -math.pi / 2, 2 * math.pi))


def check_inverse_kinematics_structure(key, robot):
    """Raise a ValueError unless the closed-form inverse kinematics fits.

    :func:`inverse_kinematics_pose` solves the PUMA 560's structure: a1 =
    0, d2 = 0, twists pi/2, 0, -pi/2 for joints 1 to 3, a2 != 0 and a
    forearm (a3, d4) of nonzero length; the other lengths are free.

    Parameters
    ----------
    key : str
        Name of the parameter that holds `robot`, for the message.
    robot : RobotModel or ndarray, shape (ROBOT_VECTOR_SIZE,)
    """
    vec = _robot_vector(robot)
    accepted = ("the closed-form inverse kinematics needs the PUMA 560's "
                "structure: a[0] = 0, d[1] = 0, alpha[0:3] = (pi/2, 0, "
                "-pi/2), a[1] != 0 and (a[2], d[3]) != (0, 0)")
    for index, name, value, period in _IK_STRUCTURE:
        offset = vec[index] - value
        if period < math.inf:
            offset = (offset + period / 2) % period - period / 2
        if abs(offset) > 1e-9:
            raise ValueError(f"{key}: {accepted}; got {name} = "
                             f"{vec[index]:.6g}")
    if vec[_A + 1] == 0.0 or math.hypot(vec[_A + 2], vec[_D4]) == 0.0:
        raise ValueError(f"{key}: {accepted}; got a[1] = {vec[_A + 1]:g}, "
                         f"a[2] = {vec[_A + 2]:g}, d[3] = {vec[_D4]:g}")


def inverse_kinematics(p, robot=PUMA560, right=True, elbow_up=True):
    """Joint angles that put the wrist centre at `p`, in closed form.

    Parameters
    ----------
    p : array_like, shape (..., 3)
        Wrist-centre positions in the base frame, m.
    robot : RobotModel, optional
    right : bool, optional
        Right-handed arm (True, the PUMA's zero pose) or left-handed.
    elbow_up : bool, optional
        Elbow above (True) or below the shoulder-wrist line.

    Returns
    -------
    ndarray, shape (..., 3)
        Joint angles, rad; q1 and q2 in (-2 pi, 2 pi), not wrapped.

    Raises
    ------
    ValueError
        If a point is out of reach (the message gives its index and
        coordinates), or if `robot` is not of the structure that the
        closed form solves (:func:`check_inverse_kinematics_structure`).
    """
    check_inverse_kinematics_structure("robot", robot)
    p = _joint_array("p", p)
    shape, (flat,) = _flatten(p)
    q, status = _ik_batch(_robot_vector(robot), flat, bool(right),
                          bool(elbow_up))
    bad = np.flatnonzero(status != IK_OK)
    if bad.size:
        i = bad[0]
        index = tuple(int(k) for k in np.unravel_index(i, shape))
        where = f" (batch index {index})" if shape else ""
        point = np.array2string(flat[i], precision=4)
        raise ValueError(f"p: the point {point} m{where} "
                         f"{inverse_kinematics_failure(status[i], robot)}")
    return q.reshape(shape + (3,))


def inverse_kinematics_failure(status, robot=PUMA560):
    """Why :func:`inverse_kinematics_pose` gave `status`, as a phrase.

    Parameters
    ----------
    status : int
        IK_INSIDE_SHOULDER, IK_OUT_OF_REACH or IK_NOT_FINITE.
    robot : RobotModel or ndarray, optional

    Returns
    -------
    str
        To follow "the point (...) m".
    """
    inner, outer = _reach(robot)
    return (f"{_IK_REASONS[int(status)]}; reachable wrist positions lie "
            f"between {abs(inner):.4f} and {outer:.4f} m from the shoulder, "
            f"outside the shoulder-offset cylinder")


def _reach(robot):
    vec = _robot_vector(robot)
    a2, a3, d4 = vec[_A + 1], vec[_A + 2], vec[_D4]
    forearm = math.hypot(a3, d4)
    return a2 - forearm, a2 + forearm
