"""The linear analysis about the contact state (analysis/linearize.py and
analysis/linear_*.py), checked against analytic references, python-control
and simulations of the nonlinear diagram."""

import dataclasses
import math

import control as ct
import numpy as np
import pytest
from scipy import integrate, linalg

from flexforce.analysis.linear_blocks import (
    FORCE_OFFSET, LinearSwitchingParams, SlidingTreatment,
    half_power_describing_gain, layer_gains, linear_switching,
    sign_describing_gain)
from flexforce.analysis.linear_loop import (
    StabilityMap, damped_max_real, force_loop, is_stable, pi_limits,
    pi_stability_map, stability_map)
from flexforce.analysis.linear_validation import (
    FORCE_STEP, map_validation_points, simulate_step, simulated_stability)
from flexforce.analysis.linearize import (contact_diagram, joint_modes,
                                          linearize_contact, operating_point)
from flexforce.blocks.fuzzy import SwitchingParams, switching
from flexforce.blocks.plant import (JOINT_STIFFNESS, MOTOR_INERTIA,
                                    PlantParams, flexible_joint_plant,
                                    static_motor_angles)
from flexforce.blocks.robot import PUMA560, inverse_kinematics
from flexforce.diagrams.scenario import ModelSettings, default_scenario

from reference_dynamics import ReferenceArm


@pytest.fixture(scope="module")
def scenario():
    return default_scenario()


@pytest.fixture(scope="module")
def point(scenario):
    return operating_point(scenario)


@pytest.fixture(scope="module")
def model(scenario, point):
    return linearize_contact(scenario, point=point)


@pytest.fixture(scope="module")
def loop(scenario, point):
    return force_loop(scenario, point=point)


# --------------------------------------------------------------------------
# The plant alone
# --------------------------------------------------------------------------

@pytest.mark.parametrize("gravity", [(0.0, 0.0, 0.0), (0.0, 0.0, -9.81)])
def test_plant_frequencies_match_the_generalised_eigenproblem(gravity):
    """At rest: [K + dG/dq, -K; -K, K] v = w^2 diag(M, B) v."""
    params = PlantParams(payload_mass=0.0, gravity=gravity)
    plant = flexible_joint_plant(params)
    q = inverse_kinematics((0.52, -0.1, 0.7))
    theta = static_motor_angles(q, params=params)
    arm = ReferenceArm(PUMA560, gravity=gravity)
    hold = arm.rnea(q, np.zeros(3), np.zeros(3))
    linear = ct.linearize(plant, np.concatenate([q, np.zeros(3), theta,
                                                 np.zeros(3)]),
                          np.concatenate([hold, np.zeros(3)]))
    # Gravity stiffness dG/dq by central differences of the reference arm.
    step = 1e-6
    gravity_stiffness = np.column_stack([
        (arm.rnea(q + step * e, np.zeros(3), np.zeros(3))
         - arm.rnea(q - step * e, np.zeros(3), np.zeros(3))) / (2 * step)
        for e in np.eye(3)])
    K = np.diag(JOINT_STIFFNESS)
    stiffness = np.block([[K + gravity_stiffness, -K], [-K, K]])
    inertia = linalg.block_diag(arm.mass_matrix(q), np.diag(MOTOR_INERTIA))
    squared = np.sort(linalg.eigvals(stiffness, inertia).real)
    flexible = np.sqrt(squared[3:])
    found = np.linalg.eigvals(linear.A)
    found = np.sort(np.abs(found.imag[found.imag > 1.0]))
    # The three joint modes with free motors (design.md: 800 to 1200 rad/s).
    np.testing.assert_allclose(found[-3:], flexible, rtol=1e-6)
    assert 700 < flexible[0] and flexible[-1] < 1300
    # The slow modes (links and motors together against gravity alone).
    slow = np.sort(np.linalg.eigvals(linear.A) ** 2)
    expected = np.sort(np.concatenate([-squared, -squared]))
    np.testing.assert_allclose(slow.real[:6], expected[:6],
                               rtol=1e-5, atol=1e-6 * abs(expected[0]))


