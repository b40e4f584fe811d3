"""Realism blocks, the conditions of the comparison, and flexforce compare.

The sensor models are checked against their definitions (counts of
2 pi / (65536 G), seeded Gaussian noise that scipy's normal distribution
accepts); the comparison table against metrics recomputed from the signals
that its runs saved.
"""

import argparse
import csv
import dataclasses
import json
import math

import numpy as np
import pytest
from scipy import stats

from flexforce.analysis import cli_compare, compare as comparison
from flexforce.analysis import engine
from flexforce.analysis.compare import (PairRun, apply_condition, claims,
                                        physical_signals, summary_markdown)
from flexforce.analysis.errors import SimulationDiverged
from flexforce.analysis.metrics import contact_lost_at
from flexforce.analysis.results import SimulationResult
from flexforce.analysis.run import scenario_metrics
from flexforce.analysis.simulate import initial_state, simulate
from flexforce.blocks.sensors import (encoder, force_sensor, rate_sensor,
                                      torque_limiter)
from flexforce.diagrams.hybrid import check_wiring, hybrid_force_position
from flexforce.diagrams.scenario import (RealismSettings, ScenarioError,
                                         default_scenario, load_scenario)

GEAR_RATIOS = np.array([62.6111, 107.815, 53.7063])


def test_encoder_rounds_to_whole_counts(rng):
    block = encoder()
    counts = 2.0 ** 16 * GEAR_RATIOS / (2 * np.pi)      # counts per rad
    for _ in range(50):
        theta = rng.uniform(-4, 4, size=3)
        measured = block.output(0.0, [], theta)
        assert np.allclose(measured * counts, np.round(theta * counts),
                           rtol=0, atol=1e-6)
        assert np.all(np.abs(measured - theta) <= 0.5 / counts * (1 + 1e-9))


def test_noise_is_a_seeded_function_of_time():
    block = rate_sensor(std=[1e-3, 2e-3, 0.0], period=1e-4, seed=11)
    zero = np.zeros(3)
    first = block.output(0.01234, [], zero)
    # python-control re-evaluates at the same instant: same value; the
    # value is held over the sample and changes at the next one.
    assert np.array_equal(block.output(0.01234, [], zero), first)
    assert np.array_equal(block.output(0.01235, [], zero), first)
    assert not np.array_equal(block.output(0.01244, [], zero), first)
    assert first[2] == 0.0
    assert np.array_equal(rate_sensor(std=[1e-3, 2e-3, 0.0], seed=11)
                          .output(0.01234, [], zero), first)
    assert not np.array_equal(rate_sensor(std=[1e-3, 2e-3, 0.0], seed=12)
                              .output(0.01234, [], zero), first)


def test_noise_has_the_set_standard_deviation():
    std = np.array([1e-3, 2e-3, 5e-4])
    block = rate_sensor(std=std, period=1e-4, seed=3)
    samples = np.array([block.output((k + 0.5) * 1e-4, [], np.zeros(3))
                        for k in range(4000)]) / std
    for joint in range(3):
        assert stats.kstest(samples[:, joint], "norm").pvalue > 1e-3
    # The joints' streams are independent of each other.
    assert abs(np.corrcoef(samples.T)[0, 1]) < 0.1
    force = force_sensor(std=0.5, seed=3)
    axes = np.array([force.output((k + 0.5) * 1e-4, [], np.zeros(3))[1:]
                     for k in range(4000)]) / 0.5
    assert abs(np.corrcoef(axes[:, 0], samples[:, 0])[0, 1]) < 0.1


def test_force_sensor_reports_the_normal_component(rng):
    normal = np.array([1.0, 2.0, 2.0]) / 3.0
    block = force_sensor(std=0.5, seed=1, normal=normal)
    f_true = 150.0 * normal
    y = block.output(0.3, [], f_true)
    assert np.isclose(y[0], normal @ y[1:], rtol=1e-14)
    assert 0 < np.linalg.norm(y[1:] - f_true) < 5.0


