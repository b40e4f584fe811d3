"""``report.md``: the scenario, the metrics and the paper's claims beside the run."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from flexforce.blocks.plant import static_motor_angles

from .metrics import contact_lost_at

__all__ = ["write_report", "ringing", "claim_verdicts", "verdict",
           "NOT_MEASURED", "CONVERGENCE_CLAIM_S", "RINGING_FLOOR_RAD"]

PAPER_FLEX_MAX_RAD = 3.5e-3
"""The paper's maximum theta - q (section 4)."""


RINGING_FLOOR_RAD = 1e-6
"""Peak to peak of theta - q below which the report sees no ringing: about
one count of a 65536-count motor encoder through the PUMA 560's gears
(1.5e-6, 0.9e-6 and 1.8e-6 rad on joints 1 to 3)."""


def ringing(result, start, stop):
    """Link ringing in ``[start, stop)``: frequency and amplitude.

    Returns
    -------
    dict
        ``frequency_hz`` (dominant frequency of the deflection theta - q
        above 20 Hz, per joint: the peak of its Hann-windowed periodogram,
        which an unwindowed spectrum's leakage can move to a weaker mode),
        ``deflection_pp_rad`` (its peak to peak after removing the slow
        part) and ``torque_pp_Nm`` (peak to peak of the motor torque's part
        above 20 Hz), per joint; None when the window is too short.
    """
    from scipy import signal as sps
    time = result.time
    window = (time >= start) & (time < stop)
    if window.sum() < 64:
        return None
    rate = 1.0 / np.median(np.diff(time))
    sos = sps.butter(2, 20.0, btype="highpass", fs=rate, output="sos")
    deflection = (result.signals["theta"] - result.signals["q"])[window]
    fast = sps.sosfiltfilt(sos, deflection, axis=0)
    torque = sps.sosfiltfilt(sos, result.signals["tau"][window], axis=0)
    freqs, power = sps.periodogram(fast, fs=rate, window="hann", axis=0)
    return {"frequency_hz": freqs[np.argmax(power, axis=0)],
            "deflection_pp_rad": np.ptp(fast, axis=0),
            "torque_pp_Nm": np.ptp(torque, axis=0)}


def _fmt(value, unit="", digits=3):
    if value is None:
        return "n/a"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v, "", digits) for v in value) + "]" + (
            f" {unit}" if unit else "")
    if isinstance(value, str):
        return value
    return f"{value:.{digits}g}" + (f" {unit}" if unit else "")


NOT_MEASURED = "not measured"
"""The verdict of a claim that the run cannot judge, before its reason."""

CONVERGENCE_CLAIM_S = 1.0
"""The paper's convergence claim: joint errors converge in under this, s."""


def _measured(value):
    """`value`, or None when it is missing or not a finite number."""
    if value is None:
        return None
    try:
        return value if math.isfinite(value) else None
    except TypeError:
        return value


def verdict(ok, reason=None, bound=""):
    """A claim's verdict: holds, does not hold, or not measured.

    Parameters
    ----------
    ok : bool or None
        Whether the measured value meets the claim; None when the run
        could not measure it.
    reason : str, optional
        Why it was not measured (used when `ok` is None).
    bound : str, optional
        The claim's threshold, e.g. ``"1 mm"``, shown after a measured
        verdict.

    Returns
    -------
    str
        ``holds (1 mm)``, ``does not hold (1 mm)`` or ``not measured:
        <reason>``.
    """
    if ok is None:
        return f"{NOT_MEASURED}: {reason}" if reason else NOT_MEASURED
    text = "holds" if ok else "does not hold"
    return f"{text} ({bound})" if bound else text


def claim_verdicts(scenario, metrics, diverged=False, end=None):
    """The verdicts of the paper's measurable claims on one run.

    A claim whose metric the run leaves empty is "not measured", with the
    reason (the run does not pass the settling time, ends before the
    payload, or diverged first); an empty metric is never taken for a
    failure. The convergence claim ("for good") is not measured on a
    diverged run either: its errors are not followed to the end.

    Parameters
    ----------
    scenario : Scenario
        Its settling time and payload set the metrics' windows.
    metrics : dict
        From :func:`flexforce.analysis.metrics.compute_metrics` (None, or
        NaN, for a value that the run cannot define).
    diverged : bool, optional
        The run stopped before its horizon.
    end : float, optional
        The run's last time, s; ``metrics["simulated_s"]`` by default.

    Returns
    -------
    dict
        ``convergence`` (errors converge in under 1 s), ``tracking``
        (in-plane RMS under 1 mm) and ``force`` (post-disturbance force
        RMS error under 1 N): each a string of :func:`verdict`.
    """
    from .metrics import empty_metric_reasons
    end = float(metrics["simulated_s"] if end is None else end)
    reasons = empty_metric_reasons(end, scenario.task.settling_time,
                                   scenario.disturbance_time, diverged)
    stopped = f"the run diverged at t = {end:.4g} s"

    def judged(key, test, bound):
        value = _measured(metrics.get(key))
        if value is not None:
            return verdict(bool(test(value)), bound=bound)
        # An empty metric is never a failure: say why it is empty.
        reason = (reasons.get(key) or (stopped if diverged else None)
                  or f"the run leaves {key} empty")
        return verdict(None, reason)

    converge = _measured(metrics.get("convergence_s"))
    if diverged:
        # "For good" means to the end of the task; a run that blew up
        # right after its last sample shows nothing of the kind.
        convergence = verdict(None, f"{stopped}; its errors cannot be "
                                    f"followed to the end")
    elif converge == 0.0:
        # convergence_s is the start: the errors never reached the band's
        # edge, which says nothing about how fast they would converge.
        convergence = verdict(None, "the joint errors never reach 1e-3 rad "
                                    "(the task starts on the path): nothing "
                                    "to converge from")
    elif converge is not None:
        convergence = verdict(converge < CONVERGENCE_CLAIM_S)
    elif end < CONVERGENCE_CLAIM_S:
        # Errors still above 1e-3 rad at, say, 0.5 s may settle by 1 s.
        convergence = verdict(None, f"the horizon {end:g} s ends before the "
                                    f"claimed {CONVERGENCE_CLAIM_S:g} s")
    else:
        convergence = verdict(False)
    return {
        "convergence": convergence,
        "tracking": judged("position_error_rms_m", lambda v: v < 1e-3,
                           "1 mm"),
        "force": judged("force_error_rms_N_post", lambda v: v < 1.0, "1 N"),
    }