# --------------------------------------------------------------------------
# Operating point
# --------------------------------------------------------------------------

def test_operating_point_is_an_equilibrium_of_the_nonlinear_diagram(
        scenario, point):
    diagram = contact_diagram(scenario, point.position)
    derivative = diagram.dynamics(0.0, point.state, [])
    assert np.max(np.abs(derivative)) < 1e-6
    # Pressing with F_d at the circle's start, 2 cm into the wall.
    assert point.force == pytest.approx(scenario.circle.force, rel=1e-9)
    np.testing.assert_allclose(point.position, (0.5, -0.05, 0.65),
                               atol=1e-12)
    depth = scenario.wall.penetration(point.contact)
    assert depth == pytest.approx(scenario.circle.force
                                  / scenario.wall.stiffness, rel=1e-9)
    # The springs carry gravity and the contact force (independent arm).
    arm = ReferenceArm(PUMA560)
    torque = (arm.rnea(point.q, np.zeros(3), np.zeros(3))
              + arm.jacobian(point.q).T @ scenario.wall.normal
              * scenario.circle.force)
    np.testing.assert_allclose(JOINT_STIFFNESS * (point.theta - point.q),
                               torque, rtol=1e-9, atol=1e-9)
    # The observer sees the true state; the integrators hold.
    np.testing.assert_allclose([point.value(f"observer_q_hat[{i}]")
                                for i in range(3)], point.q)
    assert point.value("force_integral") == pytest.approx(
        scenario.circle.force / scenario.force.ki)


def test_operating_point_at_another_phase_and_with_model_errors(scenario):
    quarter = operating_point(scenario, phase=math.pi / 2)
    np.testing.assert_allclose(quarter.position, (0.5, -0.15, 0.75),
                               atol=1e-12)
    assert quarter.residual < 1e-6 and not quarter.refined
    # A heavier model: the IDM's theta_d no longer holds the true links,
    # so the point is solved on the diagram.
    heavy = scenario.replace(model=ModelSettings(mass_error=0.2))
    solved = operating_point(heavy)
    assert solved.refined
    derivative = contact_diagram(heavy, solved.position).dynamics(
        0.0, solved.state, [])
    assert np.max(np.abs(derivative)) < 1e-6
    assert solved.force == pytest.approx(heavy.circle.force, rel=1e-6)


def test_quasi_linear_blocks_keep_the_equilibrium(scenario, point):
    for treatment in (SlidingTreatment("layer"),
                      SlidingTreatment("describing", 0.01)):
        diagram = contact_diagram(scenario, point.position, treatment)
        assert np.max(np.abs(diagram.dynamics(0.0, point.state, []))) < 1e-6


def test_bad_poses_are_refused(scenario):
    with pytest.raises(ValueError, match="off the wall"):
        operating_point(scenario, position=(0.6, -0.15, 0.65))
    with pytest.raises(ValueError, match="unreachable"):
        operating_point(scenario, position=(0.5, -1.5, 0.65))
    moved = scenario.replace(wall=dataclasses.replace(
        scenario.wall, rest_position=(0.55, 0.0, 0.0)))
    with pytest.raises(ValueError, match="off the wall"):
        operating_point(moved)
    with pytest.raises(ValueError, match="phase, position"):
        operating_point(scenario, phase=0.0, position=(0.5, 0.0, 0.6))
    with pytest.raises(ValueError, match="force_ki"):
        operating_point(scenario, params={"force_ki": 0.0})
    with pytest.raises(ValueError, match="F_d > 0"):
        operating_point(scenario, params={"ref_force": 0.0})


# --------------------------------------------------------------------------
# Treatments of the sliding-mode terms
# --------------------------------------------------------------------------