def test_torque_limiter_clips(rng):
    limit = np.array([50.0, 100.0, 80.0])
    block = torque_limiter(torque_limit=limit)
    for _ in range(20):
        command = rng.normal(scale=100.0, size=3)
        assert np.array_equal(block.output(0.0, [], command),
                              np.clip(command, -limit, limit))


def test_realism_blocks_plug_in_by_name():
    scenario = default_scenario().replace(realism=RealismSettings(
        controller_rate=1000.0, encoder_counts=65536, rate_noise=1e-3,
        force_noise=0.5, torque_limit=100.0, seed=5))
    diagram = hybrid_force_position(scenario)
    check_wiring(diagram.syslist)
    blocks = {s.name: s for s in diagram.syslist}
    assert "f_true[0]" in blocks["plant"].input_labels
    assert "f[0]" in blocks["observer"].input_labels
    assert "tau_cmd[0]" in blocks["controller"].output_labels
    assert {name: getattr(system, "sample_period", None)
            for name, system in blocks.items()
            if getattr(system, "sample_period", None)} == {
        "controller": 1e-3, "sign": 1e-3}
    x0 = initial_state(diagram, scenario)
    labels = diagram.output_labels

    def outputs(system, t):
        y = system.output(t, x0, np.zeros(0))
        return {name: y[[labels.index(f"{name}[{i}]") for i in range(3)]]
                for name in ("theta", "theta_true", "dtheta", "dtheta_true",
                             "f", "f_true")}

    y = outputs(diagram, 0.0123)
    resolution = 2 * np.pi / (65536 * GEAR_RATIOS)
    assert np.allclose(y["theta"] / resolution,
                       np.round(y["theta_true"] / resolution), atol=1e-6)
    assert 0 < np.max(np.abs(y["dtheta"] - y["dtheta_true"])) < 1e-2
    assert 0 < np.max(np.abs(y["f"] - y["f_true"])) < 5.0
    # Same seed, same noise in a new diagram; another seed, other noise.
    again = hybrid_force_position(scenario)
    assert np.array_equal(outputs(again, 0.0123)["dtheta"], y["dtheta"])
    other = hybrid_force_position(scenario.replace(realism=dataclasses.replace(
        scenario.realism, seed=6)))
    assert not np.array_equal(outputs(other, 0.0123)["dtheta"], y["dtheta"])


def test_realism_table_in_a_scenario_file(tmp_path):
    path = tmp_path / "real.toml"
    path.write_text("[realism]\ncontroller_rate = 4000\nencoder_counts = "
                    "65536\nforce_noise = 0.5\nseed = 7\n"
                    "torque_limit = [90, 180, 90]\n")
    realism = load_scenario(path).realism
    assert realism.digital and realism.seed == 7
    assert realism.torque_limit.tolist() == [90, 180, 90]
    again = tmp_path / "again.toml"
    again.write_text(load_scenario(path).to_toml())
    assert load_scenario(again).to_toml() == load_scenario(path).to_toml()
    for text, message in (
            ("torque_limit = [0, 100, 100]", "realism.torque_limit: must be "
                                             "all 0"),
            ("seed = 1.5", "realism.seed: must be a whole number"),
            ("rate_noise = -1", "realism.rate_noise: must be >= 0"),
            ("sample = 1", "realism.sample: unknown key")):
        path.write_text(f"[realism]\n{text}\n")
        with pytest.raises(ScenarioError, match=message):
            load_scenario(path)


