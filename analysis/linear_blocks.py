"""Linearisation-only blocks: a static reference and quasi-linear sliding laws.

The paper's diagram cannot be linearised as it stands, for two reasons.

* Its reference moves (the circle), so it has no equilibrium.
  :func:`static_reference` holds the desired contact point still at one
  pose of the path, with zero derivatives and the same output names.
* Its super-twisting terms ``lambda |S|^(1/2) sgn(S)`` and ``alpha sgn(S)``
  are not differentiable at the sliding surface S = 0, where the
  equilibrium lies. :func:`linear_controller` and :func:`linear_switching`
  replace the controller and the switching block by the quasi-linear laws
  of a :class:`SlidingTreatment`, with the same signals, states and
  equivalent control (the controller's own kernels compute S and the
  equivalent control; the switching block's own kernels run the S'
  filter).

Treatments (:class:`SlidingTreatment`)
--------------------------------------
``"layer"``: the small-signal model inside the boundary layer ``|S| <
phi_S``, where the implemented switching law is smooth or piecewise
linear:

* ``sgn ~ g_S S + g_dS S'_est``. For the boundary layer ``sat(S / phi)``:
  ``g_S = 1 / phi``, ``g_dS = 0``. The fuzzy surface is not differentiable
  at the origin: min-max inference makes it a cone there in the limit
  (its slope along the S_n axis is 2.287 at a radius of 1e-6, 2.275 at
  1e-3 and 2.18 at 1e-2), whose slopes tend to 2.29 per unit of S_n along
  either axis and 3.02 per unit of ``S_n + S'_n`` along the diagonal
  (design.md's "about 2.24" lies between). Its gains are the
  least-squares plane through the origin over a small disc (radius
  :data:`FUZZY_FIT_RADIUS` in normalised units), 2.64 per unit of S_n and
  of S'_n for the default rules: ``g_S = 2.64 / phi_S``, ``g_dS = 2.64 /
  phi_dS``. The plain sign has no such model (use ``"describing"``).
* ``lambda |S|^(1/2) sgn``: inside the layer sgn is proportional to S, so
  the product is ``O(|S|^(3/2))`` and its derivative at S = 0 is zero. With no
  amplitude that is the treatment; with an ``amplitude`` A it is
  regularised by its describing-function gain ``lambda N_half(A)``
  (below), the secant gain that a sinusoid of amplitude A in S sees.

``"describing"``: the quasi-linear (describing-function) model of the law
outside the layer, where every switching mode is the plain sign: for ``S
= A sin(w t)`` the first harmonic of a static odd nonlinearity n(S) is
``N(A) S`` with ``N(A) = 1 / (pi A) int_0^{2 pi} n(A sin u) sin u du``:

* ``sign(S)``: ``N_sign(A) = 4 / (pi A)``;
* ``|S|^(1/2) sign(S)``: ``N_half(A) = (2 / (pi A^(1/2))) int_0^pi
  sin(u)^(3/2) du = 2 Gamma(5/4) / (pi^(1/2) Gamma(7/4)) A^(-1/2) =
  1.11284 A^(-1/2)`` (:data:`HALF_POWER_DF`).

So ``sgn ~ N_sign(A) S`` and ``lambda |S|^(1/2) sgn ~ lambda N_half(A)
S``. It describes an oscillation of S of amplitude A >= phi_S (chattering
or a transient), not the small-signal behaviour at rest; the gains fall as
A grows, so the eigenvalues move with the assumed amplitude.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np
from numba import njit

from flexforce.blocks.force_pi import (DX_OUTPUTS, ForcePIParams,
                                       force_pi_output, force_pi_update)
from flexforce.blocks.fuzzy import (SwitchingParams, fuzzy_surface,
                                    switching_output, switching_update)
from flexforce.blocks.params import BlockParams, Layout, as_vector, signals
from flexforce.blocks.super_twisting import (SuperTwistingParams,
                                             equivalent_control,
                                             sliding_variable, twisting_rate)
from flexforce.blocks.system import KernelSystem

__all__ = ["StaticReferenceParams", "static_reference",
           "static_reference_output", "static_reference_offset_output",
           "FORCE_OFFSET", "SlidingTreatment", "HALF_POWER_DF",
           "FUZZY_FIT_RADIUS", "sign_describing_gain",
           "half_power_describing_gain",
           "layer_gains", "LinearControllerParams", "linear_controller",
           "linear_controller_update", "linear_controller_output",
           "LinearSwitchingParams", "linear_switching",
           "linear_switching_update", "linear_switching_output",
           "OpenFilterParams", "open_force_filter", "open_filter_update",
           "open_filter_output", "OPEN_INPUT"]

HALF_POWER_DF = 2.0 * math.gamma(1.25) / (math.sqrt(math.pi)
                                          * math.gamma(1.75))
"""``N_half(A) sqrt(A)``: the describing function of ``|S|^(1/2) sign(S)``."""

FUZZY_FIT_RADIUS = 1e-3
"""Radius of the disc of the fuzzy surface's plane fit (units of S_n)."""


