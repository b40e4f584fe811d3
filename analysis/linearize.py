"""The hybrid diagram linearised about the contact state, for gain design.

The operating point (:func:`operating_point`): the robot at rest at a pose
of the path, pressing on the wall with F_d. Every state of the diagram is
at its equilibrium: the links at ``q = IK(p_d + (F_d / K_env) n)``, the
motors where the springs carry gravity and the contact force, ``theta = q
+ K^-1 (G(q) + J(q)^T n F_d)``; the observer's estimates equal the true
values; the force PI's integral holds ``dx = F_d / K_env`` with zero force
error and its filter rests at dx with zero derivatives; the switching
block's S' filter rests at S = 0; the controller's integrator w balances
the motors, ``w = K_model (theta - q_hat) - K (theta - q)`` (zero when the
controller's model is exact). The point is constructed from these
formulas, refined with :func:`control.find_operating_point` when the
controller's model differs from the plant (model errors, a payload), and
verified on the nonlinear diagram, whose state derivative must vanish.

The circle reference moves, so the diagram is built with a
:func:`~flexforce.analysis.linear_blocks.static_reference` at the pose,
and the super-twisting terms, not differentiable at S = 0, are replaced by
the quasi-linear laws of a
:class:`~flexforce.analysis.linear_blocks.SlidingTreatment` (see that
module's notes) for :func:`control.linearize`.

Each eigenvalue of the linear model is named from its modal participation
factors: the share of each group of named states (links, motors,
observer, force integral, dx filter, super-twisting integrator, S'
filter) in the mode (:func:`classify_modes`).
"""

from __future__ import annotations

import dataclasses
import math

import control as ct
import numpy as np

from flexforce.blocks.force_pi import force_pi_initial_state
from flexforce.blocks.observer import observer_initial_state
from flexforce.blocks.plant import static_motor_angles
from flexforce.blocks.reference import circle_output
from flexforce.blocks.robot import inverse_kinematics
from flexforce.blocks.super_twisting import equivalent_control
from flexforce.diagrams.hybrid import (diagram_params, hybrid_force_position,
                                       paper_blocks)

from .linear_blocks import (LinearControllerParams, LinearSwitchingParams,
                            SlidingTreatment, StaticReferenceParams,
                            half_power_describing_gain, layer_gains,
                            linear_controller, linear_switching,
                            sign_describing_gain, static_reference)

__all__ = ["OperatingPoint", "contact_pose", "contact_diagram",
           "quasi_linear_blocks", "operating_point", "scenario_with_params",
           "LinearModel", "Mode", "linearize_contact",
           "participation_factors", "classify_modes", "joint_modes",
           "STATE_GROUPS",
           "WALL_TOLERANCE", "EQUILIBRIUM_TOLERANCE"]

WALL_TOLERANCE = 1e-6
"""Largest distance of a pose from the undeformed wall, m."""

EQUILIBRIUM_TOLERANCE = 1e-6
"""Largest state derivative accepted at an operating point (SI units/s)."""

STATE_GROUPS = {
    "links": ("plant_q[", "plant_dq["),
    "motors": ("plant_theta[", "plant_dtheta["),
    "observer": ("observer_",),
    "force integral": ("force_integral",),
    "dx filter": ("force_dx",),
    "super-twisting integrator": ("controller_w[",),
    "S' filter": ("sign_S_lowpass[",),
}
"""State-label prefixes of each group used to name the modes."""


def _state_slices(diagram):
    return {system.name: slice(diagram.state_offset[i],
                               diagram.state_offset[i] + system.nstates)
            for i, system in enumerate(diagram.syslist)}