def test_a_controller_rate_off_the_default_step_is_held(monkeypatch):
    # As in a new process, where the fused loop's machine code is loaded
    # from the cache with a probe run at the engine's default step.
    monkeypatch.setattr(engine.codegen, "_MODULES", {})
    base = default_scenario()
    scenario = apply_condition(base.replace(task=dataclasses.replace(
        base.task, horizon=0.003)), "digital-3khz")
    assert scenario.solver.dt < 1e-4
    result = simulate(hybrid_force_position(scenario), scenario,
                      engine="compiled")
    assert result.time[-1] == pytest.approx(0.003)
    # Sampled at k / 3000 s and held: the 10 kHz log shows sample k from
    # its first row at or after it, row ceil(10 k / 3), and changes nowhere
    # else.
    changed = np.flatnonzero(np.diff(result.signals["tau"][:, 0])) + 1
    assert changed.tolist() == [math.ceil(10 * k / 3) for k in range(1, 10)]
    # The same rate at the default step cannot be held: said when the
    # diagram is built, before anything compiles.
    coarse = scenario.replace(solver=base.solver)
    with pytest.raises(ValueError, match=r"realism.controller_rate: 3000 Hz "
                                         r"holds the controller for "
                                         r"0.000333333 s, which is not a "
                                         r"whole number of steps solver.dt "
                                         r"= 0.0001 s"):
        hybrid_force_position(coarse)


def test_a_slow_digital_controller_differentiates_s_by_backward_difference(
        tmp_path):
    # At 400 Hz the default w_c = 1000 rad/s would make the sampled filter
    # unstable (pole 1 - 2.5); the condition caps it at the rate, where
    # dS_k = (S_k - S_{k-1}) * rate.
    base = default_scenario()
    assert np.all(apply_condition(
        base, "digital-1khz").sign.fuzzy_derivative_bandwidth == 1000.0)
    scenario = apply_condition(base, "digital-0.4khz")
    assert np.all(scenario.sign.fuzzy_derivative_bandwidth == 400.0)
    result = simulate(hybrid_force_position(scenario), scenario,
                      horizon=0.15, engine="compiled")
    rows = np.arange(0, len(result.time), 25)
    S, dS = result.signals["S"][rows], result.signals["dS"][rows]
    np.testing.assert_allclose(dS[1:], 400.0 * np.diff(S, axis=0),
                               rtol=1e-9, atol=1e-9 * np.abs(dS).max())
    with pytest.raises(ValueError, match="'digital-1.001khz'"):
        comparison.compare(base, ["pd"], ["ideal", "digital-1.001khz"],
                           tmp_path / "out")
    with pytest.raises(ValueError, match="horizon: 0.00015 s is not a whole "
                                         "number of steps"):
        comparison.compare(base, ["pd"], ["ideal"], tmp_path / "out",
                           horizon=1.5e-4, engine="compiled")
    assert not (tmp_path / "out" / "runs").exists()


def test_conditions_set_what_they_name():
    base = default_scenario()
    digital = apply_condition(base, "digital-4khz")
    assert digital.realism.controller_rate == 4000.0
    # The engine needs a step that divides the sample and log periods.
    for period in (2.5e-4, 1e-4):
        ratio = period / digital.solver.dt
        assert abs(ratio - round(ratio)) < 1e-9
    assert digital.solver.dt <= base.solver.dt
    assert apply_condition(base, "heavy-20").model.mass_error == 0.2
    assert apply_condition(base, "light-15").model.mass_error == -0.15
    both = apply_condition(base, "digital-1khz+noisy+limited")
    assert both.realism.controller_rate == 1000.0
    assert both.realism.rate_noise.all() and both.realism.force_noise.all()
    assert both.realism.torque_limit.all()
    with pytest.raises(ValueError, match="unknown condition 'windy'"):
        apply_condition(base, "ideal+windy")
    # A hold of 0.999 ms needs dt / 500: refused, not run 500 times slower.
    assert apply_condition(base, "digital-2.4khz").solver.dt == 1e-4 / 6
    with pytest.raises(ValueError, match=r"'digital-1.001khz': no engine "
                                         r"step dt/n with n <= 10"):
        apply_condition(base, "digital-1.001khz")
    with pytest.raises(ValueError, match="'light-100': the model error n "
                                         "of heavy-<n> and light-<n> must "
                                         "be below 100"):
        apply_condition(base, "light-100")
    with pytest.raises(ValueError, match="'digital-0khz': the rate"):
        apply_condition(base, "digital-0khz")