@pytest.mark.parametrize("amplitude", [1e-3, 0.02, 0.7])
def test_describing_function_gains_match_quadrature(amplitude):
    def first_harmonic(law):
        value, _ = integrate.quad(
            lambda u: law(amplitude * math.sin(u)) * math.sin(u),
            0.0, 2 * math.pi, points=[math.pi], limit=200)
        return value / (math.pi * amplitude)

    assert sign_describing_gain(amplitude) == pytest.approx(
        first_harmonic(np.sign), rel=1e-9)
    assert half_power_describing_gain(amplitude) == pytest.approx(
        first_harmonic(lambda s: math.sqrt(abs(s)) * np.sign(s)), rel=1e-7)


def test_layer_gains_and_the_linear_switching_block():
    sat = SwitchingParams(stc_sign="sat", stc_phi=4e-3)
    surface, rate = layer_gains(sat)
    np.testing.assert_allclose(surface, 250.0)
    np.testing.assert_allclose(rate, 0.0)
    with pytest.raises(ValueError, match="plain sign"):
        layer_gains(SwitchingParams(stc_sign="sign"))
    # The fuzzy plane fit lies between the cone's smallest and largest
    # slopes along the axes and the diagonal.
    fuzzy = SwitchingParams()
    surface, rate = layer_gains(fuzzy)
    assert 2.0 < surface[0] * fuzzy.fuzzy_phi_s[0] < 3.1
    assert 2.0 < rate[0] * fuzzy.fuzzy_phi_ds[0] < 3.1
    # Same S' filter as the switching block, linear law on top of it.
    block = linear_switching(LinearSwitchingParams(
        switching=fuzzy, surface_gain=surface, rate_gain=rate))
    original = switching(fuzzy)
    x, u = np.array([1e-4, -2e-4, 0.0]), np.array([3e-4, -1e-4, 2e-4])
    ours = block.output(0.0, x, u)
    theirs = original.output(0.0, x, u)
    np.testing.assert_allclose(ours[3:], theirs[3:])
    np.testing.assert_allclose(ours[:3], surface * u + rate * theirs[3:])
    np.testing.assert_allclose(block.dynamics(0.0, x, u),
                               original.dynamics(0.0, x, u))


def test_force_loop_is_insensitive_to_the_treatment(scenario, point, loop):
    other = force_loop(scenario, SlidingTreatment("describing", 0.01), point)
    assert other.margins["gain_margin"] == pytest.approx(
        loop.margins["gain_margin"], rel=1e-4)
    assert other.margins["phase_margin_deg"] == pytest.approx(
        loop.margins["phase_margin_deg"], rel=1e-4)


# --------------------------------------------------------------------------
# Linear model, force loop, margins
# --------------------------------------------------------------------------

def test_modes_are_named(model, scenario):
    names = [mode.interpretation for mode in model.modes]
    assert sum(name.startswith("joint flexible") for name in names) == 3
    assert sum(name.startswith("observer") for name in names) == 6
    assert any(name.startswith("force loop") for name in names)
    # On the sliding surface the motor error decays at -beta.
    surface = [mode.eigenvalue for mode in model.modes
               if name_is(mode, "motor error on the sliding surface")]
    np.testing.assert_allclose(np.real(surface), -scenario.stc.beta,
                               rtol=1e-4)
    # The observer's error poles: G times the K_G roots, moved by the
    # spring stiffness (Routh: stable for any G > 0); all in the left
    # half plane, none faster than 2 G 50.
    observer = [mode.eigenvalue for mode in model.modes
                if name_is(mode, "observer")]
    assert all(-2 * 20 * 50 < v.real < 0 for v in observer)


def name_is(mode, prefix):
    return mode.interpretation.startswith(prefix)


def test_loop_closed_through_the_pi_is_the_full_model(loop, model):
    closed = np.sort_complex(loop.closed_loop_eigenvalues())
    full = np.sort_complex(model.eigenvalues)
    assert closed.size == full.size
    distance = np.abs(closed[:, None] - full[None, :])
    assert np.max(np.min(distance, axis=1) / np.maximum(
        1.0, np.abs(closed))) < 1e-6