def contact_pose(scenario, phase=None, position=None):
    """The desired contact point of an operating point.

    Parameters
    ----------
    scenario : Scenario
    phase : float, optional
        Phase of the circle, rad; the circle's start (``start_phase``) by
        default.
    position : array_like of 3, optional
        A point of the wall instead of a point of the circle, m.

    Returns
    -------
    position : ndarray, shape (3,)
        On the undeformed wall.
    phase : float or None
        The phase, None when `position` was given.

    Raises
    ------
    ValueError
        If both are given, or the point is off the wall by more than
        :data:`WALL_TOLERANCE`.
    """
    if phase is not None and position is not None:
        raise ValueError("phase, position: give one of them, not both")
    if position is None:
        phase = scenario.circle.start_phase if phase is None else float(
            phase)
        if not math.isfinite(phase):
            raise ValueError(f"phase: must be finite, got {phase!r}")
        at_phase = dataclasses.replace(scenario.circle, start_phase=phase,
                                       ramp_time=0.0)
        position = circle_output(0.0, np.zeros(0), np.zeros(0),
                                 at_phase.pack())[0:3]
        where = f"the circle's point at phase {phase:g} rad"
    else:
        position = np.asarray(position, dtype=float)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise ValueError(f"position: must be 3 finite numbers, got "
                             f"{position!r}")
        where = f"the point {position.tolist()} m"
    depth = float(scenario.wall.penetration(position))
    if abs(depth) > WALL_TOLERANCE:
        raise ValueError(
            f"{where} is off the wall: it lies {depth:+.6g} m along the "
            f"normal {scenario.wall.normal.tolist()} from the wall through "
            f"{scenario.wall.rest_position.tolist()} m; an operating point "
            f"in contact needs a pose on the wall")
    return position, phase


def contact_diagram(scenario, position, treatment=None, force_input=False,
                    replace=None):
    """The paper's diagram with the reference held at `position`.

    Parameters
    ----------
    scenario : Scenario
    position : array_like of 3
        Desired contact point on the wall, m.
    treatment : SlidingTreatment, optional
        Replace the controller and the switching block by the treatment's
        quasi-linear laws; None keeps the nonlinear blocks.
    force_input : bool, optional
        Give the diagram the input ``F_d_offset``, added to F_d.
    replace : dict, optional
        Further blocks to replace (as for ``hybrid_force_position``); an
        input of theirs that no block produces becomes a diagram input.

    Returns
    -------
    control.InterconnectedSystem
        Every block's outputs; the inputs that no block produces.
    """
    blocks = dict(replace or {})
    blocks["reference"] = static_reference(StaticReferenceParams(
        position=position, force=scenario.circle.force),
        force_input=force_input)
    if treatment is not None:
        blocks.update(quasi_linear_blocks(scenario, treatment))
    systems = paper_blocks(scenario)
    for name, block in blocks.items():
        systems[name] = block.copy(name=name)
    systems = list(systems.values())
    produced = {label for system in systems
                for label in system.output_labels}
    external = []
    for system in systems:
        external += [label for label in system.input_labels
                     if label not in produced and label not in external]
    if not external:
        return hybrid_force_position(scenario, replace=blocks)
    outputs = []
    for system in systems:
        outputs += [label for label in system.output_labels
                    if label not in outputs]
    return ct.interconnect(systems, inplist=external, inputs=external,
                           outlist=outputs, outputs=outputs,
                           params=diagram_params(scenario, blocks),
                           name="hybrid_force_position_open")


def quasi_linear_blocks(scenario, treatment):
    """The controller and switching block of a treatment.

    Returns
    -------
    dict
        ``{"controller": ..., "sign": ...}`` for ``replace=``.
    """
    params = scenario.block_params()
    switching = params["sign"]
    if treatment.kind == "layer":
        surface, rate = layer_gains(switching)
        half = 0.0 if treatment.amplitude is None else \
            half_power_describing_gain(treatment.amplitude)
    else:
        surface = sign_describing_gain(treatment.amplitude)
        rate = 0.0
        half = half_power_describing_gain(treatment.amplitude)
    return {
        "controller": linear_controller(LinearControllerParams.from_controller(
            params["controller"], half)),
        "sign": linear_switching(LinearSwitchingParams(
            switching=switching, surface_gain=surface, rate_gain=rate)),
    }


