"""The hybrid force/position diagram: wiring, swapping, a short run."""

import dataclasses

import control as ct
import numpy as np
import pytest

from flexforce.analysis.metrics import METRIC_KEYS
from flexforce.analysis.engine import compile_diagram
from flexforce.analysis.errors import SimulationDiverged
from flexforce.analysis.run import run_scenario, scenario_metrics
from flexforce.analysis.simulate import (engine_outputs, initial_state, simulate,
                                         time_grid)
from flexforce.blocks.params import signals
from flexforce.blocks.plant import flexible_joint_plant, static_motor_angles
from flexforce.blocks.robot import gravity, wrist_jacobian
from flexforce.blocks.super_twisting import super_twisting
from flexforce.diagrams.hybrid import (WiringError, check_wiring,
                                       hybrid_force_position, paper_blocks)
from flexforce.diagrams.scenario import SolverSettings, default_scenario

ZERO3 = np.zeros(3)

SCENARIO = default_scenario().replace(
    solver=SolverSettings(engine="python-control", method="RK45"))


@pytest.fixture(scope="module")
def diagram():
    return hybrid_force_position(SCENARIO)


def test_outputs_expose_the_signals_users_plot(diagram):
    for name in ("q", "theta", "q_d", "theta_d", "q_hat", "p", "p_d", "f",
                 "tau", "S", "dq", "dtheta", "dq_hat", "sgn", "dS"):
        for label in signals(name):
            assert label in diagram.output_labels
    for label in ("F", "F_d", "dx", "dx_d4"):
        assert label in diagram.output_labels
    assert diagram.ninputs == 0
    # Plant 12, observer 9, force PI 5, controller 3, derivative filter 3.
    assert diagram.nstates == 32


def test_connection_table_and_print_show_the_wiring(diagram, capsys):
    diagram.connection_table(show_names=True)
    table = capsys.readouterr().out
    assert "tau[0]" in table and "controller" in table
    text = str(diagram)
    assert "plant.tau[0] <- controller.tau[0]" in text
    assert "observer.f[2] <- wall.f[2]" in text
    assert "idm.F_d <- reference.F_d" in text


def test_measured_force_feedforward_is_wired_to_the_wall():
    scenario = SCENARIO.replace(task=SCENARIO.task.__class__(
        feedforward="measured"))
    text = str(hybrid_force_position(scenario))
    assert "idm.F <- wall.F" in text


def test_an_input_that_matches_nothing_is_an_error():
    blocks = paper_blocks(SCENARIO)
    lonely = ct.nlsys(None, lambda t, x, u, p: u, inputs=["nothing"],
                      outputs=["tau_probe"], name="probe")
    with pytest.raises(WiringError, match="probe.nothing' matches no output"):
        check_wiring(list(blocks.values()) + [lonely])
    with pytest.raises(WiringError, match="no block named 'controler'"):
        hybrid_force_position(SCENARIO, replace={"controler": lonely})


def test_two_sources_for_one_input_are_an_error():
    blocks = paper_blocks(SCENARIO)
    echo = ct.nlsys(None, lambda t, x, u, p: u, inputs=signals("tau"),
                    outputs=signals("theta"), name="echo")
    with pytest.raises(WiringError, match="several sources: plant, echo"):
        check_wiring(list(blocks.values()) + [echo])


def test_a_params_key_of_two_blocks_is_an_error():
    # An added block whose prefix is the force PI's: one flat params dict
    # would run both with the one value.
    key = next(iter(paper_blocks(SCENARIO)["force"].params))
    clash = ct.nlsys(None, lambda t, x, u, p: u, inputs=["F"],
                     outputs=["F_probe"], name="probe", params={key: 1.0})
    with pytest.raises(WiringError, match=rf"params key '{key}' is taken by "
                                          rf"several blocks: force, probe"):
        hybrid_force_position(SCENARIO, add=[clash])


def test_initial_state_from_engine_outputs_matches_python_control(diagram):
    params = {"stc_beta": 55.0}
    compiled = compile_diagram(diagram, announce=False)
    by_engine = initial_state(diagram, SCENARIO, params,
                              engine_outputs(compiled))
    by_python_control = initial_state(diagram, SCENARIO, params)
    sign = [diagram.state_labels.index(f"sign_S_lowpass[{i}]")
            for i in range(3)]
    assert np.all(by_python_control[sign] != 0.0)
    np.testing.assert_allclose(by_engine, by_python_control, rtol=1e-12,
                               atol=1e-15)