# --------------------------------------------------------------------------
# Static reference
# --------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class StaticReferenceParams(BlockParams):
    """Parameters of the static reference (keys ``ref_*``).

    Parameters
    ----------
    position : array_like of 3
        Desired contact point p_d, held still, m (key ``ref_position``).
    force : float
        Desired normal force F_d, N, >= 0 (key ``ref_force``, shared with
        the circle reference, so that a scenario's F_d applies).
    """

    prefix: ClassVar[str] = "ref_"
    layout: ClassVar[Layout] = Layout(("position", 3), ("force", 1))

    position: object = (0.5, -0.05, 0.65)
    force: float = 200.0

    def __post_init__(self):
        object.__setattr__(self, "position",
                           as_vector(self.key("position"), self.position, 3))
        object.__setattr__(self, "force", float(as_vector(
            self.key("force"), self.force, 1, nonnegative=True)[0]))


@njit(cache=True)
def static_reference_output(t, x, u, p):
    """Outputs ``p_d`` (held), its four derivatives (zero) and ``F_d``."""
    y = np.zeros(16)
    y[0:3] = p[0:3]
    y[15] = p[3]
    return y


@njit(cache=True)
def static_reference_offset_output(t, x, u, p):
    """As :func:`static_reference_output`, with ``F_d = force + u[0]``."""
    y = static_reference_output(t, x, u, p)
    y[15] += u[0]
    return y


FORCE_OFFSET = "F_d_offset"
"""Input name of a static reference's offset of F_d (for linear models)."""


def static_reference(params=None, name="reference", force_input=False,
                     **overrides):
    """Create a reference that holds one contact point and force.

    Parameters
    ----------
    params : StaticReferenceParams, optional
    name : str, optional
    force_input : bool, optional
        Add the input :data:`FORCE_OFFSET`, added to F_d, so that a linear
        model has the desired force as its input.
    **overrides
        Fields of :class:`StaticReferenceParams`.

    Returns
    -------
    KernelSystem
        The circle reference's outputs ``p_d, dp_d, ddp_d, dddp_d,
        ddddp_d`` (each ``[0..2]``, derivatives zero) and ``F_d``; no
        inputs unless `force_input`.
    """
    params = StaticReferenceParams.replaced(params, **overrides)
    outputs = []
    for order in ("", "d", "dd", "ddd", "dddd"):
        outputs += signals(f"{order}p_d")
    if force_input:
        return KernelSystem(params, update=None,
                            output=static_reference_offset_output,
                            inputs=[FORCE_OFFSET], outputs=outputs + ["F_d"],
                            name=name, feedthrough=True)
    return KernelSystem(params, update=None, output=static_reference_output,
                        inputs=[], outputs=outputs + ["F_d"], name=name,
                        feedthrough=False)