@dataclasses.dataclass(frozen=True)
class OperatingPoint:
    """An equilibrium of the diagram in contact with the wall.

    Attributes
    ----------
    state : ndarray
        The diagram's state, in ``state_labels`` order.
    state_labels : list of str
    time : float
        Time of the point, s (the plant's payload is on after its time).
    phase : float or None
        Phase of the circle's point, rad; None for a given position.
    position : ndarray, shape (3,)
        Desired contact point p_d on the undeformed wall, m.
    contact : ndarray, shape (3,)
        The contact point of the links, m.
    q, theta : ndarray, shape (3,)
        Link and motor angles, rad.
    dx : float
        The force PI's correction along the normal, m.
    force : float
        The normal force F (= F_d), N.
    residual : float
        Largest state-derivative magnitude of the nonlinear diagram there.
    refined : bool
        True when the analytic construction needed a Newton refinement.
    """

    state: np.ndarray
    state_labels: list
    time: float
    phase: float | None
    position: np.ndarray
    contact: np.ndarray
    q: np.ndarray
    theta: np.ndarray
    dx: float
    force: float
    residual: float
    refined: bool

    def value(self, label):
        """The state named `label` (e.g. ``"controller_w[0]"``)."""
        return float(self.state[self.state_labels.index(label)])

    def as_dict(self):
        """JSON-ready summary: every state by name and the pose."""
        return {
            "time_s": self.time, "phase_rad": self.phase,
            "position_m": self.position.tolist(),
            "contact_m": self.contact.tolist(), "q_rad": self.q.tolist(),
            "theta_rad": self.theta.tolist(),
            "deflection_rad": (self.theta - self.q).tolist(),
            "dx_m": self.dx, "force_N": self.force,
            "residual": self.residual, "refined": self.refined,
            "states": dict(zip(self.state_labels, self.state.tolist())),
        }