def test_the_closed_loops_joint_modes_are_the_full_models(loop, model):
    # The broken loop's closed form labels its states in python-control's
    # order for series(); naming its modes from them must give the full
    # model's names.
    values, joint = loop.closed_loop_modes()
    named = [mode.eigenvalue for mode in model.modes
             if name_is(mode, "joint flexible mode")]
    assert len(named) == 3
    found = values[joint & (values.imag > 0)]
    assert found.size == 3
    np.testing.assert_allclose(np.sort_complex(found),
                               np.sort_complex(named), rtol=1e-6)


def test_damped_max_real_leaves_out_only_the_marginal_joint_modes():
    # Two oscillators at 900 rad/s with damping ratio 1e-6: one in the
    # links (a joint mode), one in the observer; and a force-loop pole.
    def oscillator(real, imag):
        return np.array([[real, imag], [-imag, real]])
    A = linalg.block_diag(oscillator(-9e-4, 900.0), oscillator(-9e-4, 900.0),
                          [[-12.0]])
    labels = ["plant_q[0]", "plant_dq[0]", "observer_q_hat[0]",
              "observer_dq_hat[0]", "force_integral"]
    values, joint = joint_modes(A, labels)
    assert sorted(np.round(values[joint], 6).tolist(), key=str) == \
        sorted([-9e-4 + 900j, -9e-4 - 900j], key=str)
    assert damped_max_real(values, joint) == pytest.approx(-9e-4)
    # With the observer's oscillator damped, the force loop's pole leads.
    A[2:4, 2:4] = oscillator(-50.0, 900.0)
    values, joint = joint_modes(A, labels)
    assert damped_max_real(values, joint) == pytest.approx(-12.0)


def test_a_lightly_damped_observer_mode_shows_on_the_map(scenario, point):
    # At a low observer gain and slow poles the observer error rings at a
    # joint's frequency and decays over minutes: the map must show it.
    stability = stability_map(scenario, "obs_gain", [1.0], "obs_pole",
                              [-10.0], point=point)
    model = linearize_contact(scenario, point=point, params={
        "obs_gain": 1.0, "obs_poles": (-10.0, -10.0, -10.0)})
    observer = [mode.eigenvalue.real for mode in model.modes
                if name_is(mode, "observer")]
    assert stability.damped_max_real[0, 0] == pytest.approx(max(observer))
    # Not the force loop's decay rate, which the map showed before.
    force_loop_mode = [mode.eigenvalue.real for mode in model.modes
                       if name_is(mode, "force loop")]
    assert max(observer) > -0.1 > -1.0 > max(force_loop_mode)


def test_a_point_of_other_params_is_refused(scenario, point):
    with pytest.raises(ValueError, match="point: not an equilibrium"):
        linearize_contact(scenario, point=point, params={"force_ki": 30.0})


def test_gain_margin_puts_a_pole_pair_on_the_axis(loop):
    margins = loop.margins
    gain, w_phase = margins["gain_margin"], margins["phase_crossover_rad_s"]
    assert 1.0 < gain < 100.0
    values = loop.closed_loop_eigenvalues(gain * loop.kp, gain * loop.ki)
    nearest = values[np.argmin(np.abs(values - 1j * w_phase))]
    assert abs(nearest.real) < 1e-3 * w_phase
    assert nearest.imag == pytest.approx(w_phase, rel=1e-3)



def test_force_loop_dc_gain_is_the_wall_in_series_with_the_joints(
        scenario, point, loop):
    # At DC the motors hold theta_d, so dx_raw meets the wall's spring in
    # series with the joints' springs seen along the normal:
    # 1 / (1 / K_env + n' J K^-1 J' n).
    jacobian = ReferenceArm(PUMA560).jacobian(point.q)
    normal = np.array(scenario.wall.normal, dtype=float)
    normal = normal / np.linalg.norm(normal)
    lever = jacobian.T @ normal
    compliance = 1.0 / scenario.wall.stiffness + np.sum(
        lever ** 2 / np.asarray(JOINT_STIFFNESS))
    dc = float(np.real(ct.dcgain(loop.plant)))
    assert dc == pytest.approx(1.0 / compliance, rel=1e-5)