def _empty_notes(scenario, metrics, diverged, end):
    """Lines under the metrics table: why the n/a values are empty."""
    from .metrics import empty_metric_reasons
    reasons = empty_metric_reasons(end, scenario.task.settling_time,
                                   scenario.disturbance_time, diverged)
    grouped = {}
    for key, value in metrics.items():
        empty = value is None or (isinstance(value, list) and all(
            v is None for v in value))
        if empty and key in reasons:
            grouped.setdefault(reasons[key], []).append(f"`{key}`")
    return [f"n/a ({', '.join(keys)}): {reason}."
            for reason, keys in grouped.items()]


def _ringing_text(ring, damping, start, stop):
    undamped = not np.any(damping)
    cause = ("The equivalent control cancels the spring on the motor side, "
             "so nothing damps the links (design.md section 12). "
             if undamped else
             f"The plant's joints are damped (D = {_fmt(damping.tolist())} "
             f"N m s/rad). ")
    where = f"Between t_s = {start:g} s and {stop:g} s"
    swing = ring["deflection_pp_rad"]
    if np.all(swing < RINGING_FLOOR_RAD):
        return (cause + f"{where} the deflection theta - q above 20 Hz "
                f"stays under {RINGING_FLOOR_RAD:g} rad peak to peak "
                f"({_fmt(swing.tolist(), 'rad')}): no ringing to speak of.")
    text = (cause + f"{where} the deflection theta - q carries a component "
            f"at {_fmt(ring['frequency_hz'].tolist(), 'Hz')} of peak to "
            f"peak {_fmt(swing.tolist(), 'rad')}, and the torque above 20 Hz "
            f"swings {_fmt(ring['torque_pp_Nm'].tolist(), 'N m')} peak to "
            f"peak.")
    if undamped:
        text += (" It is a property of the paper's scheme: physical joint "
                 "damping (`plant.joint_damping`) or a slower start "
                 "(`task.circle.ramp_time`) reduce it.")
    return text