def test_damped_condition_gives_five_percent_of_critical():
    scenario = apply_condition(default_scenario(), "damped")
    plant = scenario.block_params()["plant"]
    from flexforce.blocks.robot import inverse_kinematics, mass_matrix
    q0 = inverse_kinematics(np.array([0.5, -0.05, 0.65]), plant.robot,
                            True, True)
    link = np.diag(mass_matrix(q0, plant.robot))
    for joint in range(3):
        b, m = plant.motor_inertia[joint], link[joint]
        k, d = plant.joint_stiffness[joint], plant.joint_damping[joint]
        # Motor and link on a spring and damper, the rest held still.
        stiffness = np.array([[k, -k], [-k, k]])
        damping = np.array([[d, -d], [-d, d]])
        inverse = np.diag([1 / b, 1 / m])
        A = np.block([[np.zeros((2, 2)), np.eye(2)],
                      [-inverse @ stiffness, -inverse @ damping]])
        mode = max(np.linalg.eigvals(A), key=lambda z: z.imag)
        assert np.isclose(-mode.real / abs(mode), 0.05, rtol=1e-3)


def test_physical_signals_put_the_true_values_back():
    time = np.arange(4) * 1e-4
    result = SimulationResult(time, {"F": np.ones(4), "F_true": 2 * np.ones(4),
                                     "q": np.zeros((4, 3))})
    physical = physical_signals(result)
    assert np.array_equal(physical.signals["F"], 2 * np.ones(4))
    assert np.array_equal(physical.signals["F_measured"], np.ones(4))
    assert "F_true" not in physical.signals


def run(controller, condition, status, **metrics):
    """A PairRun with the given metrics (others None)."""
    full = {key: None for key in ("chattering_index", "tau_hf_rms_Nm",
                                  "sliding_max_steady", "convergence_s")}
    full.update(metrics)
    return PairRun(controller, condition, status,
                   metrics=full if status == "ok" else None)


def test_claims_are_computed_from_the_table():
    runs = [
        run("fstsmc", "ideal", "ok", chattering_index=[1, 1, 1],
            tau_hf_rms_Nm=[0.1, 0.1, 0.1], sliding_max_steady=[1e-6] * 3,
            convergence_s=0.2),
        run("stsmc", "ideal", "ok", chattering_index=[2, 2, 2],
            tau_hf_rms_Nm=[0.3, 0.3, 0.3], sliding_max_steady=[2e-6] * 3,
            convergence_s=0.3),
        run("smc", "ideal", "ok", chattering_index=[0.5, 0.5, 0.5],
            tau_hf_rms_Nm=[0.2, 0.2, 0.2], sliding_max_steady=[1e-7] * 3,
            convergence_s=None),
        run("pd", "ideal", "ok", convergence_s=0.1),
        run("stsmc-bl", "ideal", "ok", convergence_s=0.2),
        run("fstsmc", "noisy", "ok", chattering_index=[1, 1, 1]),
        run("stsmc", "noisy", "diverged"),
    ]
    verdicts = {(c["claim"], c["against"], c["condition"]): c["verdict"]
                for c in claims(runs)}
    assert verdicts[("chattering", "stsmc", "ideal")] == "holds"
    assert verdicts[("chattering", "smc", "ideal")] == "partly"
    assert verdicts[("convergence", "stsmc", "ideal")] == "holds"
    assert verdicts[("convergence", "smc", "ideal")] == "holds"
    assert verdicts[("convergence", "pd", "ideal")] == "does not hold"
    assert verdicts[("convergence", "stsmc-bl", "ideal")] == "no difference"
    assert verdicts[("chattering", "stsmc", "noisy")] == "not tested"
    text = summary_markdown(claims(runs))
    assert "ideal: **holds** (smaller on 3 of 3 measures)" in text
    assert "stsmc diverged" in text