def test_initial_state_is_the_task_start(diagram):
    x0 = initial_state(diagram, SCENARIO)
    labels = diagram.state_labels
    q0 = x0[[labels.index(f"plant_q[{i}]") for i in range(3)]]
    theta0 = x0[[labels.index(f"plant_theta[{i}]") for i in range(3)]]
    assert np.allclose(theta0, q0 + gravity(q0) / np.array(
        SCENARIO.plant.joint_stiffness))
    y = diagram.output(0.0, x0, [])
    out = dict(zip(diagram.output_labels, y))
    # On the wall's surface, at the circle's first point, with no force.
    assert out["F"] == 0.0
    p = np.array([out[f"p[{i}]"] for i in range(3)])
    p_d = np.array([out[f"p_d[{i}]"] for i in range(3)])
    assert np.allclose(p, p_d, atol=1e-12)
    # The derivative filter starts on S, so the S' estimate starts at 0.
    assert [out[f"dS[{i}]"] for i in range(3)] == [0.0, 0.0, 0.0]
    # At rest the IDM asks for the spring deflection that carries gravity
    # and the desired force: theta_d = q + K^-1 (G + J^T n F_d).
    theta_d = np.array([out[f"theta_d[{i}]"] for i in range(3)])
    expected = static_motor_angles(
        q0, 200.0 * np.array([1.0, 0.0, 0.0]), SCENARIO.plant)
    assert np.allclose(theta_d, expected, atol=1e-9)
    assert np.allclose(wrist_jacobian(q0).T @ [200.0, 0, 0],
                       np.array(SCENARIO.plant.joint_stiffness)
                       * (expected - static_motor_angles(q0)))


def test_a_payload_there_from_the_start_is_carried_at_the_start(diagram):
    x0 = initial_state(diagram, SCENARIO, params={"plant_payload_time": 0.0})
    labels = diagram.state_labels
    q0 = x0[[labels.index(f"plant_q[{i}]") for i in range(3)]]
    theta0 = x0[[labels.index(f"plant_theta[{i}]") for i in range(3)]]
    payload = SCENARIO.plant.payload_mass
    assert payload > 0
    np.testing.assert_allclose(
        theta0 - q0, gravity(q0, payload=payload)
        / np.array(SCENARIO.plant.joint_stiffness), rtol=1e-9, atol=1e-15)


def test_short_run_pushes_towards_the_desired_force(diagram):
    result = simulate(diagram, SCENARIO, horizon=0.03)
    force = result.signals["F"]
    assert np.all(np.isfinite(force))
    # The force PI pushes deeper while F < F_d: the force rises, and stays
    # below the target this early.
    assert force[-1] > 10.0 and force.max() < 200.0
    assert np.all(np.abs(result.signals["theta"] - result.signals["theta_d"])
                  [-50:] < 1e-4)
    assert result.meta["rhs_evaluations"] > 0


def test_params_change_a_gain_without_rebuilding(diagram):
    base = simulate(diagram, SCENARIO, horizon=0.01)
    stiff = simulate(diagram, SCENARIO, horizon=0.01,
                     params={"force_kp": 2.0})
    assert stiff.signals["dx"][-1] > 1.5 * base.signals["dx"][-1]


