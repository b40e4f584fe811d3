"""What a run's report and a sweep's summary say when a run cannot measure.

A claim of the paper is judged "holds" or "does not hold" only on a metric
that the run measured; a run too short for the metric's window, or one
that diverged first, gets "not measured" and the reason. The runs here are
synthetic signals (no simulation): their metrics come from
:func:`~flexforce.analysis.metrics.compute_metrics` like a real run's.
"""

import dataclasses
import re

import numpy as np
import pytest

from flexforce.analysis import run as run_module
from flexforce.analysis.report import ringing, write_report
from flexforce.analysis.results import SimulationResult
from flexforce.analysis.run import run_scenario, scenario_metrics
from flexforce.diagrams.scenario import default_scenario

SCENARIO = default_scenario()
"""The paper's task: settling time 1 s, a 2 kg payload at 2 s."""

RATE_HZ = 4000.0
"""Fast enough for tau_hf_rms_Nm (above 4 x its 500 Hz cut-off)."""

CLAIMS = {"convergence": "errors converge in under 1 s",
          "tracking": "accurate joint and Cartesian tracking",
          "force": "force held at"}
"""The first words of each judged claim's row in report.md."""


def synthetic_result(end, *, joint_error=1e-4, position_error=1e-4,
                     force_error=0.1, diverged=False, start_error=None):
    """A run of `end` seconds with constant errors (no simulation).

    Parameters
    ----------
    end : float
        Last time, s.
    joint_error : float
        q - q_d on every joint, rad: below 1e-3 converges from t = 0.
    position_error : float
        In-plane (y) contact-point error, m.
    force_error : float
        F - F_d, N.
    diverged : bool
        Mark the run as stopped by the engine at `end`.
    start_error : float, optional
        q - q_d over the first 0.2 s instead, rad (a start transient).
    """
    time = np.arange(int(round(end * RATE_HZ)) + 1) / RATE_HZ
    count = time.size
    q = np.tile([0.1, -0.4, 0.3], (count, 1))
    contact = np.tile([0.5, 0.0, 0.65], (count, 1))
    desired = np.full(count, 200.0)
    error = np.full((count, 1), joint_error)
    if start_error is not None:
        error[time < 0.2] = start_error
    signals = dict(
        q=q, q_d=q - error, theta=q + 1e-5, theta_d=q + 1e-5,
        q_hat=q, p=contact + [0.0, position_error, 0.0], p_d=contact,
        F=desired + force_error, F_d=desired,
        tau=np.outer(np.sin(2 * np.pi * 50 * time), [1.0, 2.0, 3.0]),
        S=np.zeros((count, 3)))
    meta = dict(status="ok", reason=None, wall_time_s=1e-3,
                engine="synthetic", solver="none", rhs_evaluations=count)
    if diverged:
        meta.update(status="diverged", reason="synthetic divergence")
    return SimulationResult(time, signals, meta=meta)


def claim_rows(report):
    """The verdict cell of each judged claim, by claim."""
    rows = {}
    for line in report.splitlines():
        for name, start in CLAIMS.items():
            if line.startswith(f"| {start}"):
                rows[name] = line.rstrip("|").rsplit("|", 1)[1].strip()
    assert set(rows) == set(CLAIMS), report
    return rows


def report_of(tmp_path, result, scenario=SCENARIO):
    metrics = scenario_metrics(result, scenario)
    path = write_report(tmp_path / "report.md", scenario, result, metrics)
    return path.read_text(), metrics


# -- report.md ----------------------------------------------------------------

def test_a_run_shorter_than_the_settling_time_measures_no_window_claim(
        tmp_path):
    # Errors above 1e-3 rad at the end, as in the paper's task at 0.5 s.
    report, metrics = report_of(tmp_path, synthetic_result(
        0.5, joint_error=2e-3))
    assert metrics["position_error_rms_m"] is None
    assert metrics["force_error_rms_N_post"] is None
    assert metrics["convergence_s"] is None
    verdicts = claim_rows(report)
    for name, text in verdicts.items():
        assert text.startswith("not measured: "), (name, text)
        assert "does not hold" not in text
    assert "does not pass task.settling_time = 1 s" in verdicts["tracking"]
    assert "before the payload at 2 s" in verdicts["force"]
    assert "before the claimed 1 s" in verdicts["convergence"]
    # The row says what the run saw, not "from t = n/a".
    assert "from t = n/a" not in report
    # The n/a values of the metrics table say why.
    assert re.search(r"n/a \(.*`position_error_rms_m`.*\): the horizon 0\.5 s "
                     r"does not pass task\.settling_time = 1 s", report)


