"""Scenario files: round trip, and one clear line for each kind of mistake."""

import numpy as np
import pytest

from flexforce.analysis.cli import main
from flexforce.analysis.engine import helpers
from flexforce.blocks.observer import ObserverParams
from flexforce.diagrams.scenario import (ScenarioError, default_scenario,
                                         load_scenario, scenario_from_dict)
from flexforce.diagrams.toml_io import tomllib


def test_default_round_trips_through_toml(tmp_path):
    text = default_scenario().to_toml()
    path = tmp_path / "paper.toml"
    path.write_text(text)
    assert load_scenario(path).to_toml() == text


def test_complex_observer_poles_round_trip_through_toml(tmp_path):
    base = default_scenario()
    poles = (-40.0 + 30.0j, -40.0 - 30.0j, -50.0)
    scenario = base.replace(observer=ObserverParams.replaced(
        base.observer, poles=poles))
    path = tmp_path / "complex.toml"
    path.write_text(scenario.to_toml())
    assert 'poles = ["-40+30j", "-40-30j", "-50+0j"]' in path.read_text()
    read = load_scenario(path)
    np.testing.assert_array_equal(read.observer.poles, poles)
    # The observer's polynomial, from the poles as read back:
    # (s + 50)(s^2 + 80 s + 2500).
    np.testing.assert_allclose(read.observer.coefficients,
                               [130.0, 6500.0, 125000.0], rtol=1e-15)


def test_values_from_a_file_reach_the_blocks(tmp_path):
    path = tmp_path / "custom.toml"
    path.write_text("""
name = "stiff"
[task]
horizon = 0.5
[task.wall]
stiffness = 2e4
normal = [2.0, 0.0, 0.0]
[controller.stc]
alpha = [300, 400, 500]
[controller.sign.fuzzy_rules]
output_universe = [-1.5, 1.5, 241]
[model]
mass_error = 0.1
""")
    scenario = load_scenario(path)
    params = scenario.block_params()
    assert scenario.name == "stiff"
    assert scenario.task.horizon == 0.5
    assert params["controller"].alpha.tolist() == [300, 400, 500]
    # Shared values: the wall's stiffness scales the force PI, its
    # (normalised) normal feeds the IKM and the IDM.
    assert params["force"].env_stiffness == 2e4
    assert params["ikm"].normal.tolist() == [1.0, 0.0, 0.0]
    assert params["idm"].normal.tolist() == [1.0, 0.0, 0.0]
    # The controller's model is 10 % heavy, the plant is not.
    assert np.allclose(np.array(params["observer"].robot.mass),
                       1.1 * np.array(params["plant"].robot.mass))
    assert params["sign"].fuzzy_rules.output_universe[2] == 241


def test_model_errors_reach_every_block_that_models_the_plant():
    from flexforce.diagrams.scenario import ModelSettings
    scenario = default_scenario().replace(model=ModelSettings(
        mass_error=0.1, stiffness_error=0.2, inertia_error=-0.3))
    params = scenario.block_params()
    plant = params["plant"]
    true_mass = np.array(plant.robot.mass)
    for name in ("ikm", "idm", "observer"):
        np.testing.assert_allclose(np.array(params[name].robot.mass),
                                   1.1 * true_mass, err_msg=name)
    for name in ("idm", "observer", "controller"):
        np.testing.assert_allclose(params[name].joint_stiffness,
                                   1.2 * plant.joint_stiffness,
                                   err_msg=name)
    for name in ("observer", "controller"):
        np.testing.assert_allclose(params[name].motor_inertia,
                                   0.7 * plant.motor_inertia, err_msg=name)
    # The plant itself stays true.
    np.testing.assert_array_equal(true_mass, default_scenario().block_params()[
        "plant"].robot.mass)


@pytest.mark.parametrize("text, message", [
    ("[controller.stc]\nalpha = -3\n",
     "controller.stc.alpha: must be > 0, got -3"),
    ("[controller.stc]\nalpa = 3\n", "controller.stc.alpa: unknown key"),
    ("[controller.stc]\nbeta = [1, 2]\n", "controller.stc.beta: must be"),
    ("[controller.observer]\ngain = 0.5\n", "controller.observer.gain:"),
    ("[controller.force]\nkp = true\n", "controller.force.kp: must be a number"),
    ("[task]\nhorizon = \"long\"\n", "task.horizon: must be a number"),
    ("[controler]\nx = 1\n", "controler: unknown table or key"),
    ("[solver]\nengine = \"fast\"\n", "solver.engine: must be one of"),
    ("[task.circle]\nradius = 0\n", "task.circle.radius: must be > 0"),
    ("controller = 3\n", "controller: must be a table ([controller]), got 3"),
    ("[robot]\ncom = [[1, 2], [3]]\n",
     "robot.com: must be 6 rows of 3 finite numbers, got [[1, 2], [3]]"),
    ("[robot]\nmass = 5.0\n",
     "robot.mass: must be a list of 6 numbers, one per link, got 5.0"),
    ("[robot]\na = [0, 0.4318, 0.0203, 0.1, 0, 0]\n",
     "robot.a[3]: must be 0 (a spherical wrist"),
    ("[robot]\nalpha = [-1.5707963267948966, 0, -1.5707963267948966, "
     "1.5707963267948966, -1.5707963267948966, 0]\n",
     "robot: the closed-form inverse kinematics needs the PUMA 560's "
     "structure"),
    ("[controller.sign.fuzzy_rules]\noutput_universe = [1, 0, 5]\n",
     "controller.sign.fuzzy_rules.output_universe: must be (low, high, "
     "count)"),
])
def test_bad_values_name_the_key_path(text, message):
    with pytest.raises(ScenarioError) as caught:
        scenario_from_dict(tomllib.loads(text))
    assert str(caught.value).startswith(message)
    assert "\n" not in str(caught.value)