def test_a_batch_member_is_the_scenario_with_its_gains_in_its_tables():
    """simulate_batch (the sweeps' runner): each member starts from, and
    runs with, its own params, as a scenario whose tables hold them."""
    from flexforce.analysis.simulate import simulate_batch
    scenario = default_scenario()
    members = [{"stc_beta": 40.0, "stc_alpha": 300.0, "force_ki": 30.0},
               {"stc_beta": 80.0, "stc_alpha": 900.0, "force_ki": 8.0}, {}]
    results = simulate_batch(hybrid_force_position(scenario), scenario,
                             members, horizon=0.005)
    tables = [
        scenario.replace(
            stc=dataclasses.replace(scenario.stc, beta=(40.0,) * 3,
                                    alpha=(300.0,) * 3),
            force=dataclasses.replace(scenario.force, ki=30.0)),
        scenario.replace(
            stc=dataclasses.replace(scenario.stc, beta=(80.0,) * 3,
                                    alpha=(900.0,) * 3),
            force=dataclasses.replace(scenario.force, ki=8.0)),
        scenario]
    for result, tabled in zip(results, tables):
        alone = simulate(hybrid_force_position(tabled), tabled,
                         horizon=0.005, engine="compiled")
        assert result.meta["status"] == "ok"
        np.testing.assert_allclose(result.states, alone.states, rtol=0,
                                   atol=1e-12)
    # The members start apart too: force_ki sets the force integral.
    assert not np.allclose(results[0].states[0], results[1].states[0])


def test_a_swapped_controller_runs():
    # A motor PD with the equivalent control's feed-forward, as a plain
    # python-control system with the controller's signal names.
    stiffness = np.array(SCENARIO.plant.joint_stiffness)
    inertia = np.array(SCENARIO.plant.motor_inertia)

    def output(t, x, u, params):
        theta, dtheta, theta_d, dtheta_d, ddtheta_d, q_hat, _ = u.reshape(7, 3)
        error, rate = theta - theta_d, dtheta - dtheta_d
        tau = (inertia * (ddtheta_d - 400 * rate - 4e4 * error)
               + stiffness * (theta - q_hat))
        return np.concatenate([tau, 60 * error + rate])

    pd = ct.nlsys(None, output, name="anything",
                  inputs=(signals("theta") + signals("dtheta")
                          + signals("theta_d") + signals("dtheta_d")
                          + signals("ddtheta_d") + signals("q_hat")
                          + signals("sgn")),
                  outputs=signals("tau") + signals("S"))
    swapped = hybrid_force_position(SCENARIO, replace={"controller": pd})
    assert "controller" in [s.name for s in swapped.syslist]
    result = simulate(swapped, SCENARIO, horizon=0.02)
    assert np.all(np.isfinite(result.signals["tau"]))
    assert result.signals["F"][-1] > 5.0


def test_a_replacement_block_keeps_its_own_gains():
    # The diagram built from a scenario with alpha = 300 is the reference;
    # the default scenario with a replacement built for alpha = 300 must
    # match it in both engines, and differ from the default diagram.
    model = SCENARIO.block_params()["controller"]
    swapped = hybrid_force_position(SCENARIO, replace={
        "controller": super_twisting(model, alpha=300.0)})
    reference = hybrid_force_position(SCENARIO.replace(
        stc=dataclasses.replace(SCENARIO.stc, alpha=300.0)))
    default = hybrid_force_position(SCENARIO)
    x0 = initial_state(reference, SCENARIO)
    # Off the sliding surface, where the integrator runs at alpha sgn(S).
    x0[reference.state_labels.index("plant_theta[0]")] += 1e-3
    rates = {}
    for name, diagram in (("swapped", swapped), ("reference", reference),
                          ("default", default)):
        python_control = diagram.dynamics(0.0, x0, [])
        compiled, _ = compile_diagram(diagram).evaluate(0.0, x0)
        np.testing.assert_allclose(compiled, python_control, rtol=1e-12,
                                   atol=1e-9)
        rates[name] = python_control
    np.testing.assert_array_equal(rates["swapped"], rates["reference"])
    w = [reference.state_labels.index(f"controller_w[{i}]") for i in range(3)]
    assert np.abs(rates["default"][w] - rates["reference"][w]).max() > 100.0


def test_a_replacement_block_is_copied_not_changed():
    # Realism renames signals and sets a sample period on the controller:
    # on the block passed in, both would leak into the next diagram.
    digital = SCENARIO.replace(realism=dataclasses.replace(
        SCENARIO.realism, controller_rate=1000.0, torque_limit=100.0))
    block = super_twisting(SCENARIO.block_params()["controller"])
    labels = list(block.output_labels)
    sampled = hybrid_force_position(digital, replace={"controller": block})
    controller = next(s for s in sampled.syslist if s.name == "controller")
    assert controller.sample_period == 1e-3
    assert "tau_cmd[0]" in controller.output_labels
    assert block.output_labels == labels
    assert getattr(block, "sample_period", 0) == 0
    continuous = hybrid_force_position(SCENARIO, replace={"controller": block})
    controller = next(s for s in continuous.syslist
                      if s.name == "controller")
    assert not getattr(controller, "sample_period", 0)
    assert controller.output_labels == labels


