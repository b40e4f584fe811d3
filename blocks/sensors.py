"""Sensor and actuator models: encoders, seeded noise, torque limits.

Each model is a static block that sits between a signal's producer and its
consumers. It plugs in by renaming the producer's output and publishing the
original name itself, e.g. the plant's ``theta`` becomes ``theta_true`` and
the encoder reads ``theta_true`` and outputs the quantised ``theta`` that
the controller and the observer see (``diagrams.hybrid`` does this from the
scenario's ``[realism]`` table)::

    encoder         theta_true -> theta    theta = r round(theta_true / r)
    rate_sensor     dtheta_true -> dtheta  dtheta = dtheta_true + sigma n(t)
    force_sensor    f_true -> F, f         f = f_true + sigma n(t),  F = n . f
    torque_limiter  tau_cmd -> tau         tau = clip(tau_cmd, -limit, limit)

The noise ``n(t)`` is a pure function of the seed, the time and the
channel: sample ``k = floor(t / T)`` of the counter-based generator
:func:`gaussian_noise`, held over ``[k T, (k+1)
T)``. python-control evaluates a block several times at one instant and
the compiled engine at its own stages; both see the same noise, and a run
is reproduced exactly by its seed.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np
from numba import njit


from .params import BlockParams, Layout, as_vector, signals

__all__ = ["gaussian_noise", "PUMA560_GEAR_RATIOS", "ENCODER_COUNTS",
           "encoder_resolution",
           "EncoderParams", "encoder", "encoder_output", "RateNoiseParams",
           "rate_sensor", "rate_sensor_output", "ForceSensorParams",
           "force_sensor", "force_sensor_output", "TorqueLimitParams",
           "torque_limiter", "torque_limiter_output", "held_noise"]

PUMA560_GEAR_RATIOS = (62.6111, 107.815, 53.7063)
"""Gear ratios of the PUMA 560's joints 1 to 3 (motor turns per link turn)."""

ENCODER_COUNTS = 2 ** 16
"""Encoder counts per motor revolution."""

# Noise channels of the generator, so that one seed gives independent
# streams to the rate sensor's three joints and the force sensor's axes.
_RATE_CHANNEL = 0
_FORCE_CHANNEL = 3


def encoder_resolution(counts=ENCODER_COUNTS, gear_ratios=PUMA560_GEAR_RATIOS):
    """Link-side resolution of a motor encoder, rad per count.

    One count is ``2 pi / counts`` of a motor turn, and a motor turn is
    ``1 / G`` of a link turn.

    Parameters
    ----------
    counts : float
        Counts per motor revolution, > 0.
    gear_ratios : float or array_like of 3
        Gear ratio G of each joint, > 0.

    Returns
    -------
    ndarray, shape (3,)
        ``2 pi / (counts G)``.

    Examples
    --------
    >>> encoder_resolution(2 ** 16, 1.0).round(9)
    array([9.5874e-05, 9.5874e-05, 9.5874e-05])
    """
    counts = as_vector("counts", counts, 1, positive=True)[0]
    ratios = as_vector("gear_ratios", gear_ratios, 3, positive=True)
    return 2.0 * math.pi / (counts * ratios)



# --------------------------------------------------------------------------
# Seeded noise for sensor blocks
# --------------------------------------------------------------------------

@njit(cache=True)
def _mix64(z):
    # splitmix64 finaliser: a bijective avalanche of a 64-bit counter.
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True)
def gaussian_noise(seed, step, channel):
    """Standard normal sample number `step` of `channel` for `seed`.

    A counter-based generator: the value is a hash of ``(seed, step,
    channel)`` (splitmix64, then Box-Muller), so it needs no state, is the
    same in python-control and in the engine, and a batch member's noise
    does not depend on the other members. Sensor kernels call it through
    :func:`held_noise`, with ``step = floor(t / T_s)``.

    Parameters
    ----------
    seed, step, channel : int or float
        Non-negative integers (floats are truncated).

    Returns
    -------
    float
    """
    golden = np.uint64(0x9E3779B97F4A7C15)
    key = _mix64(np.uint64(int(seed)) * golden + np.uint64(0x632BE59BD9B4E019))
    key = _mix64(key ^ (np.uint64(int(step)) * golden))
    key = _mix64(key ^ (np.uint64(int(channel)) + np.uint64(1)) * golden)
    first = _mix64(key)
    second = _mix64(key ^ golden)
    # 53 random bits -> (0, 1]; 1 - u keeps the logarithm finite.
    scale = 1.0 / 9007199254740992.0
    u1 = 1.0 - float(first >> np.uint64(11)) * scale
    u2 = float(second >> np.uint64(11)) * scale
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)