def test_claims_name_disagreeing_joints_and_the_boundary_layer():
    runs = [
        run("fstsmc", "ideal", "ok", chattering_index=[1, 1, 1],
            tau_hf_rms_Nm=[0.1, 0.1, 0.1],
            sliding_max_steady=[5e-6, 9e-6, 1e-5], convergence_s=0.0),
        # Smaller on joints 1 and 2, larger on average: the reviewer's case.
        run("stsmc", "ideal", "ok", chattering_index=[2, 2, 2],
            tau_hf_rms_Nm=[0.3, 0.3, 0.3],
            sliding_max_steady=[4e-6, 2e-6, 7e-5], convergence_s=0.0),
        run("stsmc-bl", "ideal", "ok", chattering_index=[0.9, 0.9, 0.9],
            tau_hf_rms_Nm=[0.07, 0.07, 0.07], sliding_max_steady=[2e-5] * 3,
            convergence_s=0.0),
        run("pd", "ideal", "ok", convergence_s=0.151),
    ]
    found = {(c["claim"], c["against"]): c for c in claims(runs)}
    plain = found["chattering", "stsmc"]
    assert plain["verdict"] == "holds"
    assert plain["reason"] == ("smaller on 3 of 3 measures; the joints' own "
                               "values go the other way for "
                               "sliding_max_steady on joints 1, 2")
    layer = found["chattering", "stsmc-bl"]
    assert layer["verdict"] == "partly"
    assert layer["reason"] == "smaller on 1 of 3 measures"
    both_in_band = found["convergence", "stsmc"]
    assert both_in_band["verdict"] == "no difference"
    assert both_in_band["reason"] == ("neither error ever leaves the 1e-3 "
                                      "rad band")
    assert found["convergence", "pd"]["reason"] == (
        "its error never leaves the 1e-3 rad band")
    text = summary_markdown(claims(runs))
    assert "### Less chattering than a boundary-layer sign" in text


def test_robustness_is_claimed_only_under_model_error():
    runs = [
        run("fstsmc", "ideal", "ok", convergence_s=0.0),
        run("stsmc", "ideal", "ok", convergence_s=0.0),
        run("fstsmc", "heavy-10", "lost contact", convergence_s=None),
        run("stsmc", "heavy-10", "ok", convergence_s=0.0),
        run("pd", "heavy-10", "diverged"),
        run("fstsmc", "light-20+noisy", "ok", convergence_s=0.0),
        run("fstsmc", "digital-1khz", "ok", convergence_s=0.0),
    ]
    runs[2].reason = "F = 0 N at t = 2.21 s, after the settling time"
    robust = {c["condition"]: c for c in claims(runs)
              if c["claim"] == "robustness"}
    assert set(robust) == {"heavy-10", "light-20+noisy"}
    assert robust["heavy-10"]["verdict"] == "does not hold"
    assert robust["heavy-10"]["reason"] == (
        "lost contact: F = 0 N at t = 2.21 s, after the settling time; "
        "completed by stsmc")
    assert robust["light-20+noisy"]["verdict"] == "holds"
    # A run that lost contact is no chattering or convergence evidence.
    tested = [c for c in claims(runs) if c["condition"] == "heavy-10"
              and c["claim"] != "robustness"]
    assert tested and all(c["verdict"] == "not tested" for c in tested)
    assert "fstsmc lost contact" in tested[0]["reason"]
    text = summary_markdown(claims(runs))
    assert "### Robust to errors in the controller's model" in text