def test_a_sampled_filter_that_would_be_unstable_is_refused():
    # Forward Euler of xi' = w_c (S - xi) at the rate f has its pole at
    # 1 - w_c / f: inside the unit circle for w_c / f < 2 only.
    def digital(rate, bandwidth):
        return SCENARIO.replace(
            realism=dataclasses.replace(SCENARIO.realism,
                                        controller_rate=rate),
            sign=dataclasses.replace(SCENARIO.sign,
                                     fuzzy_derivative_bandwidth=bandwidth))
    with pytest.raises(ValueError, match=r"^controller.sign.fuzzy_derivative"
                                         r"_bandwidth: 1000 rad/s is too "
                                         r"wide for a sample period of "
                                         r"0.002 s \(500 Hz\).*\(got 2\).*"
                                         r"\(realism.controller_rate = 500 "
                                         r"Hz\)$"):
        hybrid_force_position(digital(500.0, 1000.0))
    hybrid_force_position(digital(500.0, [999.0, 500.0, 100.0]))
    diagram = hybrid_force_position(digital(1000.0, 1000.0))
    # A run's params pass the same check, member by member.
    engine = compile_diagram(diagram, announce=False)
    wide = {"fuzzy_derivative_bandwidth": 2500.0}
    with pytest.raises(ValueError, match=r"^fuzzy_derivative_bandwidth: "
                                         r"2500 rad/s is too wide for a "
                                         r"sample period of 0.001 s"):
        engine.simulate(1e-3, dt=1e-4, x0=np.zeros(diagram.nstates),
                        params=wide)
    with pytest.raises(ValueError, match=r"^params\[1\]: fuzzy_derivative_"
                                         r"bandwidth: 2500 rad/s"):
        engine.simulate(1e-3, dt=1e-4, x0=np.zeros(diagram.nstates),
                        params=[{}, wide])


def test_the_start_follows_replacement_plant_and_reference():
    # The same changes through params= start exactly; through replacement
    # blocks the start used to be built from the scenario's values.
    from flexforce.blocks.plant import flexible_joint_plant
    from flexforce.blocks.reference import circle
    params = SCENARIO.block_params()
    small = hybrid_force_position(SCENARIO, replace={
        "reference": circle(params["reference"], radius=0.08)})
    x0 = initial_state(small, SCENARIO)
    outputs = dict(zip(small.output_labels, small.output(0.0, x0, [])))
    contact = [outputs[f"p[{i}]"] - outputs[f"p_d[{i}]"] for i in range(3)]
    np.testing.assert_allclose(contact, 0.0, atol=1e-12)
    soft = hybrid_force_position(SCENARIO, replace={
        "plant": flexible_joint_plant(params["plant"],
                                      joint_stiffness=1e5)})
    rates = soft.dynamics(0.0, initial_state(soft, SCENARIO), [])
    links = [soft.state_labels.index(f"plant_dq[{i}]") for i in range(3)]
    assert np.abs(rates[links]).max() < 1e-8


def test_the_diagram_lists_every_key_its_blocks_take():
    # python-control users read diagram.params for the tunable keys.
    from flexforce.blocks.sensors import encoder
    swapped = hybrid_force_position(SCENARIO, replace={
        "controller": super_twisting(alpha=300.0)}, add=[])
    assert swapped.params["stc_alpha"].tolist() == [300.0] * 3
    assert {"stc_beta", "stc_lambda", "obs_gain"} <= set(swapped.params)
    quantiser = encoder(resolution=1e-6, name="my_encoder")
    plant = flexible_joint_plant(SCENARIO.block_params()["plant"])
    plant.update_names(outputs=["theta_true" + label[5:]
                                if label.startswith("theta[") else label
                                for label in plant.output_labels])
    added = hybrid_force_position(SCENARIO, replace={"plant": plant},
                                  add=[quantiser])
    assert set(quantiser.params) <= set(added.params)
    with pytest.raises(WiringError, match=r"replace\['controller'\]: must "
                                          r"be a NonlinearIOSystem, got 3"):
        hybrid_force_position(SCENARIO, replace={"controller": 3})