def test_linear_model_settles_at_the_new_force(model):
    """The PI's integral makes the DC gain from F_d to F exactly one."""
    assert model.system.input_labels == [FORCE_OFFSET]
    output = model.system.output_labels.index("F")
    assert float(np.real(ct.dcgain(model.system[output, 0]))) == \
        pytest.approx(1.0, rel=1e-6)


def _force_step_error(scenario, point, model, horizon):
    time, force = simulate_step(scenario, point.position, point.state, {},
                                horizon=horizon)
    output = model.system.output_labels.index("F")
    linear = ct.forced_response(model.system[output, 0], time,
                                np.full(time.size, FORCE_STEP)).outputs
    return np.max(np.abs(linear - (force - point.force)))


def test_linear_force_response_matches_the_diagram_short(scenario, point,
                                                         model):
    error = _force_step_error(scenario, point, model, 0.3)
    assert error < 0.05 * FORCE_STEP


@pytest.mark.slow
def test_linear_force_response_matches_the_diagram_over_a_second(
        scenario, point, model):
    error = _force_step_error(scenario, point, model, 1.0)
    assert error < 0.05 * FORCE_STEP


# --------------------------------------------------------------------------
# Stability predictions against simulation
# --------------------------------------------------------------------------

def test_stability_map_kp_prediction_holds_in_simulation(scenario, point,
                                                         loop):
    ki = scenario.force.ki
    kp_max = pi_limits(loop)["kp_max"]
    kp_values = np.array([0.5 * kp_max, 2.0 * kp_max])
    stability = pi_stability_map(loop, kp_values, [ki])
    assert stability.stable.tolist() == [[True, False]]
    verdicts = []
    for kp in kp_values:
        time, force = simulate_step(scenario, point.position, point.state,
                                    {"force_kp": kp}, horizon=0.3)
        verdicts.append(simulated_stability(
            time, force, scenario.circle.force + FORCE_STEP)[0])
    assert verdicts == [True, False]


def test_map_validation_points_sit_on_the_grid_about_its_boundary():
    stable = np.array([[True, True, False], [True, False, False]])
    grid = StabilityMap("obs_gain", "obs_pole", np.array([1.0, 5.0, 20.0]),
                        np.array([-100.0, -10.0]), np.zeros((2, 3)),
                        np.zeros((2, 3)), np.where(stable, -1.0, 1.0), "")
    points = map_validation_points(grid, "gain_pole")
    coordinates = [(p.params["obs_gain"], p.params["obs_poles"][0])
                   for p in points]
    assert coordinates == [(1.0, -100.0), (20.0, -100.0), (1.0, -10.0),
                           (20.0, -10.0), (5.0, -100.0), (5.0, -10.0)]
    assert [p.predicted_stable for p in points] == [True, False, True,
                                                    False, True, False]
    assert {p.group for p in points} == {"gain_pole"}
    assert all(p.observer_error > 0 for p in points)


def test_the_observer_gain_shows_in_a_run_with_an_observer_error(
        scenario, point):
    # From the equilibrium the observer's estimate is exact, and a step
    # of F_d alone never shows its gain; an initial error does.
    forces = {}
    for error in (0.0, 1e-4):
        for gain in (3.0, 20.0):
            forces[error, gain] = simulate_step(
                scenario, point.position, point.state, {"obs_gain": gain},
                horizon=0.02, observer_error=error)[1]
    without = np.max(np.abs(forces[0.0, 3.0] - forces[0.0, 20.0]))
    with_error = np.max(np.abs(forces[1e-4, 3.0] - forces[1e-4, 20.0]))
    assert without < 1e-6 < 0.1 < with_error


def test_stability_helpers():
    assert is_stable([-1.0, -2 + 3j, 1e-6 + 500j])
    assert not is_stable([-1.0, 0.5 + 100j])