@njit(cache=True)
def held_noise(seed, t, period, channel):
    """Standard normal noise of `channel`, held over samples of `period`.

    Sample ``k = floor(t / period)`` of :func:`gaussian_noise`; the small
    offset keeps an instant that is a whole number of periods, computed
    with rounding error, in its own sample.
    """
    step = math.floor(t / period + 1e-6)
    return gaussian_noise(seed, max(step, 0.0), channel)


@dataclasses.dataclass(frozen=True)
class EncoderParams(BlockParams):
    """Parameters of the motor encoders (keys ``encoder_*``).

    Parameters
    ----------
    resolution : float or array_like of 3
        Link-side angle of one count per joint, rad, > 0; 2^16 counts per
        motor turn through the PUMA 560's gears by default
        (:func:`encoder_resolution`).
    """

    prefix: ClassVar[str] = "encoder_"
    layout: ClassVar[Layout] = Layout(("resolution", 3))

    resolution: object = tuple(encoder_resolution())

    def __post_init__(self):
        object.__setattr__(self, "resolution", as_vector(
            self.key("resolution"), self.resolution, 3, positive=True))


@njit(cache=True)
def encoder_output(t, x, u, p):
    """Output ``theta[0..2]``: input ``theta_true`` rounded to whole counts."""
    y = np.empty(3)
    for i in range(3):
        y[i] = p[i] * math.floor(u[i] / p[i] + 0.5)
    return y


def encoder(params=None, name="encoder", **overrides):
    """Create the motor encoders: quantised motor angles.

    Parameters
    ----------
    params : EncoderParams, optional
    name : str, optional
    **overrides
        Fields of :class:`EncoderParams`, e.g. ``resolution=1e-5``.

    Returns
    -------
    KernelSystem
        Input ``theta_true[0..2]``, output ``theta[0..2]``.
    """
    params = EncoderParams.replaced(params, **overrides)
    from .system import KernelSystem
    return KernelSystem(params, update=None, output=encoder_output,
                        inputs=signals("theta_true"),
                        outputs=signals("theta"), name=name,
                        feedthrough=True)


def _check_noise(params):
    object.__setattr__(params, "std", as_vector(
        params.key("std"), params.std, 3, nonnegative=True))
    object.__setattr__(params, "period", float(as_vector(
        params.key("period"), params.period, 1, positive=True)[0]))
    seed = params.seed
    if isinstance(seed, bool) or not float(seed).is_integer() or seed < 0 \
            or seed >= 2 ** 53:
        raise ValueError(f"{params.key('seed')}: must be a whole number in "
                         f"[0, 2**53), got {seed!r}")
    object.__setattr__(params, "seed", int(seed))


@dataclasses.dataclass(frozen=True)
class RateNoiseParams(BlockParams):
    """Parameters of the motor-speed sensor (keys ``rate_noise_*``).

    Parameters
    ----------
    std : float or array_like of 3
        Standard deviation of the additive noise per joint, rad/s, >= 0.
    period : float
        The noise is held over this interval, s, > 0 (1e-4: a new sample
        every step of the compiled engine's default step).
    seed : int
        Seed of the noise, in [0, 2**53).
    """

    prefix: ClassVar[str] = "rate_noise_"
    layout: ClassVar[Layout] = Layout(("std", 3), ("period", 1), ("seed", 1))

    std: object = 1e-3
    period: float = 1e-4
    seed: int = 0

    def __post_init__(self):
        _check_noise(self)


_STD, _PERIOD, _SEED = (RateNoiseParams.layout.start[name]
                        for name in ("std", "period", "seed"))


@njit(cache=True)
def rate_sensor_output(t, x, u, p):
    """Output ``dtheta[0..2]``: input ``dtheta_true`` plus held noise."""
    y = np.empty(3)
    for i in range(3):
        y[i] = u[i] + p[_STD + i] * held_noise(p[_SEED], t, p[_PERIOD],
                                               _RATE_CHANNEL + i)
    return y


def rate_sensor(params=None, name="rate_sensor", **overrides):
    """Create the motor-speed sensor: dtheta with seeded noise.

    Parameters
    ----------
    params : RateNoiseParams, optional
    name : str, optional
    **overrides
        Fields of :class:`RateNoiseParams`, e.g. ``std=1e-3, seed=7``.

    Returns
    -------
    KernelSystem
        Input ``dtheta_true[0..2]``, output ``dtheta[0..2]``.
    """
    params = RateNoiseParams.replaced(params, **overrides)
    from .system import KernelSystem
    return KernelSystem(params, update=None, output=rate_sensor_output,
                        inputs=signals("dtheta_true"),
                        outputs=signals("dtheta"), name=name,
                        feedthrough=True)