def test_python_control_runs_refuse_what_the_compiled_engine_refuses(
        diagram):
    for options, message in (
            (dict(params={"stc_alpah": 1e6}),
             r"params: unknown key 'stc_alpah'; did you mean \['stc_alpha'"),
            (dict(initial=np.zeros(5)),
             r"initial: must have shape \(32,\), the diagram's states, got "
             r"\(5,\)"),
            (dict(horizon=-1.0), r"horizon: must be > 0, got -1.0 s"),
            (dict(horizon=1.5e-4), r"horizon: 0.00015 s is not a whole "
                                   r"number of steps solver.dt = 0.0001 s")):
        with pytest.raises(ValueError, match=message):
            simulate(diagram, SCENARIO, engine="python-control",
                     **{"horizon": 0.002, **options})


def test_a_batch_takes_a_list_of_dicts_and_says_so():
    from flexforce.analysis.simulate import simulate_batch
    with pytest.raises(ValueError, match="params: must be a sequence of "
                                         "dicts, one per member, got dict"):
        simulate_batch(hybrid_force_position(SCENARIO), SCENARIO,
                       {"stc_alpha": 300.0})
    for horizon, message in ((0.0, r"horizon: must be > 0, got 0.0 s"),
                             (1.5e-4, r"horizon: 0.00015 s is not a whole "
                                      r"number of steps")):
        with pytest.raises(ValueError, match=message):
            simulate_batch(hybrid_force_position(SCENARIO), SCENARIO,
                           [{"stc_alpha": 300.0}], horizon=horizon)
    with pytest.raises(ValueError, match=r"^params\[0\]: unknown key "
                                         r"'stc_alpah'"):
        simulate_batch(hybrid_force_position(SCENARIO), SCENARIO,
                       [{"stc_alpah": 300.0}], horizon=0.002)
    with pytest.raises(ValueError, match=r"params\[1\]: stc_alpha: must be "
                                         r"> 0, got -1.0"):
        simulate_batch(hybrid_force_position(SCENARIO), SCENARIO,
                       [{"stc_alpha": 300.0}, {"stc_alpha": -1.0}],
                       horizon=0.002)
    for engine in ("compiled", "python-control"):
        with pytest.raises(ValueError, match="params: must be one flat "
                                             "params dict, got list; "
                                             "simulate_batch runs"):
            simulate(hybrid_force_position(SCENARIO), SCENARIO,
                     horizon=0.002, engine=engine,
                     params=[{"stc_alpha": 300.0}])


def test_run_writes_signals_metrics_figures_and_report(tmp_path):
    result, metrics = run_scenario(SCENARIO, tmp_path, horizon=0.02,
                                   progress=False, log=lambda *a: None)
    for name in ("signals.csv", "signals.npz", "metrics.json", "report.md",
                 "scenario.toml", "fig06_joint_angles.png", "overview.png",
                 "fig14_flexibility.png"):
        assert (tmp_path / name).exists(), name
    assert tuple(metrics) == METRIC_KEYS
    header = (tmp_path / "signals.csv").read_text().splitlines()[0]
    assert header.startswith("t,") and "theta_d[2]" in header
    saved = np.load(tmp_path / "signals.npz")
    assert np.array_equal(saved["F"], result.signals["F"])
    # Read back by numpy's own parser: every sample, ten digits.
    labels, matrix = result.columns()
    table = np.loadtxt(tmp_path / "signals.csv", delimiter=",", skiprows=1)
    assert header.split(",") == labels
    np.testing.assert_allclose(table, matrix, rtol=1e-9, atol=0)
    result.save(tmp_path / "thin", stride=7)
    thin = np.loadtxt(tmp_path / "thin" / "signals.csv", delimiter=",",
                      skiprows=1)
    np.testing.assert_allclose(thin, matrix[::7], rtol=1e-9, atol=0)
    assert np.array_equal(np.load(tmp_path / "thin" / "signals.npz")["t"],
                          result.time)
    assert scenario_metrics(result, SCENARIO)["flex_max_rad"] == \
        metrics["flex_max_rad"]