def operating_point(scenario, phase=None, position=None, time=0.0,
                    params=None):
    """The contact equilibrium at a pose of the path.

    Parameters
    ----------
    scenario : Scenario
    phase : float, optional
        Phase of the circle's point, rad (default: its start).
    position : array_like of 3, optional
        A point of the wall instead.
    time : float, optional
        Time of the point, s; the plant's payload is on from its
        ``payload_time``.
    params : dict, optional
        Flat parameter overrides (``{"force_ki": 30}``), as for
        simulations.

    Returns
    -------
    OperatingPoint

    Raises
    ------
    ValueError
        If the pose is off the wall, the contact point is out of reach,
        the desired force is not positive, the force PI has no integral
        action, or no equilibrium is found near the constructed point.
    """
    if params:
        scenario = scenario_with_params(scenario, params)
    position, phase = contact_pose(scenario, phase, position)
    block_params = scenario.block_params()
    force_params = block_params["force"]
    desired = scenario.circle.force
    if not desired > 0:
        raise ValueError(f"ref_force: an operating point in contact needs "
                         f"F_d > 0, got {desired!r}")
    if force_params.ki == 0.0:
        raise ValueError("force_ki: with no integral action the force PI "
                         "has no equilibrium at F = F_d (its integral keeps "
                         "growing); use force_ki > 0")
    normal = scenario.wall.normal
    dx = desired / scenario.wall.stiffness
    contact = position + dx * normal
    plant = block_params["plant"]
    try:
        q = inverse_kinematics(contact, plant.robot, scenario.ikm.right,
                               scenario.ikm.elbow_up)
    except ValueError as error:
        raise ValueError(f"the contact point {contact.tolist()} m is "
                         f"unreachable: {error}") from None
    theta = static_motor_angles(q, force=desired * normal, params=plant,
                                time=time)

    nonlinear = contact_diagram(scenario, position)
    slices = _state_slices(nonlinear)
    x = np.zeros(nonlinear.nstates)
    x[slices["plant"]] = np.concatenate([q, np.zeros(3), theta, np.zeros(3)])
    x[slices["observer"]] = observer_initial_state(
        theta, np.zeros(3), q_guess=q, dq_guess=np.zeros(3),
        params=block_params["observer"])
    x[slices["force"]] = force_pi_initial_state(force_params, dx)
    controller = block_params["controller"]
    # At rest with S = 0 the controller gives its equivalent control less
    # w; the motors need K (theta - q) to hold the springs.
    x[slices["controller"]] = (
        equivalent_control(controller.motor_inertia,
                           controller.joint_stiffness, controller.beta,
                           np.zeros(3), np.zeros(3), theta, q)
        - plant.joint_stiffness * (theta - q))

    residual = _residual(nonlinear, x, time)
    refined = False
    if residual > EQUILIBRIUM_TOLERANCE:
        # The controller's model differs from the plant: solve on the
        # smooth quasi-linear diagram, which has the same equilibria
        # (S = 0 and S' = 0 make every switching law vanish).
        smooth = contact_diagram(scenario, position, _refinement_treatment(
            scenario))
        x = np.asarray(ct.find_operating_point(
            smooth, x, [], t=time,
            root_kwargs=dict(options=dict(xtol=1e-14))).states, dtype=float)
        residual = _residual(nonlinear, x, time)
        refined = True
        if residual > EQUILIBRIUM_TOLERANCE:
            raise ValueError(
                f"no equilibrium in contact near the pose {position.tolist()}"
                f" m: the best point found leaves a state derivative of "
                f"{residual:.3g}")
    q = x[slices["plant"]][0:3]
    theta = x[slices["plant"]][6:9]
    outputs = nonlinear.output(time, x, [])
    labels = nonlinear.output_labels
    return OperatingPoint(
        state=x, state_labels=list(nonlinear.state_labels), time=float(time),
        phase=phase, position=np.array(position),
        contact=np.array([outputs[labels.index(f"p[{i}]")] for i in range(3)]),
        q=np.array(q), theta=np.array(theta),
        dx=float(x[slices["force"]][1]),
        force=float(outputs[labels.index("F")]), residual=residual,
        refined=refined)


def _refinement_treatment(scenario):
    if scenario.sign.stc_sign == "sign":
        return SlidingTreatment("describing", amplitude=1.0)
    return SlidingTreatment("layer")


def _residual(diagram, x, time):
    return float(np.max(np.abs(diagram.dynamics(time, x, []))))


def scenario_with_params(scenario, params):
    """The scenario with flat parameter overrides applied to its blocks.

    Raises
    ------
    ValueError
        For a key that no block has, or one that the scenario derives from
        shared values (``stc_joint_stiffness`` follows the plant's and the
        model's settings), which an override here would not reach.
    """
    changes = {}
    for field in ("circle", "wall", "plant", "force", "ikm", "idm",
                  "observer", "stc", "sign"):
        current = getattr(scenario, field)
        updated = current.updated(params)
        if updated is not current:
            changes[field] = updated
    unknown = sorted(set(params) - set(scenario.flat_params()))
    if unknown:
        raise ValueError(f"params: unknown keys {unknown}")
    result = scenario.replace(**changes) if changes else scenario
    applied = result.flat_params()
    for key, value in params.items():
        if not _same(applied[key], value):
            raise ValueError(
                f"params: {key} is derived from shared scenario values (the "
                f"wall, the plant or the model settings); change those "
                f"instead")
    return result


def _same(stored, given):
    try:
        stored, given = np.broadcast_arrays(np.asarray(stored, dtype=complex),
                                            np.asarray(given, dtype=complex))
        return bool(np.allclose(stored, given, rtol=1e-12, atol=0.0))
    except (TypeError, ValueError):
        return stored is given or stored == given