def test_contact_is_lost_where_the_force_first_reaches_zero_after_settling():
    scenario = default_scenario()
    time = np.arange(0.0, 3.0, 0.01)
    force = np.full_like(time, 200.0)
    force[:20] = 0.0             # the approach, before the settling time
    assert contact_lost_at(SimulationResult(time, {"F": force}),
                           scenario.task.settling_time) is None
    force[221:230] = 0.0
    force[250] = -1e-9
    assert contact_lost_at(SimulationResult(time, {"F": force}),
                           scenario.task.settling_time) == pytest.approx(2.21)


def test_a_missing_chattering_metric_is_not_measured_not_never():
    runs = [run("fstsmc", "ideal", "ok", chattering_index=[1, 1, 1],
                convergence_s=None),
            run("smc", "ideal", "ok", chattering_index=[2, 2, 2],
                convergence_s=0.2)]
    text = summary_markdown(claims(runs))
    assert "tau_hf_rms_Nm not measured vs not measured" in text
    assert ": never s vs 0.2 s" in text


def test_failed_runs_are_rows_not_crashes(tmp_path, monkeypatch):
    def failing(diagram, scenario, **options):
        controller = {s.name: s for s in diagram.syslist}["controller"]
        if controller.params.get("pd_bandwidth") is not None:
            time = np.arange(11) * 1e-4
            partial = SimulationResult(
                time, {"tau": np.outer(np.exp(time * 1e4), np.ones(3))},
                meta={"status": "diverged",
                      "reason": "state beyond 1e+06 at t = 0.0010 s"})
            raise SimulationDiverged("simulation diverged", partial)
        raise FloatingPointError("the solver gave up")

    monkeypatch.setattr(comparison, "simulate", failing)
    result = comparison.compare(default_scenario(), ["pd", "smc"], ["ideal"],
                                tmp_path, horizon=0.001,
                                engine="python-control", log=lambda _: None)
    status = {r.controller: (r.status, r.reason) for r in result.runs}
    assert status["pd"] == ("diverged", "state beyond 1e+06 at t = 0.0010 s")
    assert status["smc"] == ("failed",
                             "FloatingPointError: the solver gave up")
    rows = list(csv.DictReader(open(tmp_path / "comparison.csv")))
    assert [row["status"] for row in rows] == ["diverged", "failed"]
    text = (tmp_path / "comparison.md").read_text()
    assert "smc @ ideal: failed: FloatingPointError" in text
    assert (tmp_path / "torque_ideal.png").exists()


def test_cli_rejects_unknown_names():
    parser = argparse.ArgumentParser()
    cli_compare.register(parser.add_subparsers())
    args = parser.parse_args(["compare", "--controllers", "pd,lqr"])
    with pytest.raises(ValueError, match="unknown controller 'lqr'"):
        args.handler(args)
    args = parser.parse_args(["compare", "--conditions", "ideal,foggy"])
    with pytest.raises(ValueError, match="unknown condition 'foggy'"):
        args.handler(args)


def test_list_names_every_controller_condition_and_pattern(capsys):
    from flexforce.analysis.compare_names import CONDITIONS, CONTROLLERS
    parser = argparse.ArgumentParser()
    cli_compare.register(parser.add_subparsers())
    args = parser.parse_args(["compare", "--list"])
    assert args.handler(args) == 0
    listed = capsys.readouterr().out
    for name in [*CONTROLLERS, *CONDITIONS, "digital-<f>khz", "heavy-<n>",
                 "light-<n>"]:
        assert name in listed
    # What the patterns promise is accepted.
    comparison.check_names(["pd"], ["digital-2.5khz", "heavy-15",
                                    "light-33"])