def test_a_run_that_ends_before_the_payload_still_judges_the_tracking(
        tmp_path):
    report, metrics = report_of(tmp_path, synthetic_result(
        1.5, start_error=2e-3))
    assert metrics["force_error_rms_N_post"] is None
    verdicts = claim_rows(report)
    assert verdicts["tracking"] == "holds (1 mm)"
    assert verdicts["convergence"] == "holds"
    assert verdicts["force"] == ("not measured: the horizon 1.5 s ends "
                                 "before the payload at 2 s")


def test_a_run_between_the_payload_and_its_window_says_where_it_starts(
        tmp_path):
    report, _ = report_of(tmp_path, synthetic_result(2.2))
    assert claim_rows(report)["force"] == (
        "not measured: the horizon 2.2 s ends before the post-disturbance "
        "window starts at 2.5 s (the payload at 2 s + 0.5 s)")


def test_a_diverged_run_measures_nothing_it_did_not_reach(tmp_path):
    report, _ = report_of(tmp_path, synthetic_result(
        0.3, joint_error=5e-3, diverged=True))
    assert "**The simulation diverged**" in report
    verdicts = claim_rows(report)
    for name, text in verdicts.items():
        assert text.startswith("not measured: the run diverged at t = 0.3 s"),\
            (name, text)
    assert verdicts["tracking"].endswith("before task.settling_time = 1 s")
    assert verdicts["force"].endswith("before the payload at 2 s")
    assert "from t = n/a" not in report


def test_a_diverged_run_does_not_converge_for_good(tmp_path):
    # Errors below 1e-3 rad up to the stop: convergence_s is measured, but
    # "for good" cannot be judged on a run that blew up.
    report, metrics = report_of(tmp_path, synthetic_result(0.3,
                                                           diverged=True))
    assert metrics["convergence_s"] == 0.0
    assert claim_rows(report)["convergence"] == (
        "not measured: the run diverged at t = 0.3 s; its errors cannot be "
        "followed to the end")
    assert "until the stop at t = 0.3 s" in report


def test_a_measured_failing_claim_still_does_not_hold(tmp_path):
    report, metrics = report_of(tmp_path, synthetic_result(
        3.0, joint_error=2e-3, position_error=5e-3, force_error=3.0))
    assert metrics["force_error_rms_N_post"] == pytest.approx(3.0)
    verdicts = claim_rows(report)
    assert verdicts == {"convergence": "does not hold",
                        "tracking": "does not hold (1 mm)",
                        "force": "does not hold (1 N)"}
    assert "not measured" not in report


def test_a_measured_passing_run_holds(tmp_path):
    report, _ = report_of(tmp_path, synthetic_result(3.0, start_error=2e-3))
    assert claim_rows(report) == {"convergence": "holds",
                                  "tracking": "holds (1 mm)",
                                  "force": "holds (1 N)"}


def test_a_run_that_leaves_the_wall_says_when(tmp_path):
    result = synthetic_result(3.0)
    force = result.signals["F"]
    force[int(0.5 * RATE_HZ)] = 0.0      # the approach: not a failure
    report, _ = report_of(tmp_path, result)
    assert "left the wall" not in report
    force[int(2.25 * RATE_HZ):int(2.3 * RATE_HZ)] = 0.0
    report, _ = report_of(tmp_path, result)
    assert ("**The arm left the wall** at t = 2.25 s (F = 0 N after the "
            "settling time of 1 s)") in report


def test_errors_that_never_leave_the_band_do_not_confirm_convergence(
        tmp_path):
    # The paper's task starts on the path: its largest |q - q_d| is 1.9e-4
    # rad, so convergence_s = 0 says nothing about converging.
    report, metrics = report_of(tmp_path, synthetic_result(3.0))
    assert metrics["convergence_s"] == 0.0
    assert claim_rows(report)["convergence"] == (
        "not measured: the joint errors never reach 1e-3 rad (the task "
        "starts on the path): nothing to converge from")
    assert "joint errors below 1e-3 rad throughout" in report


def _ringing_result(amplitude):
    """A 2-s run whose deflection rings at 97 Hz on joints 1 and 2; joint 3
    rings at 97.5 Hz, between two bins of a 1-s spectrum, with a weaker
    146 Hz mode (0.7 of it) on a bin, as the paper's task's joint 3 does."""
    result = synthetic_result(2.0)
    time = result.time
    fast = amplitude * np.stack([
        np.sin(2 * np.pi * 97.0 * time), np.sin(2 * np.pi * 97.0 * time),
        np.sin(2 * np.pi * 97.5 * time)
        + 0.7 * np.sin(2 * np.pi * 146.0 * time)], axis=1)
    result.signals["theta"] = result.signals["q"] + 1e-5 + fast
    return result