# --------------------------------------------------------------------------
# Quasi-linear gains
# --------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class SlidingTreatment:
    """How the super-twisting terms are made linear at S = 0.

    Parameters
    ----------
    kind : {"layer", "describing"}
        ``"layer"``: the small-signal Jacobian of the implemented
        switching law inside its boundary layer; ``"describing"``: the
        describing-function gains of the plain sign law at `amplitude`.
        See the module notes.
    amplitude : float or None
        Amplitude A of S (rad/s, the units of S), > 0. Required for
        ``"describing"``; for ``"layer"``, None takes the exact derivative
        of ``lambda |S|^(1/2) sgn`` (zero) and a value regularises that
        term by ``lambda N_half(A)``.
    """

    kind: str = "layer"
    amplitude: float | None = None

    def __post_init__(self):
        if self.kind not in ("layer", "describing"):
            raise ValueError(f"treatment.kind: must be 'layer' or "
                             f"'describing', got {self.kind!r}")
        if self.amplitude is None:
            if self.kind == "describing":
                raise ValueError("treatment.amplitude: the describing "
                                 "treatment needs the amplitude A of S > 0")
        else:
            object.__setattr__(self, "amplitude", float(as_vector(
                "treatment.amplitude", self.amplitude, 1, positive=True)[0]))

    @property
    def label(self):
        """Short description, e.g. ``"describing, A = 0.01"``."""
        if self.amplitude is None:
            return self.kind
        return f"{self.kind}, A = {self.amplitude:g}"


def sign_describing_gain(amplitude):
    """Describing-function gain ``4 / (pi A)`` of sign(S) at amplitude A."""
    return 4.0 / (math.pi * np.asarray(amplitude, dtype=float))


def half_power_describing_gain(amplitude):
    """Describing-function gain of ``|S|^(1/2) sign(S)`` at amplitude A.

    ``N_half(A) = 2 Gamma(5/4) / (sqrt(pi) Gamma(7/4)) A^(-1/2)`` =
    ``1.11284 A^(-1/2)``, the first harmonic of the response to ``A
    sin(w t)`` divided by A.
    """
    return HALF_POWER_DF / np.sqrt(np.asarray(amplitude, dtype=float))


def layer_gains(params):
    """Small-signal gains of a switching law inside its boundary layer.

    Parameters
    ----------
    params : SwitchingParams

    Returns
    -------
    surface_gain, rate_gain : ndarray, shape (3,)
        ``d sgn / d S`` and ``d sgn / d S'_est`` per joint (1 / units of
        S, and 1 / units of S').

    Raises
    ------
    ValueError
        For the plain sign, which has no small-signal gain.
    """
    if params.stc_sign == "sign":
        raise ValueError(
            "stc_sign: the plain sign has no small-signal model at S = 0; "
            "use the describing treatment (an amplitude of S) or a "
            "boundary-layer or fuzzy sign")
    if params.stc_sign == "sat":
        return 1.0 / params.stc_phi, np.zeros(3)
    # Least-squares plane through the origin on a disc (area-uniform).
    angle = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
    radius = FUZZY_FIT_RADIUS * np.sqrt(np.linspace(0.0, 1.0, 21)[1:])
    radius, angle = np.meshgrid(radius, angle)
    s_n = (radius * np.cos(angle)).ravel()
    ds_n = (radius * np.sin(angle)).ravel()
    values = fuzzy_surface(s_n, ds_n, params.fuzzy_rules)
    (slope_s, slope_ds), *_ = np.linalg.lstsq(np.column_stack([s_n, ds_n]),
                                              values, rcond=None)
    return slope_s / params.fuzzy_phi_s, slope_ds / params.fuzzy_phi_ds


# --------------------------------------------------------------------------
# Quasi-linear controller
# --------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class LinearControllerParams(SuperTwistingParams):
    """The super-twisting controller with ``lambda |S|^(1/2) sgn -> k S``.

    Keys ``stc_*`` as the controller's (beta, lambda, alpha, B, K), so that
    a scenario's or a sweep's gains apply, plus ``lin_half_gain``.

    Parameters
    ----------
    beta, lam, alpha, motor_inertia, joint_stiffness
        As :class:`~flexforce.blocks.super_twisting.SuperTwistingParams`.
    half_gain : float or array_like of 3
        The factor ``N`` in ``lambda |S|^(1/2) sgn ~ lambda N S``, >= 0:
        0 for the layer's exact derivative, ``N_half(A)`` otherwise, in
        (rad/s)^(-1/2) (key ``lin_half_gain``).
    """

    layout: ClassVar[Layout] = Layout(
        ("beta", 3), ("sliding_gain", 3), ("alpha", 3), ("motor_inertia", 3),
        ("joint_stiffness", 3))

    half_gain: object = 0.0

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "half_gain", as_vector(
            self.key("half_gain"), self.half_gain, 3, nonnegative=True))

    def key(self, field):
        if field == "half_gain":
            return "lin_half_gain"
        return super().key(field)

    def packed_field(self, name):
        if name == "sliding_gain":
            return self.lam * self.half_gain
        return super().packed_field(name)

    @classmethod
    def from_controller(cls, params, half_gain):
        """The quasi-linear twin of a SuperTwistingParams."""
        fields = {f.name: getattr(params, f.name)
                  for f in dataclasses.fields(SuperTwistingParams)}
        return cls(**fields, half_gain=half_gain)


