"""The comparison the paper claims but does not show: controllers x conditions.

Every (controller, condition) pair is simulated on the same task; each run
that completes gets the metrics of design.md section 11, and a run that
fails or diverges is recorded as such. The outputs, in one folder:

- ``comparison.csv``: one row per pair, every metric (per-joint values in
  columns ``key[0..2]``), status and reason;
- ``comparison.md``: the main metrics as a table, links to the figures and
  the summary of the paper's claims;
- ``torque_<condition>.png``: per condition, each joint's torque against
  time beside its amplitude spectrum, one line per controller;
- ``runs/<controller>@<condition>/``: ``signals.npz`` (the signals the
  metrics and plots use), ``metrics.json``, ``run.json`` (status, reason,
  engine meta) and ``scenario.toml``.

The summary is computed from the table (:func:`claims`): whether the fuzzy
sign gives less chattering than the plain sign, than first-order SMC and
than a boundary layer, measured three ways (total variation of tau per
second, RMS of tau above 500 Hz, ``sup |S|`` in steady state), whether the
paper's controller converges faster than each baseline, and whether it
completes the task when its model is wrong.

Metrics judge the physical robot: when the realism blocks measure a signal
(``theta``, ``dtheta``, ``F``, ``f``), the metrics use the true value and
the measurement is kept as ``<name>_measured`` (:func:`physical_signals`).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
import time as _time
from pathlib import Path

import numpy as np

from flexforce.blocks.baselines import (MotorPDParams, SlidingModeParams,
                                        motor_pd, rigid_idm, rigid_observer,
                                        sliding_mode)
from flexforce.blocks.params import whole_steps
from flexforce.blocks.robot import inverse_kinematics, mass_matrix
from flexforce.blocks.reference import circle_output
from flexforce.diagrams.hybrid import hybrid_force_position
from flexforce.diagrams.scenario import default_scenario

from .compare_names import (CONDITIONS, CONTROLLERS, DEFAULT_CONDITIONS,
                            DEFAULT_CONTROLLERS, REALISTIC)
from .errors import SimulationDiverged
from .metrics import HF_CUTOFF_HZ, METRIC_KEYS, contact_lost_at
from .results import SimulationResult
from .run import horizon_notes, scenario_metrics
from .simulate import simulate

__all__ = ["CONTROLLERS", "CONDITIONS", "DEFAULT_CONTROLLERS",
           "DEFAULT_CONDITIONS", "controller_setup", "apply_condition",
           "check_names", "default_engine", "physical_signals", "run_pair",
           "compare", "claims", "summary_markdown", "PairRun", "Comparison",
           "CHATTERING_MEASURES", "CHATTERING_BASELINES", "SAVED_SIGNALS"]

CHATTERING_MEASURES = (
    ("chattering_index", "total variation of tau", "N m/s"),
    ("tau_hf_rms_Nm", "RMS of tau above 500 Hz", "N m"),
    ("sliding_max_steady", "sup |S| in steady state", "rad/s"),
)
"""The three chattering metrics, their descriptions and units."""

SAVED_SIGNALS = ("q", "q_d", "theta", "theta_d", "q_hat", "p", "p_d", "F",
                 "F_d", "tau", "tau_cmd", "S", "sgn", "theta_measured",
                 "dtheta_measured", "F_measured")
"""Signals written to each run's ``signals.npz`` (what the metrics and
figures need; the full log of a 6 s run is tens of megabytes)."""

NOISE_RATE_STD = 1e-3
NOISE_FORCE_STD = 0.5
TORQUE_LIMIT = 100.0
DAMPING_RATIO = 0.05

# Markdown table: metric key, column title, number format.
_TABLE = (
    ("position_error_rms_m", "pos. err. RMS [mm]", 1e3),
    ("force_error_rms_N_pre", "F err. RMS pre [N]", 1.0),
    ("force_error_rms_N_post", "F err. RMS post [N]", 1.0),
    ("force_recovery_s", "F recovery [s]", 1.0),
    ("joint_error_rms_rad", "q err. RMS [mrad]", 1e3),
    ("convergence_s", "convergence [s]", 1.0),
    ("chattering_index", "TV(tau) [N m/s]", 1.0),
    ("tau_hf_rms_Nm", "tau > 500 Hz RMS [N m]", 1.0),
    ("sliding_max_steady", "sup abs(S) [rad/s]", 1.0),
    ("tau_peak_Nm", "tau peak [N m]", 1.0),
    ("wall_time_s", "wall [s]", 1.0),
)


def check_names(controllers, conditions):
    """Raise ValueError naming an unknown or out-of-range name."""
    for name in controllers:
        if name not in CONTROLLERS:
            raise ValueError(f"--controllers: unknown controller {name!r}; "
                             f"accepted: {', '.join(CONTROLLERS)}")
    for name in conditions:
        for part in name.split("+"):
            if _condition_part(part) is None:
                raise ValueError(
                    f"--conditions: unknown condition {part!r}; accepted: "
                    f"{', '.join(CONDITIONS)}, digital-<f>khz, heavy-<n>, "
                    f"light-<n>, and names joined by '+'")


def controller_setup(name, scenario):
    """The scenario and block replacements that make controller `name`.

    The super-twisting variants are configurations of the paper's blocks
    (the switching block's ``stc_sign``); the baselines replace blocks.
    Their model of B and K is the super-twisting controller's, model errors
    included, and their sliding surface has its beta.

    Parameters
    ----------
    name : str
        A key of :data:`~flexforce.analysis.compare_names.CONTROLLERS`.
    scenario : Scenario

    Returns
    -------
    (Scenario, dict)
        The scenario to simulate and the ``replace=`` of
        :func:`~flexforce.diagrams.hybrid.hybrid_force_position` (new
        blocks on every call: the diagram builder renames them).
    """
    check_names([name], [])
    model = scenario.block_params()["controller"]

    def with_sign(mode):
        return scenario.replace(sign=dataclasses.replace(scenario.sign,
                                                         stc_sign=mode))

    if name == "fstsmc":
        return with_sign("fuzzy"), {}
    if name == "stsmc":
        return with_sign("sign"), {}
    if name == "stsmc-bl":
        return with_sign("sat"), {}
    if name == "smc":
        params = SlidingModeParams(beta=model.beta,
                                   motor_inertia=model.motor_inertia,
                                   joint_stiffness=model.joint_stiffness)
        return with_sign("sign"), {"controller": sliding_mode(params)}
    if name == "pd":
        params = MotorPDParams(motor_inertia=model.motor_inertia,
                               joint_stiffness=model.joint_stiffness)
        return scenario, {"controller": motor_pd(params)}
    return with_sign("fuzzy"), {"idm": rigid_idm(),
                                "observer": rigid_observer()}


MAX_STEP_DIVISOR = 10
"""A ``digital-<f>khz`` condition shortens the engine's step at most this
many times (and the run lengthens as many)."""


def _common_step(dt, *periods):
    """Largest ``dt / n`` that divides every period (the engine needs it)."""
    for n in range(1, MAX_STEP_DIVISOR + 1):
        if all(whole_steps(period, dt / n) for period in periods):
            return dt / n
    return None


def _joint_damping(scenario, ratio):
    """Joint damping D that gives each joint mode `ratio` of critical.

    Each mode is the motor and the link swinging against each other
    through the spring: reduced inertia ``b m / (b + m)`` with m the
    diagonal of M at the start pose, and ``D = 2 ratio sqrt(K b m / (b +
    m))``.
    """
    params = scenario.block_params()
    plant = params["plant"]
    start = circle_output(0.0, np.zeros(0), np.zeros(0),
                          params["reference"].pack())[0:3]
    q0 = inverse_kinematics(start, plant.robot, scenario.ikm.right,
                            scenario.ikm.elbow_up)
    link = np.diag(mass_matrix(q0, plant.robot))
    motor = plant.motor_inertia
    reduced = motor * link / (motor + link)
    return 2.0 * ratio * np.sqrt(plant.joint_stiffness * reduced)


def _with(scenario, field, **changes):
    return scenario.replace(**{field: dataclasses.replace(
        getattr(scenario, field), **changes)})


def _digital(scenario, rate, name):
    solver = scenario.solver
    step = _common_step(solver.dt, 1.0 / rate, 1.0 / solver.log_rate)
    if step is None:
        raise ValueError(
            f"--conditions: {name!r}: no engine step dt/n with n <= "
            f"{MAX_STEP_DIVISOR} (solver.dt = {solver.dt:g} s) divides both "
            f"the hold 1/rate = {1.0 / rate:.6g} s and the log period "
            f"{1.0 / solver.log_rate:g} s; for such a rate set "
            f"realism.controller_rate and solver.dt in a scenario file")
    scenario = _with(scenario, "realism", controller_rate=rate)
    # Sampled, the S' filter is stable only for w_c / rate < 2
    # (SwitchingParams.check_sampled); at lower rates it becomes a backward
    # difference.
    bandwidth = np.minimum(scenario.sign.fuzzy_derivative_bandwidth, rate)
    scenario = _with(scenario, "sign", fuzzy_derivative_bandwidth=bandwidth)
    return _with(scenario, "solver", dt=step)


def _condition_part(name):
    """The transformation of one condition name, or None if unknown.

    Raises
    ------
    ValueError
        For a known pattern with a number out of its range.
    """
    fixed = {
        "ideal": lambda s: s,
        "quantised": lambda s: _with(s, "realism", encoder_counts=2 ** 16),
        "noisy": lambda s: _with(s, "realism", rate_noise=NOISE_RATE_STD,
                                 force_noise=NOISE_FORCE_STD),
        "limited": lambda s: _with(s, "realism", torque_limit=TORQUE_LIMIT),
        "damped": lambda s: _with(s, "plant", joint_damping=_joint_damping(
            s, DAMPING_RATIO)),
    }
    if name in fixed:
        return fixed[name]
    if name == "realistic":
        parts = [_condition_part(p) for p in REALISTIC]

        def combined(scenario):
            for part in parts:
                scenario = part(scenario)
            return scenario
        return combined
    match = re.fullmatch(r"digital-(\d+(?:\.\d+)?)khz", name)
    if match:
        if not float(match[1]) > 0:
            raise ValueError(f"--conditions: {name!r}: the rate of "
                             f"digital-<f>khz must be > 0")
        rate = 1000.0 * float(match[1])
        return lambda s: _digital(s, rate, name)
    match = re.fullmatch(r"(heavy|light)-(\d+(?:\.\d+)?)", name)
    if match:
        if not float(match[2]) < 100:
            raise ValueError(f"--conditions: {name!r}: the model error n of "
                             f"heavy-<n> and light-<n> must be below 100 "
                             f"(%)")
        error = float(match[2]) / 100 * (1 if match[1] == "heavy" else -1)
        return lambda s: _with(s, "model", mass_error=error)
    return None


def apply_condition(scenario, condition):
    """Return `scenario` under a named condition.

    Parameters
    ----------
    scenario : Scenario
    condition : str
        A name of :data:`~flexforce.analysis.compare_names.CONDITIONS`, or
        names joined by ``+``.

    Returns
    -------
    Scenario

    Raises
    ------
    ValueError
        If the name is unknown.
    """
    check_names([], [condition])
    for part in condition.split("+"):
        scenario = _condition_part(part)(scenario)
    return scenario


def default_engine():
    """``"compiled"`` when :func:`~flexforce.analysis.simulate.simulate` can
    use the compiled engine, else ``"python-control"``."""
    from . import engine
    return "compiled" if hasattr(engine, "simulate_compiled") \
        else "python-control"


def physical_signals(result):
    """The result with true values under the measured signals' names.

    A realism block publishes the measurement under the original name and
    the diagram logs the true value as ``<name>_true``; here ``<name>``
    becomes the true value again and the measurement ``<name>_measured``.
    """
    signals = dict(result.signals)
    for name in [n for n in signals if n.endswith("_true")]:
        base = name[:-len("_true")]
        if base in signals:
            signals[base + "_measured"] = signals[base]
        signals[base] = signals.pop(name)
    return SimulationResult(result.time, signals, result.states,
                            result.state_labels, result.meta)


@dataclasses.dataclass
class PairRun:
    """One (controller, condition) run.

    Attributes
    ----------
    controller, condition : str
    status : str
        ``"ok"``, ``"lost contact"`` (completed, with metrics, but the
        arm left the wall after the settling time:
        :func:`~flexforce.analysis.metrics.contact_lost_at`),
        ``"diverged"`` (stopped by the divergence check), ``"failed"`` (an
        error while building or simulating) or ``"unsupported"`` (the
        engine cannot simulate the condition).
    reason : str
        Why it is not ``"ok"``; empty otherwise.
    metrics : dict or None
        design.md section 11 metrics of a completed run.
    time, tau : ndarray or None
        The logged torque, for the figures (the partial run of a diverged
        one).
    directory : Path or None
        Where its files went.
    """

    controller: str
    condition: str
    status: str
    reason: str = ""
    metrics: dict = None
    time: np.ndarray = None
    tau: np.ndarray = None
    directory: Path = None

    @property
    def ok(self):
        return self.status == "ok"


def run_pair(scenario, controller, condition, *, horizon=None, engine=None,
             directory=None):
    """Simulate one controller under one condition; never raises for a run.

    Parameters
    ----------
    scenario : Scenario
    controller : str
        A name of :data:`~flexforce.analysis.compare_names.CONTROLLERS`.
    condition : str
        A name of :data:`~flexforce.analysis.compare_names.CONDITIONS` (or a
        combination).
    horizon : float, optional
        Overrides the scenario's, s.
    engine : str, optional
        :func:`default_engine` by default.
    directory : path, optional
        Where to write the run's files.

    Returns
    -------
    PairRun

    Raises
    ------
    ValueError
        Only for an unknown controller or condition name.
    """
    check_names([controller], [condition])
    engine = engine or default_engine()
    if horizon is not None:
        scenario = _with(scenario, "task", horizon=float(horizon))
    run = PairRun(controller, condition, "ok")
    result = None
    setup = None
    try:
        setup = controller_setup(controller,
                                 apply_condition(scenario, condition))
        if setup[0].realism.digital and engine != "compiled":
            run.status = "unsupported"
            run.reason = ("a sampled controller needs the compiled engine; "
                          "python-control simulates continuous diagrams only")
        else:
            diagram = hybrid_force_position(setup[0], replace=setup[1])
            result = physical_signals(simulate(diagram, setup[0],
                                               engine=engine))
            run.metrics = scenario_metrics(result, setup[0])
            lost = contact_lost_at(result,
                                   setup[0].task.settling_time)
            if lost is not None:
                run.status = "lost contact"
                run.reason = (f"F = 0 N at t = {lost:.4g} s, after the "
                              f"settling time: the arm left the wall")
    except SimulationDiverged as error:
        run.status = "diverged"
        run.reason = error.result.meta.get("reason", str(error))
        result = physical_signals(error.result)
    except Exception as error:  # a failed run is a result, not a crash
        run.status = "failed"
        run.reason = f"{type(error).__name__}: {error}".splitlines()[0]
        run.metrics = None
    if result is not None:
        run.time, run.tau = result.time, result.signals.get("tau")
    if directory is not None:
        _save_run(run, result, setup[0] if setup else None, directory)
    return run


def _save_run(run, result, scenario, directory):
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    run.directory = directory
    if scenario is not None:
        (directory / "scenario.toml").write_text(scenario.to_toml())
    if result is not None:
        kept = {name: result.signals[name] for name in SAVED_SIGNALS
                if name in result.signals}
        np.savez_compressed(directory / "signals.npz", t=result.time, **kept)
    if run.metrics is not None:
        (directory / "metrics.json").write_text(
            json.dumps(run.metrics, indent=2) + "\n")
    meta = {} if result is None else {
        k: v for k, v in result.meta.items()
        if isinstance(v, (str, int, float, bool, type(None)))}
    (directory / "run.json").write_text(json.dumps(
        {"controller": run.controller, "condition": run.condition,
         "status": run.status, "reason": run.reason, "meta": meta},
        indent=2) + "\n")


@dataclasses.dataclass
class Comparison:
    """What :func:`compare` produced.

    Attributes
    ----------
    runs : list of PairRun
    claims : list of dict
        :func:`claims` of the runs.
    files : dict
        ``"csv"``, ``"markdown"`` and ``"figures"`` (list) paths.
    """

    runs: list
    claims: list
    files: dict


def compare(scenario=None, controllers=DEFAULT_CONTROLLERS,
            conditions=DEFAULT_CONDITIONS, out_dir="flexforce-out/compare",
            *, horizon=None, engine=None, log=print):
    """Run every (controller, condition) pair and write the comparison.

    Parameters
    ----------
    scenario : Scenario, optional
        The task; the paper's by default.
    controllers, conditions : sequence of str
        Names of :data:`~flexforce.analysis.compare_names.CONTROLLERS` and
        :data:`~flexforce.analysis.compare_names.CONDITIONS`.
    out_dir : path
    horizon : float, optional
        Overrides the scenario's, s. Below ``task.settling_time`` the
        steady-state metrics are empty.
    engine : str, optional
        :func:`default_engine` by default.
    log : callable, optional
        Progress lines.

    Returns
    -------
    Comparison

    Raises
    ------
    ValueError
        For an unknown controller or condition, or a condition that the
        scenario cannot take (before any run).
    """
    scenario = scenario or default_scenario()
    controllers, conditions = list(controllers), list(conditions)
    check_names(controllers, conditions)
    for name, names in (("controllers", controllers),
                        ("conditions", conditions)):
        if not names:
            raise ValueError(f"{name}: needs at least one name, got none")
    # Both engines refuse the same horizons (simulate); refused here, a
    # bad one fails before any run rather than in every run.
    from .engine import check_horizon
    check_horizon(scenario.task.horizon if horizon is None else horizon,
                  scenario.solver.dt)
    engine = engine or default_engine()
    for condition in conditions:
        apply_condition(scenario, condition)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    span = scenario.task.horizon if horizon is None else horizon
    for note in horizon_notes(scenario, span):
        log(note)
    runs, figures = [], []
    total = len(controllers) * len(conditions)
    for condition in conditions:
        by_condition = []
        for controller in controllers:
            start = _time.perf_counter()
            run = run_pair(scenario, controller, condition, horizon=horizon,
                           engine=engine,
                           directory=out_dir / "runs"
                           / f"{controller}@{condition}")
            log(f"[{len(runs) + 1}/{total}] {controller} @ {condition}: "
                f"{run.status}{' (' + run.reason + ')' if run.reason else ''}"
                f" in {_time.perf_counter() - start:.1f} s")
            runs.append(run)
            by_condition.append(run)
        figure = _torque_figure(by_condition, condition, scenario,
                                out_dir / f"torque_{condition}.png")
        if figure is not None:
            figures.append(figure)
        for run in by_condition:
            run.time = run.tau = None   # the figure has them; free memory
    found = claims(runs)
    csv_path = out_dir / "comparison.csv"
    _write_csv(runs, csv_path)
    md_path = out_dir / "comparison.md"
    _write_markdown(runs, found, figures, scenario, engine, span, md_path)
    return Comparison(runs, found, {"csv": csv_path, "markdown": md_path,
                                    "figures": figures})


# -- tables -----------------------------------------------------------------

def _columns():
    """CSV metric columns: the key, or key[0..2] for per-joint metrics."""
    per_joint = {"joint_error_rms_rad", "motor_error_rms_rad",
                 "observer_error_max_rad", "flex_max_rad", "chattering_index",
                 "tau_hf_rms_Nm", "tau_peak_Nm", "sliding_max_steady"}
    columns = []
    for key in METRIC_KEYS:
        columns += ([f"{key}[{i}]" for i in range(3)] if key in per_joint
                    else [key])
    return columns


def _cell(metrics, column):
    if metrics is None:
        return ""
    match = re.fullmatch(r"(.+)\[(\d)\]", column)
    value = (metrics.get(match[1]) if match else metrics.get(column))
    if match and isinstance(value, list):
        value = value[int(match[2])]
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _write_csv(runs, path):
    columns = _columns()
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["controller", "condition", "status", "reason"]
                        + columns)
        for run in runs:
            writer.writerow([run.controller, run.condition, run.status,
                             run.reason]
                            + [_cell(run.metrics, c) for c in columns])


def _format(value, scale):
    if value is None:
        return "-"
    if isinstance(value, list):
        return " / ".join(_format(v, scale) for v in value)
    return f"{value * scale:.3g}"


def _write_markdown(runs, found, figures, scenario, engine, horizon, path):
    lines = [f"# Controller comparison: scenario '{scenario.name}'", "",
             f"Simulated {horizon:g} s with the {engine} engine. Metrics "
             f"as in design.md section 11 (per-joint values as joint 1 / 2 "
             f"/ 3); '-' where the run cannot define one. sup |S| is each "
             f"controller's own sliding variable: beta e + e' with e = "
             f"theta - theta_d for the sliding-mode controllers (rigid's "
             f"theta_d is q_d), pd's with its own bandwidth in place of "
             f"beta. Generated by `flexforce compare`; nothing here is "
             f"hand-written.", ""]
    lines += ["| controller | condition | status | "
              + " | ".join(title for _, title, _ in _TABLE) + " |",
              "|" + "---|" * (3 + len(_TABLE))]
    for run in runs:
        cells = [_format(run.metrics.get(key), scale) if run.metrics
                 else "-" for key, _, scale in _TABLE]
        status = run.status if run.ok else f"**{run.status}**"
        lines.append(f"| {run.controller} | {run.condition} | {status} | "
                     + " | ".join(cells) + " |")
    failed = [run for run in runs if not run.ok]
    if failed:
        lines += ["", "Runs that failed the task or did not complete:", ""]
        lines += [f"- {run.controller} @ {run.condition}: {run.status}: "
                  f"{run.reason}" for run in failed]
    lines += ["", "Controllers:", ""]
    lines += [f"- `{name}`: {CONTROLLERS[name]}" for name in
              dict.fromkeys(run.controller for run in runs)]
    lines += ["", "Conditions:", ""]
    for name in dict.fromkeys(run.condition for run in runs):
        text = "; ".join(CONDITIONS.get(part, part)
                         for part in name.split("+"))
        lines.append(f"- `{name}`: {text}")
    if figures:
        lines += ["", "## Torques", ""]
        lines += [f"![{Path(f).stem}]({Path(f).name})" for f in figures]
    lines += ["", summary_markdown(found)]
    path.write_text("\n".join(lines) + "\n")


# -- claims -----------------------------------------------------------------

def _mean(value):
    if value is None:
        return None
    values = value if isinstance(value, list) else [value]
    if any(v is None for v in values):
        return None
    return float(np.mean(values))


CHATTERING_BASELINES = ("stsmc", "smc", "stsmc-bl")
"""The controllers whose chattering the paper's is set against: the plain
sign and first-order sliding mode (the paper's claims), and the boundary
layer (not claimed by the paper; the usual way to remove chattering)."""


def claims(runs, paper="fstsmc"):
    """Check the paper's claims against the table of runs.

    For each condition with a completed run of the paper's controller:

    - *chattering* against each of :data:`CHATTERING_BASELINES`: for each
      of :data:`CHATTERING_MEASURES` (averaged over the joints), the
      paper's controller has the smaller value or not; the reason names
      the joints that disagree with the average;
    - *convergence* against every other completed controller: the paper's
      ``convergence_s`` is smaller (a run that never converges counts as
      infinitely slow; one whose error never leaves the 1e-3 rad band has
      0 s);
    - *robustness*, for each condition that changes the controller's
      model (``heavy-<n>``, ``light-<n>``, ``realistic``): the paper's
      controller completes the task (no divergence, no lost contact).

    Parameters
    ----------
    runs : list of PairRun
    paper : str, optional
        The controller whose claims are tested.

    Returns
    -------
    list of dict
        Each with ``claim`` (``"chattering"``, ``"convergence"`` or
        ``"robustness"``), ``condition``, ``against`` (None for
        robustness), ``verdict`` (``"holds"``, ``"partly"``, ``"does not
        hold"``, ``"no difference"`` or ``"not tested"``), ``reason`` and,
        when tested, ``values``: {measure: (paper's, baseline's)}.
    """
    table = {(run.condition, run.controller): run for run in runs}
    conditions = list(dict.fromkeys(run.condition for run in runs))
    others = [controller for controller in dict.fromkeys(
        run.controller for run in runs) if controller != paper]
    found = []
    for condition in conditions:
        for entry, ours, other in _comparable(
                table, condition, paper, CHATTERING_BASELINES, "chattering",
                found):
            found.append({**entry, **_chattering(ours, other)})
        for entry, ours, other in _comparable(
                table, condition, paper, others, "convergence", found):
            found.append({**entry, **_convergence(ours, other)})
        ours = table.get((condition, paper))
        if ours is not None and _changes_model(condition):
            found.append(_robustness(condition, ours, [
                table[condition, name] for name in others
                if (condition, name) in table]))
    return found


def _chattering(ours, other):
    values, wins, disagreeing = {}, 0, []
    for key, _, _ in CHATTERING_MEASURES:
        pair = (_mean(ours.metrics[key]), _mean(other.metrics[key]))
        values[key] = pair
        if None in pair:
            continue
        wins += pair[0] < pair[1]
        per_joint = [(a < b) for a, b in zip(
            np.atleast_1d(ours.metrics[key]), np.atleast_1d(
                other.metrics[key]))]
        against = [j + 1 for j, won in enumerate(per_joint)
                   if won != (pair[0] < pair[1])]
        if against:
            disagreeing.append(
                f"{key} on joint{'s' if len(against) > 1 else ''} "
                f"{', '.join(map(str, against))}")
    measured = sum(None not in v for v in values.values())
    if measured == 0:
        return {"verdict": "not tested",
                "reason": "no steady-state window in the run",
                "values": values}
    verdict = ("holds" if wins == measured else
               "does not hold" if wins == 0 else "partly")
    reason = f"smaller on {wins} of {measured} measures"
    if disagreeing:
        reason += ("; the joints' own values go the other way for "
                   + "; ".join(disagreeing))
    return {"verdict": verdict, "reason": reason, "values": values}


def _convergence(ours, other):
    pair = (ours.metrics["convergence_s"], other.metrics["convergence_s"])
    a, b = (math.inf if v is None else v for v in pair)
    if math.isinf(a) and math.isinf(b):
        verdict, reason = "not tested", "neither converges in the run"
    elif a == b == 0.0:
        verdict, reason = ("no difference", "neither error ever leaves the "
                           "1e-3 rad band")
    elif a < b:
        verdict, reason = "holds", (
            "its error never leaves the 1e-3 rad band" if a == 0.0
            else "converges sooner")
    elif a == b:
        verdict, reason = "no difference", "converge at the same time"
    else:
        verdict, reason = "does not hold", "converges later"
    return {"verdict": verdict, "reason": reason,
            "values": {"convergence_s": pair}}


def _changes_model(condition):
    base = default_scenario()
    return apply_condition(base, condition).model != base.model


def _robustness(condition, ours, others):
    entry = {"claim": "robustness", "condition": condition, "against": None}
    completed = [run.controller for run in others if run.ok]
    context = (f"; completed by {', '.join(completed)}" if completed
               else "; no other controller completed it")
    if ours.ok:
        return {**entry, "verdict": "holds",
                "reason": "completes the task" + context}
    if ours.status in ("failed", "unsupported"):
        return {**entry, "verdict": "not tested",
                "reason": f"{ours.controller} {ours.status}"}
    return {**entry, "verdict": "does not hold",
            "reason": f"{ours.status}: {ours.reason}" + context}


def _comparable(table, condition, paper, candidates, claim, found):
    """``(entry, ours, other)`` for each candidate run at `condition` that
    can be set beside the paper's run; the others go to `found` as "not
    tested", in order."""
    ours = table.get((condition, paper))
    for against in candidates:
        other = table.get((condition, against))
        if other is None:
            continue
        entry = {"claim": claim, "condition": condition, "against": against}
        missing = _untested(ours, other, paper)
        if missing:
            found.append({**entry, "verdict": "not tested", "reason": missing})
            continue
        yield entry, ours, other


def _untested(ours, other, paper):
    if ours is None:
        return f"no {paper} run"
    for run in (ours, other):
        if not run.ok:
            return f"{run.controller} {run.status}"
    return ""


def _show(value, missing="not measured"):
    return missing if value is None else f"{value:.3g}"


def summary_markdown(found, paper="fstsmc"):
    """The claims of :func:`claims` as a short markdown section."""
    lines = ["## The paper's claims, checked against the table", "",
             f"Computed from the metrics above; '{paper}' is the paper's "
             f"controller. Chattering is measured three ways (each averaged "
             f"over the joints, over the steady-state window): "
             + "; ".join(f"{text} [{unit}]"
                         for _, text, unit in CHATTERING_MEASURES)
             + ". Convergence: the time after which |q - q_d| < 1e-3 rad "
               "on every joint for good."]
    titles = {
        ("chattering", "stsmc"): "Less chattering with the fuzzy sign than "
                                 "with the plain sign (stsmc)",
        ("chattering", "smc"): "Less chattering than first-order sliding "
                               "mode control (smc)",
        ("chattering", "stsmc-bl"): "Less chattering than a boundary-layer "
                                    "sign (stsmc-bl; not claimed by the "
                                    "paper, the usual alternative)",
        ("convergence", None): "Faster convergence than the other "
                               "controllers",
        ("robustness", None): "Robust to errors in the controller's model "
                              "(completes the task)",
    }
    for (claim, against), title in titles.items():
        entries = [e for e in found if e["claim"] == claim
                   and (against is None or e["against"] == against)]
        if not entries:
            continue
        lines += ["", f"### {title}", ""]
        for entry in entries:
            head = f"- {entry['condition']}"
            if claim == "convergence":
                head += f", against {entry['against']}"
            text = f"{head}: **{entry['verdict']}**"
            if entry.get("reason"):
                text += f" ({entry['reason']})"
            values = entry.get("values")
            if values and claim == "chattering":
                text += ": " + "; ".join(
                    f"{key} {_show(a)} vs {_show(b)}"
                    for key, (a, b) in values.items())
            elif values:
                a, b = values["convergence_s"]
                text += (f": {_show(a, 'never')} s vs "
                         f"{_show(b, 'never')} s")
            lines.append(text)
    if len(lines) == 2:
        lines.append("")
        lines.append("No claim could be tested: the comparison needs the "
                     f"'{paper}' controller and at least one baseline.")
    return "\n".join(lines) + "\n"


# -- figures ----------------------------------------------------------------

def _spectrum_window(time, scenario):
    """The metrics' chattering window, or the run's second half if short."""
    end = time[-1]
    disturbance = scenario.disturbance_time
    start = (disturbance + 0.5 if disturbance is not None
             and disturbance < end else scenario.task.settling_time)
    window = time >= start - 1e-12
    if window.sum() < 256:
        window = time >= 0.5 * end
    return window


def _torque_figure(runs, condition, scenario, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import signal as sps
    plotted = [run for run in runs if run.tau is not None
               and len(run.time) > 1]
    if not plotted:
        return None
    fig, axes = plt.subplots(3, 2, figsize=(12, 8), squeeze=False)
    colours = dict(zip([run.controller for run in plotted],
                       plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    # The first controller (the paper's, by default) is drawn last, on top.
    for order, run in reversed(list(enumerate(plotted))):
        style = dict(lw=0.7, color=colours.get(run.controller),
                     zorder=len(plotted) - order)
        label = run.controller + ("" if run.ok else f" ({run.status})")
        window = _spectrum_window(run.time, scenario)
        rate = 1.0 / np.median(np.diff(run.time))
        for joint in range(3):
            axes[joint, 0].plot(run.time, run.tau[:, joint], label=label,
                                **style)
            values = run.tau[window, joint]
            if values.size >= 16 and np.all(np.isfinite(values)):
                frequency, density = sps.welch(
                    values, fs=rate, nperseg=min(values.size, 4096),
                    detrend="linear")
                axes[joint, 1].loglog(frequency[1:], np.sqrt(density[1:]),
                                      label=label, **style)
    for joint in range(3):
        axes[joint, 0].set_ylabel(f"tau{joint + 1} [N m]")
        axes[joint, 1].set_ylabel("[N m/sqrt(Hz)]")
        axes[joint, 1].axvline(HF_CUTOFF_HZ, color="0.4", ls="--", lw=0.8)
        for ax in axes[joint]:
            ax.grid(alpha=0.3, which="both")
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("frequency [Hz] (dashed: 500 Hz)")
    axes[0, 0].set_title("motor torque")
    axes[0, 1].set_title("amplitude spectrum, chattering window of the "
                         "metrics")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    axes[0, 0].legend(handles[::-1], labels[::-1], fontsize=7,
                      loc="upper right")
    fig.suptitle(f"Torques under '{condition}'")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
