"""The run metrics of design.md section 11, one definition for every run.

Every engine, the sweeps and the comparison compute their figures here,
from logged signals on a uniform time grid.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["compute_metrics", "empty_metric_reasons", "contact_lost_at",
           "METRIC_KEYS",
           "HF_CUTOFF_HZ", "HF_EDGE_S", "CHATTER_SAMPLE_RATE_HZ",
           "POST_WINDOW_DELAY_S",
           "OBSERVER_START_S",
           "STEADY_METRICS", "POST_METRICS", "CHATTER_METRICS"]

HF_CUTOFF_HZ = 500.0
"""Torque above this frequency counts as switching, not joint ringing."""

HF_EDGE_S = 0.005
"""``tau_hf_rms_Nm`` leaves out this long at each end of its window, s, or
a quarter of a window shorter than 20 ms.

The high-pass's slowest pole (real part 1200 /s at 500 Hz) decays by
e^-6 in 5 ms; nearer the window's edges the filtered torque answers the
cut through the signal (a ringing's curvature there), not the torque's
content above the cut-off."""

CHATTER_SAMPLE_RATE_HZ = 1000.0
"""``chattering_index`` samples the torque at this rate, Hz (design.md
section 11)."""

POST_WINDOW_DELAY_S = 0.5
"""The post-disturbance window starts this long after the payload, s
(design.md section 11)."""

OBSERVER_START_S = 0.1
"""``observer_error_max_rad`` is taken after this time, s (design.md
section 11)."""

STEADY_METRICS = (
    "position_error_rms_m", "position_error_max_m", "penetration_mean_m",
    "force_error_rms_N_pre", "force_error_max_N_pre", "joint_error_rms_rad",
    "motor_error_rms_rad", "tau_peak_Nm")
"""Metrics over ``[t_s, end]`` (``[t_s, t_dist)`` for the ``_pre`` ones):
empty when the run does not pass the settling time."""

POST_METRICS = ("force_error_rms_N_post", "force_error_max_N_post",
                "force_recovery_s")
"""Metrics after the payload: empty when the run ends before
``t_dist + 0.5 s`` (``force_recovery_s``: before ``t_dist``)."""

CHATTER_METRICS = ("chattering_index", "tau_hf_rms_Nm", "sliding_max_steady")
"""Metrics over the post-disturbance window when the payload arrives within
the run, over the steady window otherwise."""

METRIC_KEYS = (
    "position_error_rms_m", "position_error_max_m", "penetration_mean_m",
    "force_error_rms_N_pre", "force_error_max_N_pre",
    "force_error_rms_N_post", "force_error_max_N_post", "force_recovery_s",
    "joint_error_rms_rad", "motor_error_rms_rad", "observer_error_max_rad",
    "flex_max_rad", "convergence_s", "chattering_index", "tau_hf_rms_Nm",
    "tau_peak_Nm", "sliding_max_steady", "wall_time_s", "simulated_s",
    "rhs_evaluations", "engine", "solver",
)
"""The keys of ``metrics.json``: design.md section 11's, in its order (the
run's bookkeeping last)."""


def _rms(x, axis=0):
    """RMS along `axis`; None for an empty window (a run shorter than it)."""
    if np.size(x) == 0:
        return None
    return np.sqrt(np.mean(np.square(x), axis=axis))


def _max_abs(x, axis=0):
    """Largest magnitude along `axis`; None for an empty window."""
    if np.size(x) == 0:
        return None
    return np.max(np.abs(x), axis=axis)


def _window(time, start, stop=np.inf):
    """Samples in [start, stop); none when the run ends at or before
    `start`, where the window would hold one sample and no time
    (:func:`empty_metric_reasons` calls such a window empty)."""
    if time[-1] <= start + 1e-12:
        return np.zeros(time.shape, bool)
    return (time >= start - 1e-12) & (time < stop - 1e-12)


def _variation_per_second(time, values, rate):
    """Total variation per second of each column of `values` sampled at
    `rate` Hz from the window's first sample on (each instant takes the
    first logged sample at or after it); NaN when the log is coarser than
    `rate` or the window shorter than one period, which leave no such
    samples to count."""
    step = 1.0 / rate
    if (time[-1] - time[0] < step - 1e-12
            or np.median(np.diff(time)) > step + 1e-12):
        return np.full(values.shape[1], np.nan)
    grid = np.arange(time[0], time[-1] + 0.5 * step, step)
    index = np.clip(np.searchsorted(time, grid - 1e-12), 0, len(time) - 1)
    variation = np.sum(np.abs(np.diff(values[index], axis=0)), axis=0)
    return variation / (time[-1] - time[0])


def _high_pass_rms(time, values, cutoff):
    """RMS per column of `values` above `cutoff` Hz, over the window less
    its edges (:data:`HF_EDGE_S`); NaN for a column that is not finite
    throughout (the last row of a run that stopped on a NaN), and for
    every column of too short or too coarse a log."""
    rms = np.full(values.shape[1], np.nan)
    finite = np.all(np.isfinite(values), axis=0)
    edge = min(HF_EDGE_S, 0.25 * (time[-1] - time[0]))
    interior = ((time >= time[0] + edge - 1e-12)
                & (time <= time[-1] - edge + 1e-12))
    if len(time) < 16 or not finite.any():
        return rms
    rate = 1.0 / np.median(np.diff(time))
    if rate < 4.0 * cutoff:
        return rms
    # Here, not at the top: run.horizon_notes reads this module's windows
    # before a prepared run simulates, which scipy.signal's import would
    # delay.
    from scipy import signal as sps
    sos = sps.butter(4, cutoff, btype="highpass", fs=rate, output="sos")
    padlen = min(3 * (2 * len(sos) + 1), len(time) - 1)
    filtered = sps.sosfiltfilt(sos, sps.detrend(values[:, finite], axis=0),
                               axis=0, padlen=padlen)
    rms[finite] = _rms(filtered[interior])
    return rms


def _time_after_which(time, good):
    """First time after which `good` holds to the end (NaN if it never does)."""
    if not good[-1]:
        return math.nan
    bad = np.flatnonzero(~good)
    return float(time[0] if bad.size == 0 else time[bad[-1] + 1])


def compute_metrics(result, settling_time=1.0, disturbance_time=None,
                    wall_normal=(1.0, 0.0, 0.0), wall_point=(0.5, 0.0, 0.0)):
    """Metrics of one run, as design.md section 11 defines them.

    Parameters
    ----------
    result : SimulationResult
        ``result.time`` (uniform grid, s) and ``result.signals`` with
        ``q, q_d, theta, theta_d, q_hat, p, p_d, F, F_d, tau, S``, plus
        ``result.meta`` with ``wall_time_s``, ``rhs_evaluations``,
        ``engine`` and ``solver``.
    settling_time : float, optional
        t_s, start of the steady windows, s.
    disturbance_time : float or None, optional
        When the payload arrives; None or beyond the horizon means no
        disturbance.
    wall_normal, wall_point : array_like of 3, optional
        The wall's unit normal n and rest point p_e.

    Returns
    -------
    dict
        The keys of :data:`METRIC_KEYS`, design.md section 11's; among
        them ``sliding_max_steady``, the largest ``abs(S)`` per joint
        (rad/s) in the chattering index's window. Per-joint values are
        lists of 3; a value that the run cannot define (no disturbance, too
        short a run, too coarse a log: ``chattering_index`` needs 1 kHz,
        ``tau_hf_rms_Nm`` 2 kHz) is None.
    """
    time = np.asarray(result.time)
    if time.size == 0:
        # A run stopped at its start (a diverged start state).
        return dict.fromkeys(METRIC_KEYS)
    sig = result.signals
    normal = np.asarray(wall_normal, float)
    normal = normal / np.linalg.norm(normal)
    end = time[-1]
    steady = _window(time, settling_time)
    has_disturbance = (disturbance_time is not None
                       and disturbance_time < end)

    error = sig["p"] - sig["p_d"]
    in_plane = error - np.outer(error @ normal, normal)
    in_plane_norm = np.linalg.norm(in_plane, axis=1)
    force_error = sig["F"] - sig["F_d"]
    out = {}
    out["position_error_rms_m"] = _rms(in_plane_norm[steady])
    out["position_error_max_m"] = _max_abs(in_plane_norm[steady])
    out["penetration_mean_m"] = (np.mean(
        (sig["p"][steady] - np.asarray(wall_point)) @ normal)
        if steady.any() else None)

    if has_disturbance:
        pre = _window(time, settling_time, disturbance_time)
        post = _window(time, disturbance_time + POST_WINDOW_DELAY_S)
        after = _window(time, disturbance_time)
    else:
        pre, post, after = steady, np.zeros_like(steady), np.zeros_like(steady)
    for name, mask in (("pre", pre), ("post", post)):
        out[f"force_error_rms_N_{name}"] = _rms(force_error[mask])
        out[f"force_error_max_N_{name}"] = _max_abs(force_error[mask])
    if has_disturbance:
        # A NaN error (the last row of a run that stopped on it) is not
        # within the band: nothing shows that the force came back.
        outside = ~(np.abs(force_error[after]) < 1.0)
        t_after = time[after]
        if not outside.any():
            out["force_recovery_s"] = 0.0
        elif outside[-1]:
            out["force_recovery_s"] = None
        else:
            last = np.flatnonzero(outside)[-1]
            out["force_recovery_s"] = float(t_after[last + 1]
                                            - disturbance_time)
    else:
        out["force_recovery_s"] = None

    out["joint_error_rms_rad"] = _rms(sig["q"][steady] - sig["q_d"][steady])
    out["motor_error_rms_rad"] = _rms(sig["theta"][steady]
                                      - sig["theta_d"][steady])
    observed = _window(time, OBSERVER_START_S)
    out["observer_error_max_rad"] = _max_abs(
        sig["q_hat"][observed] - sig["q"][observed])
    out["flex_max_rad"] = _max_abs(sig["theta"] - sig["q"])
    out["convergence_s"] = _time_after_which(
        time, np.all(np.abs(sig["q"] - sig["q_d"]) < 1e-3, axis=1))

    chatter = post if has_disturbance else steady
    tau = sig["tau"]
    if chatter.sum() > 2:
        t_win, tau_win = time[chatter], tau[chatter]
        out["chattering_index"] = _variation_per_second(
            t_win, tau_win, CHATTER_SAMPLE_RATE_HZ)
        out["tau_hf_rms_Nm"] = _high_pass_rms(t_win, tau_win, HF_CUTOFF_HZ)
        out["sliding_max_steady"] = _max_abs(sig["S"][chatter])
    else:
        out["chattering_index"] = out["tau_hf_rms_Nm"] = None
        out["sliding_max_steady"] = None
    out["tau_peak_Nm"] = _max_abs(tau[steady])

    meta = result.meta
    out["wall_time_s"] = meta.get("wall_time_s")
    out["simulated_s"] = float(end - time[0])
    out["rhs_evaluations"] = meta.get("rhs_evaluations")
    out["engine"] = meta.get("engine")
    out["solver"] = meta.get("solver")
    return {key: _jsonable(out[key]) for key in METRIC_KEYS}


def contact_lost_at(result, settling_time=1.0):
    """First time after the settling time at which the true force is 0.

    The wall pushes only while the arm presses into it (design.md section
    3), so F = 0 N there means the arm has left it and the task failed,
    whatever the other metrics say.

    Parameters
    ----------
    result : SimulationResult
        With the true contact force under ``F``.
    settling_time : float, optional
        s.

    Returns
    -------
    float or None
        The time, s, or None if the contact held (or the run ended before
        the settling time).
    """
    time = result.time
    lost = (time >= settling_time) & (
        np.asarray(result.signals["F"]).reshape(len(time)) <= 0.0)
    return float(time[np.argmax(lost)]) if lost.any() else None


def empty_metric_reasons(end, settling_time, disturbance_time,
                         diverged=False):
    """Why a run that ends at `end` leaves metrics of design.md section 11
    empty.

    Only the windows are judged here: a metric that a long enough run can
    still leave undefined (``convergence_s`` when the errors never settle,
    ``force_recovery_s`` when the force never comes back) is not named.

    Parameters
    ----------
    end : float
        The run's last time (its horizon, or where it stopped), s.
    settling_time : float
        ``task.settling_time``, s.
    disturbance_time : float or None
        When the payload arrives (``Scenario.disturbance_time``), s; None
        without a payload.
    diverged : bool, optional
        The run stopped at `end` instead of reaching its horizon.

    Returns
    -------
    dict
        Metric key to the reason, for the keys of :data:`STEADY_METRICS`,
        :data:`POST_METRICS`, :data:`CHATTER_METRICS` and
        ``observer_error_max_rad`` that the run cannot define.
    """
    # "the horizon 1.5 s ends before ..." or "the run diverged at t = 1.2 s,
    # before ...": the same reasons, whichever way the run ended.
    if diverged:
        subject = f"the run diverged at t = {end:.4g} s,"
        passes = f"{subject} before"
    else:
        subject = f"the horizon {end:g} s"
        passes = f"{subject} ends before"
    reasons = {}
    # compare's test and words (flexforce.analysis.compare.compare), so that
    # both commands explain an empty steady window alike.
    if end <= settling_time:
        steady = (f"{passes} task.settling_time = {settling_time:g} s"
                  if diverged else f"{subject} does not pass "
                  f"task.settling_time = {settling_time:g} s")
        reasons.update(dict.fromkeys(STEADY_METRICS, steady))
    elif disturbance_time is not None and \
            disturbance_time <= settling_time < end:
        # The window before the payload, [t_s, t_dist), has no room.
        reasons.update(dict.fromkeys(
            ("force_error_rms_N_pre", "force_error_max_N_pre"),
            f"the payload at {disturbance_time:g} s arrives before "
            f"task.settling_time = {settling_time:g} s"))
    if disturbance_time is None:
        post = "the scenario has no payload (plant.payload_mass = 0)"
    elif end <= disturbance_time:
        post = f"{passes} the payload at {disturbance_time:g} s"
    elif end <= disturbance_time + POST_WINDOW_DELAY_S:
        post = (f"{passes} the post-disturbance window starts at "
                f"{disturbance_time + POST_WINDOW_DELAY_S:g} s (the payload "
                f"at {disturbance_time:g} s + {POST_WINDOW_DELAY_S:g} s)")
    else:
        post = None
    if post is not None:
        reasons.update(dict.fromkeys(POST_METRICS[:2], post))
    if post is not None and (disturbance_time is None
                             or end <= disturbance_time):
        # Recovery is timed from the payload on; once it has arrived the
        # metric is defined whether or not the later window is reached.
        reasons["force_recovery_s"] = post
    # The chattering window follows compute_metrics: after the payload when
    # it arrives within the run, the steady window otherwise.
    if disturbance_time is not None and disturbance_time < end:
        chatter = post
    else:
        chatter = reasons.get(STEADY_METRICS[0])
    if chatter is not None:
        reasons.update(dict.fromkeys(CHATTER_METRICS, chatter))
    if end <= OBSERVER_START_S:
        reasons["observer_error_max_rad"] = (
            f"{passes} the observer's window starts at "
            f"{OBSERVER_START_S:g} s")
    return reasons


def _jsonable(value):
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        number = float(array)
        return None if not math.isfinite(number) else number
    return [None if not math.isfinite(v) else float(v) for v in array]