# --------------------------------------------------------------------------
# Linear model and its modes
# --------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Mode:
    """One eigenvalue of the linear model and what it is.

    Attributes
    ----------
    eigenvalue : complex
        1/s.
    frequency_hz : float
        ``|Im| / 2 pi``.
    damping : float
        ``-Re / |eigenvalue|`` (1 for a real stable pole).
    participation : dict
        Share of each state group of :data:`STATE_GROUPS` (sums to 1).
    dominant_states : list of str
        The states with the largest participation, largest first.
    interpretation : str
    """

    eigenvalue: complex
    frequency_hz: float
    damping: float
    participation: dict
    dominant_states: list
    interpretation: str

    def as_dict(self):
        """JSON-ready: the eigenvalue's parts and the interpretation."""
        return {"real": self.eigenvalue.real, "imag": self.eigenvalue.imag,
                "frequency_hz": self.frequency_hz, "damping": self.damping,
                "interpretation": self.interpretation,
                "participation": self.participation,
                "dominant_states": self.dominant_states}


@dataclasses.dataclass(frozen=True)
class LinearModel:
    """The diagram linearised at an operating point.

    Attributes
    ----------
    system : control.StateSpace
        States and outputs named as the diagram's; one input,
        ``F_d_offset``, a change of the desired force (N).
    point : OperatingPoint
    treatment : SlidingTreatment
    modes : list of Mode
        One per eigenvalue (conjugate pairs once, with Im >= 0), slowest
        first.
    """

    system: ct.StateSpace
    point: OperatingPoint
    treatment: SlidingTreatment
    modes: list

    @property
    def eigenvalues(self):
        """All eigenvalues of A, 1/s."""
        return np.linalg.eigvals(self.system.A)

    @property
    def max_real(self):
        """Largest real part of the eigenvalues, 1/s.

        The undamped joint modes keep it a hair from zero; judge stability
        with :func:`~flexforce.analysis.linear_loop.is_stable`.
        """
        return float(np.max(self.eigenvalues.real))


def linearize_contact(scenario, treatment=None, phase=None, position=None,
                      point=None, params=None, time=0.0):
    """Linearise the full diagram at the contact operating point.

    Parameters
    ----------
    scenario : Scenario
    treatment : SlidingTreatment, optional
        Of the super-twisting terms; ``SlidingTreatment("layer")`` by
        default.
    phase, position, time : optional
        The pose and time, as for :func:`operating_point`.
    point : OperatingPoint, optional
        Reuse an operating point; it must be an equilibrium of the same
        scenario and params.
    params : dict, optional
        Flat parameter overrides (gains of a sweep).

    Returns
    -------
    LinearModel

    Raises
    ------
    ValueError
        If `point` is not an equilibrium of the scenario with `params`.
    """
    treatment = treatment or SlidingTreatment()
    if params:
        scenario = scenario_with_params(scenario, params)
    if point is None:
        point = operating_point(scenario, phase, position, time)
    else:
        residual = _residual(contact_diagram(scenario, point.position),
                             point.state, point.time)
        if residual > EQUILIBRIUM_TOLERANCE:
            raise ValueError(
                f"point: not an equilibrium of this scenario and params "
                f"(largest state derivative {residual:.3g}, accepted "
                f"<= {EQUILIBRIUM_TOLERANCE:g}); build it with "
                f"operating_point(scenario, params=...) or leave it out")
    diagram = contact_diagram(scenario, point.position, treatment,
                              force_input=True)
    system = ct.linearize(diagram, point.state, [0.0], t=point.time,
                          copy_names=True)
    return LinearModel(system, point, treatment, classify_modes(
        system.A, list(diagram.state_labels), scenario.stc.beta))