def test_cli_reports_a_bad_file_in_one_line_with_exit_2(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[controller.stc]\nalpha = -3\n")
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("flexforce: error: controller.stc.alpha: must be > 0, "
                   "got -3")
    # The compile helper it started ahead is stopped.
    assert helpers._WAITING == []


def test_cli_reports_a_missing_file_and_bad_toml(tmp_path, capsys):
    assert main(["scenario", "show", str(tmp_path / "none.toml")]) == 2
    assert "cannot read" in capsys.readouterr().err
    path = tmp_path / "broken.toml"
    path.write_text("[task\n")
    assert main(["scenario", "show", str(path)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    path.write_bytes(b"\xff\xfe[task]\n")
    assert main(["scenario", "show", str(path)]) == 2
    assert capsys.readouterr().err.startswith(
        f"flexforce: error: {path}: not a UTF-8 text file")


def test_cli_reports_an_output_path_it_cannot_write(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert main(["run", "--horizon", "0.001", "--engine", "python-control",
                 "--out", str(blocker / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"flexforce: error: {blocker / 'out'}: Not a directory"
    assert helpers._WAITING == []
    # The engine's step must divide the horizon.
    assert main(["run", "--horizon", "0.01234", "--quiet",
                 "--out", str(tmp_path / "run")]) == 2
    assert capsys.readouterr().err.strip().endswith(
        "horizon: 0.01234 s is not a whole number of steps solver.dt = "
        "0.0001 s (set task.horizon or --horizon to a multiple of it)")
    # free-response checks its picture's name before simulating.
    assert main(["free-response", "--out", str(tmp_path)]) == 2
    assert "--out: a picture file ending in .png" in capsys.readouterr().err
    assert main(["free-response", "--horizon", "0.00015", "--out",
                 str(tmp_path / "f.png")]) == 2
    assert "--horizon: must be >= 0.01 s" in capsys.readouterr().err


def test_scenario_show_prints_the_default(capsys):
    assert main(["scenario", "show"]) == 0
    out = capsys.readouterr().out
    assert tomllib.loads(out)["controller"]["stc"]["alpha"] == [600.0] * 3


def test_cli_parses_and_refuses_options_without_the_heavy_imports():
    # python-control and numba take seconds to import on a slow machine;
    # --help and a bad option must not wait for them.
    import subprocess
    import sys
    script = (
        "import sys\n"
        "from flexforce.analysis.cli import main\n"
        "try:\n"
        "    main(['run', '--horizon', '-1'])\n"
        "except SystemExit as stop:\n"
        "    code = stop.code\n"
        "heavy = sorted({'control', 'numba', 'matplotlib', 'skfuzzy'}\n"
        "               & set(sys.modules))\n"
        "print(code, heavy)\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True,
                          text=True, check=True)
    assert done.stdout.split("\n")[0] == "2 []"
    assert "--horizon: must be a finite number > 0, got -1" in done.stderr
    for bad in (["run", "--horizon", "inf"], ["run", "--horizon", "nan"],
                ["linearize", "--grid", "1"]):
        with pytest.raises(SystemExit) as stop:
            main(bad)
        assert stop.value.code == 2


@pytest.mark.parametrize("argv, usage", [
    (["run", "--bogus"], "usage: flexforce run "),
    (["scenario", "show", "--bogus"], "usage: flexforce scenario show "),
    (["--bogus"], "usage: flexforce "),
])
def test_an_unknown_option_is_reported_with_its_subcommand_usage(
        argv, usage, capsys):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(usage)
    assert err.rstrip().endswith("error: unrecognized arguments: --bogus")


def test_a_shortened_scenario_measures_the_second_half_of_a_short_run():
    scenario = default_scenario()
    short = scenario.shortened(0.4)
    assert (short.task.horizon, short.task.settling_time) == (0.4, 0.2)
    long = scenario.shortened(3.0)
    assert long.task.horizon == 3.0
    assert long.task.settling_time == scenario.task.settling_time
    assert long.plant == scenario.plant and long.stc == scenario.stc