@dataclasses.dataclass(frozen=True)
class ForceSensorParams(BlockParams):
    """Parameters of the wrist force sensor (keys ``force_sensor_*``).

    Parameters
    ----------
    std : float or array_like of 3
        Standard deviation of the additive noise on each component of f,
        N, >= 0.
    period : float
        The noise is held over this interval, s, > 0.
    seed : int
        Seed of the noise, in [0, 2**53).
    normal : array_like of 3
        The wall's normal n; the measured normal force is ``F = n . f``
        (normalised here; the diagram builder passes the wall's).
    """

    prefix: ClassVar[str] = "force_sensor_"
    layout: ClassVar[Layout] = Layout(("std", 3), ("period", 1), ("seed", 1),
                                      ("normal", 3))

    std: object = 0.5
    period: float = 1e-4
    seed: int = 0
    normal: object = (1.0, 0.0, 0.0)

    def __post_init__(self):
        _check_noise(self)
        normal = as_vector(self.key("normal"), self.normal, 3)
        length = float(np.linalg.norm(normal))
        if length == 0.0:
            raise ValueError(f"{self.key('normal')}: must be a nonzero "
                             f"vector, got {self.normal!r}")
        normal = normal / length
        normal.setflags(write=False)
        object.__setattr__(self, "normal", normal)


_NORMAL = ForceSensorParams.layout.start["normal"]


@njit(cache=True)
def force_sensor_output(t, x, u, p):
    """Outputs ``F, f[0..2]``: input ``f_true`` plus held noise, F = n . f."""
    y = np.empty(4)
    normal_force = 0.0
    for i in range(3):
        y[1 + i] = u[i] + p[_STD + i] * held_noise(p[_SEED], t, p[_PERIOD],
                                                   _FORCE_CHANNEL + i)
        normal_force += p[_NORMAL + i] * y[1 + i]
    y[0] = normal_force
    return y


def force_sensor(params=None, name="force_sensor", **overrides):
    """Create the wrist force sensor: the contact force with seeded noise.

    Parameters
    ----------
    params : ForceSensorParams, optional
    name : str, optional
    **overrides
        Fields of :class:`ForceSensorParams`, e.g. ``std=0.5, seed=7``.

    Returns
    -------
    KernelSystem
        Input ``f_true[0..2]`` (the wall's force vector); outputs ``F``
        (measured normal force) and ``f[0..2]`` (measured force vector).
    """
    params = ForceSensorParams.replaced(params, **overrides)
    from .system import KernelSystem
    return KernelSystem(params, update=None, output=force_sensor_output,
                        inputs=signals("f_true"),
                        outputs=["F"] + signals("f"), name=name,
                        feedthrough=True)


@dataclasses.dataclass(frozen=True)
class TorqueLimitParams(BlockParams):
    """Parameters of the motor torque limits (keys ``actuator_*``).

    Parameters
    ----------
    torque_limit : float or array_like of 3
        Largest motor torque magnitude per joint (link side), N m, > 0.
    """

    prefix: ClassVar[str] = "actuator_"
    layout: ClassVar[Layout] = Layout(("torque_limit", 3))

    torque_limit: object = 100.0

    def __post_init__(self):
        object.__setattr__(self, "torque_limit", as_vector(
            self.key("torque_limit"), self.torque_limit, 3, positive=True))


@njit(cache=True)
def torque_limiter_output(t, x, u, p):
    """Output ``tau[0..2]``: the command ``tau_cmd`` clipped to the limits."""
    y = np.empty(3)
    for i in range(3):
        y[i] = min(max(u[i], -p[i]), p[i])
    return y


def torque_limiter(params=None, name="actuator", **overrides):
    """Create the motors' torque saturation.

    Parameters
    ----------
    params : TorqueLimitParams, optional
    name : str, optional
    **overrides
        Fields of :class:`TorqueLimitParams`, e.g. ``torque_limit=80``.

    Returns
    -------
    KernelSystem
        Input ``tau_cmd[0..2]`` (the controller's command), output
        ``tau[0..2]`` (the torque applied to the motors).
    """
    params = TorqueLimitParams.replaced(params, **overrides)
    from .system import KernelSystem
    return KernelSystem(params, update=None, output=torque_limiter_output,
                        inputs=signals("tau_cmd"), outputs=signals("tau"),
                        name=name, feedthrough=True)