def participation_factors(A):
    """Eigenvalues and modal participation factors of A.

    ``P[k, i] = |w_i[k] v_i[k]|`` with ``v_i``, ``w_i`` the right and left
    eigenvectors of eigenvalue i (``W = V^-1``), normalised so that each
    mode's column sums to 1.
    """
    values, right = np.linalg.eig(A)
    left = np.linalg.inv(right)
    factors = np.abs(right * left.T)
    factors /= factors.sum(axis=0, keepdims=True)
    return values, factors


def classify_modes(A, state_labels, beta=None):
    """Name each eigenvalue by the state groups that take part in it.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    state_labels : list of str
    beta : array_like of 3, optional
        The sliding surfaces' slopes: a real motor mode at -beta is the
        motor error decaying on the surface, ``e' = -beta e``.

    Returns
    -------
    list of Mode
        Conjugate pairs once (Im >= 0), slowest (smallest modulus) first.
    """
    values, factors = participation_factors(A)
    groups = _groups(state_labels)
    modes = []
    for i in np.argsort(np.abs(values)):
        value = complex(values[i])
        if value.imag < -1e-9 * max(1.0, abs(value)):
            continue
        share = {name: float(factors[index, i].sum())
                 for name, index in groups.items() if index}
        order = np.argsort(-factors[:, i])
        dominant = [state_labels[k] for k in order[:3]]
        modes.append(Mode(
            eigenvalue=value, frequency_hz=abs(value.imag) / (2 * math.pi),
            damping=float(-value.real / abs(value)) if value != 0 else 0.0,
            participation=share, dominant_states=dominant,
            interpretation=_interpret(value, share, dominant, beta)))
    return modes


def _groups(state_labels):
    """Indices of the states of each group of :data:`STATE_GROUPS`."""
    return {name: [i for i, label in enumerate(state_labels)
                   if label.startswith(prefixes)]
            for name, prefixes in STATE_GROUPS.items()}


def _is_joint_mode(value, links, motors):
    # An oscillation carried by the plant's states, more by the links than
    # by the motors: the joints' springs between held motors.
    return (links + motors > 0.5) & (links > motors) & (np.imag(value) != 0)


def joint_modes(A, state_labels):
    """Eigenvalues of A and which of them are the joints' flexible modes.

    A mode is a joint mode when the plant's link and motor states carry
    more than half of its participation, the links more than the motors,
    and it oscillates (the test that names modes in
    :func:`classify_modes`).

    Parameters
    ----------
    A : ndarray, shape (n, n)
    state_labels : list of str

    Returns
    -------
    eigenvalues : ndarray, shape (n,), complex
    joint : ndarray, shape (n,), bool
    """
    values, factors = participation_factors(A)
    groups = _groups(state_labels)
    links = factors[groups["links"]].sum(axis=0)
    motors = factors[groups["motors"]].sum(axis=0)
    return values, _is_joint_mode(values, links, motors)


def _joints(labels):
    return sorted({int(label.split("[")[1][0]) + 1 for label in labels
                   if "[" in label})


def _interpret(value, share, dominant, beta):
    """A name for a mode from its participation shares."""
    top = max(share, key=share.get)
    links, motors = share.get("links", 0.0), share.get("motors", 0.0)
    joints = ", ".join(str(j) for j in _joints(
        [s for s in dominant if s.startswith("plant_")]))
    if share.get("force integral", 0.0) > 0.3:
        return "force loop: PI integral and contact force"
    if top == "dx filter":
        return "dx filter, shaped by the force loop"
    if top == "observer":
        return "observer error dynamics"
    if _is_joint_mode(value, links, motors):
        return f"joint flexible mode (joints {joints}), undamped links"
    if top == "motors" and value.imag == 0 and beta is not None and np.any(
            np.abs(value.real + np.asarray(beta)) < 0.02 * np.asarray(beta)):
        return "motor error on the sliding surface, e' = -beta e"
    if top in ("motors", "super-twisting integrator", "S' filter"):
        return "sliding dynamics (S, w and the S' filter)"
    return f"mixed, mostly {top}"