_C = LinearControllerParams.layout
_BETA, _GAIN, _ALPHA = (_C.start[name] for name in
                        ("beta", "sliding_gain", "alpha"))
_B, _K = _C.start["motor_inertia"], _C.start["joint_stiffness"]


@njit(cache=True)
def linear_controller_update(t, x, u, p):
    """``w' = alpha sgn`` (the controller's own rate law)."""
    return twisting_rate(p[_ALPHA:_ALPHA + 3], u[18:21])


@njit(cache=True)
def linear_controller_output(t, x, u, p):
    """``tau = equivalent control - k S - w`` and ``S``.

    Inputs as the controller's: ``theta, dtheta, theta_d, dtheta_d,
    ddtheta_d, q_hat, sgn``.
    """
    beta = p[_BETA:_BETA + 3]
    theta = u[0:3]
    error_rate = u[3:6] - u[9:12]
    sliding = sliding_variable(beta, theta - u[6:9], error_rate)
    y = np.empty(6)
    y[0:3] = (equivalent_control(p[_B:_B + 3], p[_K:_K + 3], beta, error_rate,
                                 u[12:15], theta, u[15:18])
              - p[_GAIN:_GAIN + 3] * sliding - x)
    y[3:6] = sliding
    return y


def linear_controller(params=None, name="controller", **overrides):
    """Create the quasi-linear super-twisting controller.

    Parameters
    ----------
    params : LinearControllerParams, optional
    name : str, optional
    **overrides
        Fields of :class:`LinearControllerParams`.

    Returns
    -------
    KernelSystem
        The controller's signals: inputs ``theta, dtheta, theta_d,
        dtheta_d, ddtheta_d, q_hat, sgn``, outputs ``tau, S``, states
        ``w``.
    """
    params = LinearControllerParams.replaced(params, **overrides)
    inputs = []
    for signal in ("theta", "dtheta", "theta_d", "dtheta_d", "ddtheta_d",
                   "q_hat", "sgn"):
        inputs += signals(signal)
    return KernelSystem(
        params, update=linear_controller_update,
        output=linear_controller_output, inputs=inputs,
        outputs=signals("tau") + signals("S"), states=signals("w"),
        name=name, feedthrough=True)


# --------------------------------------------------------------------------
# Quasi-linear switching block
# --------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class LinearSwitchingParams(BlockParams):
    """The switching block with ``sgn = g_S S + g_dS S'_est``.

    Its keys are the switching block's (the S' filter's bandwidth
    ``fuzzy_derivative_bandwidth`` applies) plus ``lin_surface_gain`` and
    ``lin_rate_gain``.

    Parameters
    ----------
    switching : SwitchingParams
        The block it stands for (its S' filter is reused).
    surface_gain, rate_gain : float or array_like of 3
        g_S and g_dS, >= 0.
    """

    switching: SwitchingParams = SwitchingParams()
    surface_gain: object = 0.0
    rate_gain: object = 0.0

    def __post_init__(self):
        if not isinstance(self.switching, SwitchingParams):
            raise ValueError(f"switching: must be a SwitchingParams, got "
                             f"{self.switching!r}")
        for name in ("surface_gain", "rate_gain"):
            object.__setattr__(self, name, as_vector(
                self.key(name), getattr(self, name), 3, nonnegative=True))

    def key(self, field):
        return f"lin_{field}"

    def flat(self):
        return {**self.switching.flat(),
                "lin_surface_gain": self.surface_gain,
                "lin_rate_gain": self.rate_gain}

    def updated(self, params):
        changes = {name: params[self.key(name)]
                   for name in ("surface_gain", "rate_gain")
                   if self.key(name) in params
                   and params[self.key(name)] is not getattr(self, name)}
        switching = self.switching.updated(params)
        if switching is not self.switching:
            changes["switching"] = switching
        return dataclasses.replace(self, **changes) if changes else self

    def pack(self):
        return np.concatenate([self.surface_gain, self.rate_gain,
                               self.switching.pack()])