def test_a_diverged_run_writes_what_it_computed_and_says_so(tmp_path,
                                                           capsys):
    base = default_scenario()
    # An observer this fast is beyond RK4's reach at dt = 1e-4 s.
    scenario = base.replace(observer=dataclasses.replace(base.observer,
                                                         gain=1e6))
    with pytest.raises(SimulationDiverged) as stop:
        run_scenario(scenario, tmp_path, horizon=0.01, progress=True,
                     log=lambda *a: None)
    simulated = stop.value.result.time[-1]
    assert simulated < 0.01
    assert (f"simulated {simulated:g} of 0.01 s before it stopped"
            in capsys.readouterr().err)
    report = (tmp_path / "report.md").read_text()
    assert "**The simulation diverged**" in report
    assert stop.value.result.meta["reason"] in report
    saved = np.load(tmp_path / "signals.npz")
    assert saved["F"].shape[0] == stop.value.result.time.size


def test_python_control_names_the_state_that_left_its_bound(diagram,
                                                           monkeypatch):
    from flexforce.analysis import simulate as simulate_module
    # A bound of 1 that the start itself breaks: the first state beyond it
    # is the one to name, at t = 0.
    monkeypatch.setattr(simulate_module, "DIVERGENCE_BOUND", 1.0)
    x0 = initial_state(diagram, SCENARIO)
    first = int(np.argmax(np.abs(x0) > 1.0))
    assert abs(x0[first]) > 1.0
    with pytest.raises(SimulationDiverged) as stop:
        simulate(diagram, SCENARIO, horizon=0.001)
    assert stop.value.result.meta["reason"] == (
        f"t = 0 s: state {diagram.state_labels[first]} = {x0[first]:.6g} "
        f"exceeds the bound 1")
    # Nothing was simulated, so no metric has a value.
    metrics = scenario_metrics(stop.value.result, SCENARIO)
    assert metrics and all(value is None for value in metrics.values())


@pytest.mark.slow
def test_the_paper_task_meets_its_acceptance_thresholds():
    # The full 6-s task of issue 4 with the compiled engine.
    scenario = default_scenario()
    result = simulate(hybrid_force_position(scenario), scenario)
    metrics = scenario_metrics(result, scenario)
    assert metrics["force_error_rms_N_pre"] < 1.0
    assert metrics["force_error_rms_N_post"] < 1.0
    assert metrics["force_recovery_s"] < 0.5
    assert metrics["position_error_rms_m"] < 1e-4
    assert metrics["convergence_s"] < 1.0
    assert 1e-4 < metrics["flex_max_rad"][2] < 1e-3
    for name, values in result.signals.items():
        assert np.all(np.isfinite(values)), name


def test_python_control_keeps_a_diverged_run_on_the_uniform_grid(diagram):
    # A force gain that makes the loop blow up within 10 ms. The solver's
    # evaluations sit at its stages' times; the partial result must be on
    # the grid that a finished run has, which the metrics assume.
    with pytest.raises(SimulationDiverged) as stop:
        simulate(diagram, SCENARIO, horizon=0.012, params={"force_kp": 50.0})
    partial = stop.value.result
    grid = time_grid(0.012, SCENARIO.solver.log_rate)
    assert 10 < partial.time.size < grid.size
    np.testing.assert_array_equal(partial.time, grid[:partial.time.size])
    assert np.all(np.isfinite(partial.states))
    assert partial.signals["F"].shape == partial.time.shape


def test_a_result_is_a_python_control_time_response(diagram):
    result = simulate(diagram, SCENARIO, horizon=0.002, engine="compiled")
    response = result.response()
    assert isinstance(response, ct.TimeResponseData) and response.success
    np.testing.assert_array_equal(response.time, result.time)
    np.testing.assert_array_equal(response.outputs["F"], result.signals["F"])
    np.testing.assert_array_equal(response.outputs["q[2]"],
                                  result.signals["q"][:, 2])
    assert response.states.shape == (diagram.nstates, result.time.size)
    np.testing.assert_array_equal(
        response.states[diagram.state_labels.index("plant_theta[1]")],
        result.states[:, diagram.state_labels.index("plant_theta[1]")])
    with pytest.raises(SimulationDiverged) as stop:
        simulate(diagram, SCENARIO, horizon=0.012, params={"force_kp": 50.0},
                 engine="compiled")
    diverged = stop.value.result.response()
    assert not diverged.success
    assert diverged.message == stop.value.result.meta["reason"]