def write_report(path, scenario, result, metrics, figures=()):
    """Write the run's ``report.md``.

    Parameters
    ----------
    path : path
        The file to write.
    scenario : Scenario
    result : SimulationResult
    metrics : dict
        From :func:`flexforce.analysis.metrics.compute_metrics`.
    figures : iterable of path, optional
        Figure files to link (relative to the report's folder).

    Returns
    -------
    Path
    """
    path = Path(path)
    m = metrics
    diverged = result.meta.get("status") == "diverged"
    end = float(result.time[-1])
    lines = [f"# flexforce run: scenario \"{scenario.name}\"", ""]
    if diverged:
        lines += [f"**The simulation diverged** and stopped after "
                  f"{m['simulated_s']:.4g} s of the {scenario.task.horizon:g}"
                  f" s asked for: {result.meta.get('reason')}. Everything "
                  f"below covers only the part before the stop.", ""]
    lost = contact_lost_at(result, scenario.task.settling_time)
    if lost is not None:
        lines += [f"**The arm left the wall** at t = {lost:.4g} s (F = 0 N "
                  f"after the settling time of "
                  f"{scenario.task.settling_time:g} s): the task failed "
                  f"there, whatever the metrics below say.", ""]
    lines += [
        f"Task: circle of radius {scenario.circle.radius} m about "
        f"{np.round(scenario.circle.centre, 4).tolist()} m in the "
        f"{scenario.circle.plane} plane, period {scenario.circle.period} s "
        f"(speed ramp {scenario.circle.ramp_time} s), pressing "
        f"F_d = {scenario.circle.force} N on a wall of stiffness "
        f"{scenario.wall.stiffness:g} N/m; payload "
        f"{scenario.plant.payload_mass} kg at {scenario.plant.payload_time} s;"
        f" horizon {m['simulated_s']:.3g} s.",
        f"Controller: force PI Kp = {scenario.force.kp}, Ki = "
        f"{scenario.force.ki} 1/s; super-twisting beta = "
        f"{_fmt(scenario.stc.beta.tolist())}, lambda = "
        f"{_fmt(scenario.stc.lam.tolist())}, alpha = "
        f"{_fmt(scenario.stc.alpha.tolist())}, switching "
        f"'{scenario.sign.stc_sign}'; observer G = {scenario.observer.gain}.",
        f"Engine: {m['engine']} ({m['solver']}), wall time "
        f"{_fmt(m['wall_time_s'], 's')}, {m['rhs_evaluations']} right-hand-"
        f"side evaluations.", "",
        "The full scenario is `scenario.toml` beside this report; the "
        "signals are in `signals.csv` / `signals.npz`.", "",
        "## Metrics (design.md section 11)", "",
        "| metric | value |", "|---|---|"]
    for key, value in m.items():
        lines.append(f"| `{key}` | {_fmt(value)} |")
    notes = _empty_notes(scenario, m, diverged, end)
    if notes:
        lines += [""] + notes

    disturbance = scenario.disturbance_time
    converge = m["convergence_s"]
    verdicts = claim_verdicts(scenario, m, diverged, end)
    if _measured(converge) is None:
        converged = (f"joint errors not below 1e-3 rad for good by the end "
                     f"(t = {end:.4g} s)")
    elif diverged:
        converged = (f"joint errors below 1e-3 rad from t = "
                     f"{_fmt(converge, 's')} until the stop at t = "
                     f"{end:.4g} s")
    elif converge == 0.0:
        converged = "joint errors below 1e-3 rad throughout"
    else:
        converged = (f"joint errors below 1e-3 rad for good from t = "
                     f"{_fmt(converge, 's')}")
    lines += ["", "## The paper's claims beside this run", "",
              "| claim (paper) | this run | verdict |", "|---|---|---|"]
    lines.append(
        f"| errors converge in under 1 s | {converged} | "
        f"{verdicts['convergence']} |")
    lines.append(
        f"| accurate joint and Cartesian tracking | joint RMS "
        f"{_fmt(m['joint_error_rms_rad'], 'rad')}; in-plane RMS "
        f"{_fmt(m['position_error_rms_m'], 'm')}, max "
        f"{_fmt(m['position_error_max_m'], 'm')} | "
        f"{verdicts['tracking']} |")
    post = m["force_error_rms_N_post"]
    lines.append(
        f"| force held at {scenario.circle.force:g} N through the "
        f"{scenario.plant.payload_mass:g} kg disturbance | RMS error "
        f"{_fmt(m['force_error_rms_N_pre'], 'N')} before, "
        f"{_fmt(post, 'N')} after; recovery "
        f"{_fmt(m['force_recovery_s'], 's')} | "
        f"{verdicts['force']} |")
    lines.append(
        f"| chattering reduced by the fuzzy sign | total variation "
        f"{_fmt(m['chattering_index'], 'N m/s')}; torque above 500 Hz "
        f"{_fmt(m['tau_hf_rms_Nm'], 'N m RMS')} | one run cannot show a "
        f"reduction: `flexforce compare` runs the baselines |")
    q0 = result.signals["q"][0]
    static = np.abs(static_motor_angles(
        q0, np.asarray(scenario.wall.normal) * scenario.circle.force,
        scenario.plant, time=0.0) - q0)
    lines.append(
        f"| flexibility effect, max theta - q = {PAPER_FLEX_MAX_RAD:g} rad "
        f"| max {_fmt(m['flex_max_rad'], 'rad')}; static deflection at the "
        f"start under F_d: {_fmt(static.tolist(), 'rad')} | differs: see "
        f"below |")
    lines += [
        "", "### Why theta - q is ten times smaller than the paper's", "",
        "At rest the springs carry gravity and the contact force, "
        "theta - q = K^-1 (G(q) + J^T n F). With the joint stiffnesses of the "
        f"paper (K = {scenario.plant.joint_stiffness.tolist()} N m/rad) that "
        f"is {_fmt(float(static.max()), 'rad')} here, joint 3 dominating; the "
        "paper's 3.5e-3 rad would need spring torques about ten times larger "
        "than gravity and 200 N produce (design.md section 4). The model is "
        "not tuned to reproduce the paper's figure.", ""]
    # The ringing window ends at the payload, or where the run ends first.
    stop = end if disturbance is None else min(disturbance, end)
    ring = ringing(result, scenario.task.settling_time, stop)
    if ring is not None:
        lines += ["## The links' ringing", "", _ringing_text(
            ring, scenario.plant.joint_damping, scenario.task.settling_time,
            stop), ""]
    if figures:
        lines += ["## Figures", ""]
        for figure in figures:
            name = Path(figure).name
            lines.append(f"![{name}]({name})")
        lines.append("")
    path.write_text("\n".join(lines))
    return path