# --------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------

def _parser():
    import argparse
    from flexforce.analysis import cli_linearize
    parser = argparse.ArgumentParser(prog="flexforce")
    cli_linearize.register(parser.add_subparsers())
    return parser


def test_cli_parses_and_refuses_bad_options():
    args = _parser().parse_args(["linearize", "--phase", "1.5", "--grid",
                                 "3", "--no-validate"])
    assert args.phase == 1.5 and args.grid == 3 and args.no_validate
    assert _parser().parse_args(["linearize", "--time", "3"]).time == 3.0
    for bad in (["linearize", "--grid", "0"],
                ["linearize", "--time", "-1"],
                ["linearize", "--amplitude", "-1"],
                ["linearize", "--treatment", "exact"]):
        with pytest.raises(SystemExit):
            _parser().parse_args(bad)


@pytest.mark.slow
def test_cli_writes_linear_json_and_figures(tmp_path):
    import json
    from flexforce.analysis.cli_linearize import FIGURES
    args = _parser().parse_args(["linearize", "--out", str(tmp_path),
                                 "--grid", "2", "--engine", "compiled"])
    assert args.handler(args) == 0
    summary = json.loads((tmp_path / "linear.json").read_text())
    assert summary["operating_point"]["force_N"] == pytest.approx(200.0)
    assert summary["force_loop"]["margins"]["gain_margin"] > 1.0
    assert len(summary["eigenvalues"]) > 10
    written = {path.name for path in tmp_path.glob("*.png")}
    assert written == set(FIGURES)
    # Every map is checked at points of its own grid.
    validation = summary["validation"]
    assert set(validation["agreement_by_map"]) == set(summary["maps"])
    for name, stability in summary["maps"].items():
        points = [p for p in validation["points"] if p["group"] == name]
        assert len(points) >= 4
        if name == "lambda_alpha":
            for entry in points:
                assert entry["params"]["stc_lambda"] in stability["x_values"]
                assert entry["params"]["stc_alpha"] in stability["y_values"]


@pytest.mark.slow
def test_compiled_engine_runs_agree_with_python_control(scenario, point):
    # The paper's blocks are all compiled: a failure here is a bug, not a
    # reason to skip.
    from flexforce.analysis.engine import compile_diagram
    compile_diagram(contact_diagram(scenario, point.position))
    # Near the boundary (Kp_max = 3.9 at Ki = 15): a lightly damped loop.
    params = {"force_kp": 3.0}
    runs = [simulate_step(scenario, point.position, point.state, params,
                          horizon=0.2, engine=engine)
            for engine in ("python-control", "compiled")]
    np.testing.assert_allclose(runs[0][0], runs[1][0])
    np.testing.assert_allclose(runs[0][1], runs[1][1], atol=1e-3)


@pytest.mark.parametrize("sign, expected", [
    ({"stc_sign": "fuzzy", "fuzzy_phi_s": [3e-3, 7e-3, 5e-3],
      "stc_phi": 1e-3}, 7e-3),
    ({"stc_sign": "sat", "stc_phi": [4e-3, 2e-3, 1e-3],
      "fuzzy_phi_s": 9e-3}, 4e-3)])
def test_describing_treatment_defaults_to_the_signs_own_layer(
        tmp_path, monkeypatch, sign, expected):
    """Without --amplitude, A is the widest boundary layer of the sign
    the controller uses, not that of the other sign."""
    from flexforce.analysis import cli_linearize
    lines = "\n".join(f"{key} = {value!r}".replace("'", '"')
                      for key, value in sign.items())
    path = tmp_path / "layer.toml"
    path.write_text(f"[controller.sign]\n{lines}\n")
    seen = {}

    def fake_analysis(scenario, out, treatment=None, **options):
        seen["treatment"] = treatment
        raise SystemExit(0)

    monkeypatch.setattr(cli_linearize, "linear_analysis", fake_analysis)
    args = _parser().parse_args(["linearize", str(path), "--treatment",
                                 "describing", "--no-validate"])
    with pytest.raises(SystemExit):
        args.handler(args)
    assert seen["treatment"].kind == "describing"
    assert seen["treatment"].amplitude == expected
    args = _parser().parse_args(["linearize", str(path), "--treatment",
                                 "describing", "--amplitude", "0.05"])
    with pytest.raises(SystemExit):
        args.handler(args)
    assert seen["treatment"].amplitude == 0.05