@njit(cache=True)
def linear_switching_update(t, x, u, p):
    """The switching block's S' filter, unchanged."""
    return switching_update(t, x, u, p[6:])


@njit(cache=True)
def linear_switching_output(t, x, u, p):
    """``sgn = g_S S + g_dS S'_est`` and the filter's ``dS``."""
    y = switching_output(t, x, u, p[6:])
    for i in range(3):
        y[i] = p[i] * u[i] + p[3 + i] * y[3 + i]
    return y


def linear_switching(params=None, name="sign", **overrides):
    """Create the quasi-linear switching block.

    Parameters
    ----------
    params : LinearSwitchingParams, optional
    name : str, optional
    **overrides
        Fields of :class:`LinearSwitchingParams`.

    Returns
    -------
    KernelSystem
        The switching block's signals: input ``S``, outputs ``sgn, dS``,
        states ``S_lowpass``.
    """
    params = LinearSwitchingParams.replaced(params, **overrides)
    return KernelSystem(params, update=linear_switching_update,
                        output=linear_switching_output, inputs=signals("S"),
                        outputs=signals("sgn") + signals("dS"),
                        states=signals("S_lowpass"), name=name,
                        feedthrough=True)


# --------------------------------------------------------------------------
# The force loop broken at the PI's output
# --------------------------------------------------------------------------

OPEN_INPUT = "dx_raw"
"""Input of :func:`open_force_filter`: the PI's raw correction, m."""


@dataclasses.dataclass(frozen=True)
class OpenFilterParams(BlockParams):
    """The force PI's dx filter alone (key ``force_filter_bandwidth``).

    Packed as a :class:`~flexforce.blocks.force_pi.ForcePIParams` with Kp =
    1, Ki = 0 and K_env = 1, so that the PI's own kernels compute the filter
    with the raw correction as their input.

    Parameters
    ----------
    filter_bandwidth : float
        w_f, rad/s, > 0.
    """

    prefix: ClassVar[str] = "force_"
    layout: ClassVar[Layout] = Layout(("filter_bandwidth", 1))

    filter_bandwidth: float = 150.0

    def __post_init__(self):
        object.__setattr__(self, "filter_bandwidth", float(as_vector(
            self.key("filter_bandwidth"), self.filter_bandwidth, 1,
            positive=True)[0]))

    def pack(self):
        return ForcePIParams(kp=1.0, ki=0.0, env_stiffness=1.0,
                             filter_bandwidth=self.filter_bandwidth).pack()


@njit(cache=True)
def _pi_arguments(x, u):
    # With Kp = 1, Ki = 0, K_env = 1 and (F, F_d) = (0, dx_raw), the PI's
    # raw correction is dx_raw; its integral state is unused.
    state = np.zeros(5)
    state[1:5] = x
    inputs = np.zeros(2)
    inputs[1] = u[0]
    return state, inputs


@njit(cache=True)
def open_filter_update(t, x, u, p):
    """Filter states' derivative from the input ``dx_raw``."""
    state, inputs = _pi_arguments(x, u)
    return force_pi_update(t, state, inputs, p)[1:5].copy()


@njit(cache=True)
def open_filter_output(t, x, u, p):
    """``dx, dx_d1 .. dx_d4``, as the force PI's outputs."""
    state, inputs = _pi_arguments(x, u)
    return force_pi_output(t, state, inputs, p)


def open_force_filter(params=None, name="force", **overrides):
    """The force PI's filter with the loop broken at its input.

    Parameters
    ----------
    params : OpenFilterParams, optional
    name : str, optional
    **overrides
        Fields of :class:`OpenFilterParams`.

    Returns
    -------
    KernelSystem
        Input :data:`OPEN_INPUT` (``dx_raw``, m); the force PI's outputs
        ``dx, dx_d1 .. dx_d4`` and its filter states ``dx .. dx_d3``.
    """
    params = OpenFilterParams.replaced(params, **overrides)
    return KernelSystem(params, update=open_filter_update,
                        output=open_filter_output, inputs=[OPEN_INPUT],
                        outputs=DX_OUTPUTS, states=DX_OUTPUTS[:4], name=name,
                        feedthrough=True)