def test_ringing_finds_the_strongest_mode_between_bins():
    # Unwindowed, the 97.5 Hz line loses 36 % to leakage and the weaker
    # 146 Hz line wins; a Hann window loses 15 %.
    frequency = np.round(ringing(_ringing_result(2e-5), 1.0, 2.0)[
        "frequency_hz"], 6)
    assert frequency[:2].tolist() == [97.0, 97.0]
    assert frequency[2] in (97.0, 98.0)


def test_the_ringing_paragraph_says_whether_the_joints_are_damped(tmp_path):
    report, _ = report_of(tmp_path, _ringing_result(2e-5))
    assert "nothing damps the links" in report
    assert "carries a component at [97, 97, 9" in report
    damped_scenario = SCENARIO.replace(plant=dataclasses.replace(
        SCENARIO.plant, joint_damping=50.0))
    damped, _ = report_of(tmp_path, _ringing_result(2e-8), damped_scenario)
    assert "nothing damps" not in damped
    assert ("The plant's joints are damped (D = [50, 50, 50] N m s/rad). "
            "Between t_s = 1 s and 2 s the deflection theta - q above 20 Hz "
            "stays under 1e-06 rad peak to peak") in damped
    assert "no ringing to speak of" in damped


def test_claim_verdicts_on_metrics_dicts():
    from flexforce.analysis.report import claim_verdicts
    empty = dict.fromkeys(["convergence_s", "position_error_rms_m",
                           "force_error_rms_N_post"])
    short = claim_verdicts(SCENARIO, {**empty, "simulated_s": 0.5})
    assert all(v.startswith("not measured: ") for v in short.values())
    # NaN is as empty as None (a metric read back from a table).
    nan = claim_verdicts(SCENARIO, {"convergence_s": 0.2,
                                    "position_error_rms_m": 2e-4,
                                    "force_error_rms_N_post": np.nan,
                                    "simulated_s": 1.5})
    assert nan == {"convergence": "holds", "tracking": "holds (1 mm)",
                   "force": "not measured: the horizon 1.5 s ends before "
                            "the payload at 2 s"}
    # Even an empty metric that no window explains is not a failure.
    odd = claim_verdicts(SCENARIO, {**empty, "convergence_s": 0.2,
                                    "simulated_s": 6.0})
    assert odd["tracking"] == ("not measured: the run leaves "
                               "position_error_rms_m empty")
    # A long run whose errors are still above 1e-3 rad at its end
    # (convergence_s None) measured the claim, and does not meet it.
    unsettled = claim_verdicts(SCENARIO, {
        **empty, "position_error_rms_m": 2e-3,
        "force_error_rms_N_post": 0.5, "simulated_s": 6.0})
    assert unsettled == {"convergence": "does not hold",
                         "tracking": "does not hold (1 mm)",
                         "force": "holds (1 N)"}
    stopped = claim_verdicts(SCENARIO, {**empty, "simulated_s": 4.0},
                             diverged=True)
    assert all(v.startswith("not measured: the run diverged at t = 4 s")
               for v in stopped.values())
    no_payload = SCENARIO.replace(plant=dataclasses.replace(
        SCENARIO.plant, payload_mass=0.0))
    assert claim_verdicts(no_payload, {**empty, "simulated_s": 6.0})[
        "force"] == ("not measured: the scenario has no payload "
                     "(plant.payload_mass = 0)")


# -- the notes of a short run ------------------------------------------------

@pytest.fixture
def fake_simulation(monkeypatch):
    """run_scenario with a synthetic run in place of the diagram's."""
    import flexforce.analysis.plots as plots
    monkeypatch.setattr(run_module, "_diagram", lambda scenario, log: None)
    monkeypatch.setattr(
        run_module, "simulate",
        lambda diagram, scenario, engine=None, progress=True:
        synthetic_result(scenario.task.horizon))
    # Drawing the figures is not what is tested here.
    monkeypatch.setattr(plots, "paper_figures", lambda *a, **k: [])


@pytest.mark.parametrize("horizon, expected", [
    (0.5, ["note: the horizon 0.5 s does not pass task.settling_time = 1 s; "
           "steady-state metrics will be empty",
           "note: the horizon 0.5 s ends before the payload at 2 s; "
           "post-disturbance metrics"]),
    (1.5, ["note: the horizon 1.5 s ends before the payload at 2 s; "
           "post-disturbance metrics"]),
    (3.0, []),
])
def test_a_short_run_says_which_metrics_will_be_empty(
        tmp_path, fake_simulation, horizon, expected):
    lines = []
    run_scenario(SCENARIO, tmp_path, horizon=horizon,
                 engine="python-control", log=lines.append)
    notes = [line for line in lines if line.startswith("note:")
             and "metrics" in line]
    assert len(notes) == len(expected), lines
    for note, start in zip(notes, expected):
        assert note.startswith(start)
    # Said before the run, so that the wait ends with no surprise.
    if notes:
        assert lines.index(notes[-1]) < next(
            i for i, line in enumerate(lines) if line.startswith("simulating"))