def test_compare_table_comes_from_the_runs(tmp_path):
    # A short task whose steady window starts early, so that every metric
    # is defined; no payload within the run.
    path = tmp_path / "short.toml"
    path.write_text("[task]\nsettling_time = 0.005\n[plant]\n"
                    "payload_mass = 0.0\n")
    parser = argparse.ArgumentParser()
    cli_compare.register(parser.add_subparsers())
    out = tmp_path / "out"
    args = parser.parse_args([
        "compare", str(path), "--controllers", "fstsmc,pd", "--conditions",
        "ideal,limited,digital-1khz", "--horizon", "0.02", "--engine",
        "python-control", "--out", str(out), "--quiet"])
    assert args.handler(args) == 0
    rows = list(csv.DictReader(open(out / "comparison.csv")))
    assert [(r["controller"], r["condition"]) for r in rows] == [
        ("fstsmc", "ideal"), ("pd", "ideal"), ("fstsmc", "limited"),
        ("pd", "limited"), ("fstsmc", "digital-1khz"), ("pd", "digital-1khz")]
    for row in rows:
        folder = out / "runs" / f"{row['controller']}@{row['condition']}"
        if row["condition"] == "digital-1khz":
            # python-control cannot hold a sampled controller: recorded.
            assert row["status"] == "unsupported"
            assert "compiled engine" in row["reason"]
            continue
        assert row["status"] == "ok"
        saved = np.load(folder / "signals.npz")
        meta = json.loads((folder / "run.json").read_text())["meta"]
        result = SimulationResult(
            saved["t"], {k: saved[k] for k in saved.files if k != "t"},
            meta=meta)
        metrics = scenario_metrics(result,
                                   load_scenario(folder / "scenario.toml"))
        assert meta["rhs_evaluations"] > 0
        for column, text in row.items():
            key, _, index = column.partition("[")
            if key not in metrics:
                continue
            value = metrics[key]
            if index and value is not None:
                value = value[int(index[:-1])]
            assert text == ("" if value is None else
                            repr(value) if isinstance(value, float)
                            else str(value)), column
        assert row["chattering_index[0]"] and row["tau_hf_rms_Nm[1]"]
    # The torque limit binds at the start (the ideal run's peak is above
    # it) and the limited run's torque stays inside.
    peak = {(r["controller"], r["condition"]): max(
        float(r[f"tau_peak_Nm[{i}]"]) for i in range(3)) for r in rows
        if r["status"] == "ok"}
    assert peak[("fstsmc", "limited")] <= 100.0 + 1e-9
    tau = np.load(out / "runs" / "fstsmc@ideal" / "signals.npz")["tau"]
    assert np.abs(tau).max() > 100.0
    text = (out / "comparison.md").read_text()
    assert "| fstsmc | ideal | ok |" in text
    assert "## The paper's claims, checked against the table" in text
    assert (out / "torque_ideal.png").exists()


@pytest.mark.skipif(
    not hasattr(engine, "simulate_compiled"),
    reason="needs the compiled engine behind analysis.simulate.simulate "
           "(analysis.engine.simulate_compiled is not there yet)")
def test_digital_controller_at_the_integration_step_changes_nothing():
    base = default_scenario()
    base = base.replace(plant=dataclasses.replace(base.plant,
                                                  payload_mass=0.0))

    def torque(dt, rate):
        scenario = base.replace(
            solver=dataclasses.replace(base.solver, dt=dt),
            realism=RealismSettings(controller_rate=rate))
        diagram = hybrid_force_position(scenario)
        result = simulate(diagram, scenario, horizon=0.05, engine="compiled")
        return result.signals["tau"]

    # Sampling at the step holds the controller over one step instead of
    # evaluating it at RK4's stages: a first-order difference in dt that
    # vanishes with dt, far below what a real 1 kHz sampling changes.
    gap = [np.max(np.abs(torque(dt, 1.0 / dt) - torque(dt, 0.0)))
           for dt in (1e-4, 5e-5)]
    coarse = np.max(np.abs(torque(1e-4, 1000.0) - torque(1e-4, 0.0)))
    assert gap[1] < 0.7 * gap[0]
    assert gap[0] < 0.1 * coarse