def test_a_stopped_member_keeps_its_rows_when_only_states_are_logged(
        diagram):
    from flexforce.analysis.simulate import compile_for_task, member_result
    compiled = compile_for_task(diagram, announce=False)
    params = {"force_kp": 50.0}     # blows up within 10 ms
    options = dict(x0=initial_state(diagram, SCENARIO, params), params=params)
    everything = member_result(compiled.simulate(0.012, **options), 0, {})
    states_only = member_result(
        compiled.simulate(0.012, log_outputs=[], **options), 0, {})
    assert 10 < everything.time.size < 121
    np.testing.assert_array_equal(states_only.time, everything.time)
    np.testing.assert_array_equal(states_only.states, everything.states)


def test_a_robot_of_other_data_from_a_scenario_table_runs():
    # A user's robot as a [robot] table: other masses, centres of mass,
    # an inertia and lengths. The start, the IDM's rest posture and the
    # plant's equilibrium are checked against the independent test-side
    # arm built from the same table, so a block left on the default PUMA
    # 560 would fail; then a short compiled run.
    from reference_dynamics import ReferenceArm
    from flexforce.diagrams.scenario import scenario_from_dict
    scenario = scenario_from_dict({"robot": {
        "name": "longer, heavier arm",
        "a": [0.0, 0.45, 0.03, 0.0, 0.0, 0.0],
        "d": [0.65, 0.0, 0.13, 0.45, 0.0, 0.0],
        "mass": [0.0, 19.0, 6.5, 0.9, 0.4, 0.1],
        "com": [[0.0, 0.0, 0.0], [-0.35, 0.01, 0.21], [-0.02, -0.02, 0.1],
                [0.0, 0.02, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.03]],
        "inertia": [[0.0, 0.4, 0.0, 0.0, 0.0, 0.0],
                    [0.15, 0.55, 0.57, 0.01, 0.0, -0.02],
                    [0.08, 0.09, 0.015, 0.0, 0.002, 0.0],
                    [2e-3, 1.3e-3, 1.8e-3, 0.0, 0.0, 0.0],
                    [3e-4, 4e-4, 3e-4, 0.0, 0.0, 0.0],
                    [1.5e-4, 1.5e-4, 4e-5, 0.0, 0.0, 0.0]]}})
    arm = ReferenceArm(scenario.robot)
    stiffness = np.asarray(scenario.plant.joint_stiffness)
    diagram = hybrid_force_position(scenario)
    x0 = initial_state(diagram, scenario)
    labels = diagram.state_labels
    q0 = x0[[labels.index(f"plant_q[{i}]") for i in range(3)]]
    theta0 = x0[[labels.index(f"plant_theta[{i}]") for i in range(3)]]
    out = dict(zip(diagram.output_labels, diagram.output(0.0, x0, [])))
    p_d = np.array([out[f"p_d[{i}]"] for i in range(3)])
    np.testing.assert_allclose(arm.wrist_position(q0), p_d, atol=1e-12)
    gravity_torque = arm.rnea(q0, ZERO3, ZERO3)
    np.testing.assert_allclose(theta0, q0 + gravity_torque / stiffness,
                               rtol=0, atol=1e-12)
    normal_force = scenario.circle.force * np.asarray(scenario.wall.normal)
    theta_d = np.array([out[f"theta_d[{i}]"] for i in range(3)])
    np.testing.assert_allclose(
        theta_d, q0 + (gravity_torque + arm.jacobian(q0).T @ normal_force)
        / stiffness, rtol=0, atol=1e-9)
    rates = diagram.dynamics(0.0, x0, [])
    links = [labels.index(f"plant_dq[{i}]") for i in range(3)]
    assert np.abs(rates[links]).max() < 1e-8
    result = simulate(diagram, scenario, horizon=0.03, engine="compiled")
    force = result.signals["F"]
    assert np.all(np.isfinite(force))
    assert force[-1] > 10.0 and force.max() < scenario.circle.force