def test_a_long_python_control_run_says_how_long_it_takes(
        tmp_path, fake_simulation):
    lines = []
    run_scenario(SCENARIO, tmp_path, horizon=3.0, engine="python-control",
                 log=lines.append)
    assert ("note: python-control's solver takes a minute or two per "
            "simulated second of this diagram, 3 to 6 min here; the "
            "compiled engine takes seconds") in lines
    lines = []
    run_scenario(SCENARIO, tmp_path, horizon=0.5, engine="python-control",
                 log=lines.append)
    assert not any("python-control's solver" in line for line in lines)


def test_a_quiet_run_prints_no_note(tmp_path, fake_simulation):
    lines = []
    run_scenario(SCENARIO, tmp_path, horizon=0.5, engine="python-control",
                 progress=False, log=lines.append)
    assert not [line for line in lines if line.startswith("note:")]
    # The report still says why.
    assert "not measured" in (tmp_path / "report.md").read_text()


# -- sweep summaries ----------------------------------------------------------

def sweep_runner(diagram, scenario, params, horizon=None):
    """The batch contract with synthetic runs of the sweep's horizon."""
    return [synthetic_result(horizon) for _ in params]


def summary_of(tmp_path, horizon, space):
    from flexforce.analysis.sweep import run_sweep
    from flexforce.analysis.sweep_report import SweepTable, summary_lines
    run_sweep(SCENARIO, space, tmp_path, runner=sweep_runner,
              horizon=horizon, progress=False)
    return summary_lines(SweepTable(tmp_path))


def test_a_sweep_summary_says_which_metrics_no_point_has_and_why(tmp_path):
    lines = summary_of(tmp_path, 1.5, ["stc_beta=40,60"])
    empty = [line for line in lines if line.startswith("no ok point has")]
    assert len(empty) == 1, lines
    assert empty[0].startswith("no ok point has force_error_rms_N_post, "
                               "force_error_max_N_post, force_recovery_s")
    assert empty[0].endswith(": the horizon 1.5 s ends before the payload "
                             "at 2 s")
    assert "position_error_rms_m" not in empty[0]


def test_a_sweep_summary_uses_each_point_s_payload(tmp_path):
    lines = summary_of(tmp_path, 1.5, ["plant_payload_time=3,4"])
    empty = [line for line in lines if line.startswith("no ok point has")]
    assert empty == [
        "no ok point has force_error_rms_N_post, force_error_max_N_post, "
        "force_recovery_s: the horizon 1.5 s ends before the payload at 3 s;"
        " the horizon 1.5 s ends before the payload at 4 s"]


def test_a_long_enough_sweep_summary_names_no_empty_metric(tmp_path):
    lines = summary_of(tmp_path, 3.0, ["stc_beta=40,60"])
    assert not [line for line in lines if line.startswith("no ok point")]


def test_a_sweep_summary_counts_the_ok_points_it_could_not_judge(tmp_path):
    # 0.5 s: before the settling time's window has room; 2.3 s: the
    # payload at 2 s leaves only the window before it.
    lines = summary_of(tmp_path / "short", 0.5, ["stc_beta=40,60"])
    assert ("  2 of the ok points: too short to judge: the run ends at 0.5 s,"
            " the judged window starts at 1 s") in lines
    lines = summary_of(tmp_path / "payload", 2.3, ["stc_beta=40,60"])
    assert ("  2 of the ok points: judged before the payload only: the "
            "window after it starts at 2.5 s, the run ends at 2.3 s") in lines
    lines = summary_of(tmp_path / "long", 3.0, ["stc_beta=40,60"])
    assert not [line for line in lines if "of the ok points" in line]


def test_no_default_pareto_front_on_a_metric_no_point_has(tmp_path,
                                                          monkeypatch,
                                                          capsys):
    from flexforce.analysis import cli
    lines = summary_of(tmp_path, 0.5, ["stc_beta=40,60"])
    assert any(line.startswith("no ok point has") and "chattering_index"
               in line for line in lines)
    monkeypatch.setattr(cli, "_COMMAND_MODULES",
                        ("flexforce.analysis.cli_sweep",))
    assert cli.main(["sweep-report", str(tmp_path)]) == 0
    assert "Pareto front" not in capsys.readouterr().out
    assert not (tmp_path / "pareto.png").exists()