def _map_title(tmp_path, monkeypatch, validation):
    from flexforce.analysis import linear_plots
    titles = []

    def keep_title(fig, path):
        titles.append(fig.axes[0].get_title())
        linear_plots._pyplot().close(fig)
        return path

    monkeypatch.setattr(linear_plots, "_save", keep_title)
    grid = np.array([[-1.0, 2.0], [-3.0, -0.5]])
    stability = StabilityMap("stc_lambda", "stc_alpha", np.array([1.0, 2.0]),
                             np.array([10.0, 20.0]), grid, grid, grid,
                             "layer")
    linear_plots.plot_stability_map(stability, tmp_path / "map.png",
                                    validation=validation)
    return titles[0]


def test_map_title_explains_markers_only_when_it_draws_them(tmp_path,
                                                            monkeypatch):
    from flexforce.analysis.linear_validation import ValidationPoint
    legend = "simulated: o stable, x unstable"
    assert legend not in _map_title(tmp_path, monkeypatch, ())
    off_map = ValidationPoint({"force_kp": 1.0, "force_ki": 1.0}, "Kp/Ki",
                              True, -1.0, -1.0, simulated_stable=True)
    assert legend not in _map_title(tmp_path, monkeypatch, [off_map])
    on_map = ValidationPoint({"stc_lambda": 1.0, "stc_alpha": 20.0},
                             "corner", True, -1.0, -1.0,
                             group="lambda_alpha", simulated_stable=False)
    title = _map_title(tmp_path, monkeypatch, [off_map, on_map])
    assert legend in title
    assert "hatched: unstable" in title


def test_the_command_says_when_the_loop_is_unstable_at_its_gains(
        monkeypatch, capsys):
    # A 10 % heavy model gives the joint modes negative damping: the
    # printout must say so instead of "stable up to Kp = nan".
    from flexforce.analysis import cli_linearize
    pole = {"real": 1.57, "imag": 902.0}
    summary = {"force_loop": {
        "margins": {"gain_margin": 6.4, "phase_crossover_rad_s": 134.0,
                    "phase_margin_deg": 93.7, "gain_crossover_rad_s": 16.6,
                    "resonances_rad_s": []},
        "open_loop_unstable_poles": [pole, {"real": 1.2, "imag": 500.0}],
        "limits": {"kp": 0.5, "ki": 15.0, "kp_max": math.nan,
                   "ki_max": math.nan}},
        "eigenvalues": [dict(pole, interpretation="joint flexible mode"),
                        {"real": -12.4, "imag": 0.0,
                         "interpretation": "force loop"}],
        "figures": []}
    monkeypatch.setattr(cli_linearize, "linear_analysis",
                        lambda *args, **options: summary)
    args = _parser().parse_args(["linearize", "--no-validate"])
    assert args.handler(args) == 0
    printed = capsys.readouterr().out
    assert "leaving out" not in printed and "nan" not in printed
    assert ("the open loop P_f has 2 unstable poles (largest real part "
            "1.57 1/s)") in printed
    assert ("unstable at the scenario's gains (Kp = 0.5, Ki = 15): largest "
            "real part 1.57 1/s, joint flexible mode") in printed


def test_contact_diagram_leaves_the_blocks_passed_in_alone(scenario, point):
    from flexforce.blocks.super_twisting import super_twisting
    mine = super_twisting(name="my_stc")
    contact_diagram(scenario, point.position, replace={"controller": mine})
    assert mine.name == "my_stc"
