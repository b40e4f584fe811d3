"""Gain sweeps: spaces, storage, resume after SIGKILL, parallel paths, reports.

Two runners stand in for the batched engine
(``flexforce.analysis.simulate.simulate_batch``): one runs each member
through python-control (the reference path), the other makes synthetic
signals whose metrics follow from the gains in closed form (fast, and
slow on demand, for the kill test).
"""

import collections
import csv
import dataclasses
import functools
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from flexforce.analysis import cli
from flexforce.analysis.errors import FlexforceError, SimulationDiverged
from flexforce.analysis.results import SimulationResult
from flexforce.analysis.run import scenario_metrics
from flexforce.analysis.simulate import initial_state, simulate
from flexforce.analysis.sweep import classify, run_sweep, sweep
from flexforce.analysis.sweep_expr import parse_expression
from flexforce.analysis.sweep_report import (SweepTable, best_points,
                                             pareto_front, write_heatmap,
                                             write_pareto)
from flexforce.analysis.sweep_space import PointBuilder, Space
from flexforce.analysis.sweep_store import (JOINT_METRIC_KEYS, SweepStore,
                                            load_sweep, write_csv)
from flexforce.diagrams.hybrid import hybrid_force_position
from flexforce.diagrams.scenario import default_scenario, scenario_from_dict

pd = pytest.importorskip("pandas")

# examples/compiled_sensor.py, imported as the examples import flexforce: a
# module on sys.path (spawned worker processes get the same sys.path).
EXAMPLES = str(Path(__file__).resolve().parent.parent / "examples")
if EXAMPLES not in sys.path:
    sys.path.insert(0, EXAMPLES)
import compiled_sensor  # noqa: E402

SYNTHETIC_HORIZON = 3.0
SYNTHETIC_SPACE = ["stc_beta=10:200:4", "stc_alpha=log:60:6000:3",
                   "force_kp=0.5,1"]
DIVERGING_ALPHA = 5000.0


def python_control_runner(diagram, scenario, params, horizon=None):
    """The batch contract, one member at a time through python-control."""
    results = []
    defaults = diagram.params
    for member in params:
        # The start depends on the gains (the switching block's filter
        # starts at S(0) = beta e + e'), and simulate() computes it with the
        # diagram's defaults: make the member's values the defaults for it.
        diagram.params = {**defaults, **member}
        try:
            start = initial_state(diagram, scenario)
        finally:
            diagram.params = defaults
        try:
            result = simulate(diagram, scenario, horizon=horizon,
                              engine="python-control", params=member,
                              initial=start)
        except SimulationDiverged as stop:
            result = stop.result
        results.append(result)
    return results


def synthetic_runner(diagram, scenario, params, horizon=None, delay=0.0):
    """Signals made from the gains: the force error's amplitude is
    100 / stc_beta N, joint 1's torque has amplitude stc_alpha / 100 N m at
    700 Hz, and members with stc_alpha > DIVERGING_ALPHA stop half-way."""
    horizon = scenario.task.horizon if horizon is None else horizon
    time_ = np.arange(int(round(horizon * 2000)) + 1) / 2000.0
    results = []
    for member in params:
        time.sleep(delay)
        beta = float(np.mean(member.get("stc_beta", 60.0)))
        alpha = float(np.mean(member.get("stc_alpha", 600.0)))
        kp = float(member.get("force_kp", 0.5))
        zero = np.zeros((time_.size, 3))
        desired = np.full(time_.size, 200.0)
        contact = np.tile([0.5, 0.0, 0.65], (time_.size, 1))
        signals = dict(
            q=zero, q_d=zero + 1e-4 * kp, theta=zero, theta_d=zero,
            q_hat=zero, p=contact, p_d=contact + [0.0, 1e-3 * kp, 0.0],
            F=desired + 100.0 / beta * np.sin(2 * np.pi * 3 * time_),
            F_d=desired,
            tau=np.outer(np.sin(2 * np.pi * 700 * time_),
                         [alpha / 100.0, 1.0, 2.0]),
            S=zero)
        meta = dict(status="ok", reason=None, wall_time_s=1e-3,
                    engine="synthetic", solver="none",
                    rhs_evaluations=time_.size)
        count = time_.size
        if alpha > DIVERGING_ALPHA:
            count //= 2
            meta.update(status="diverged", reason="synthetic divergence")
        results.append(SimulationResult(
            time_[:count], {k: v[:count] for k, v in signals.items()},
            meta=meta))
    return results


slow_synthetic_runner = functools.partial(synthetic_runner, delay=0.1)


def synthetic_sweep(out_dir, **options):
    return sweep(default_scenario(), SYNTHETIC_SPACE, out_dir,
                 runner=synthetic_runner, horizon=SYNTHETIC_HORIZON,
                 progress=False, **options)


def without_wall_time(table):
    return table.drop(columns=["wall_time_s"])


# -- spaces ----------------------------------------------------------------

def test_grids_follow_numpy_and_vary_the_last_spec_fastest():
    space = Space(["stc_beta=10:200:20", "stc_alpha=log:60:6000:12",
                   "force_kp=0.5,1,2"])
    assert len(space) == 20 * 12 * 3
    np.testing.assert_allclose(space.specs[0].grid(),
                               np.linspace(10, 200, 20), rtol=1e-11)
    np.testing.assert_allclose(space.specs[1].grid(),
                               np.geomspace(60, 6000, 12), rtol=1e-11)
    points = space.points()
    assert points[0] == (10.0, 60.0, 0.5)
    assert points[1] == (10.0, 60.0, 1.0)
    assert points[3][1] == pytest.approx(60 * 100 ** (1 / 11))
    assert points[-1] == (200.0, 6000.0, 2.0)
    # The same points under other specs make the same space.
    assert Space(["stc_beta=60,80"]).digest() == \
        Space(["stc_beta=60:80:2"]).digest()
    assert Space(["stc_beta=60,80"]).digest() != \
        Space(["stc_beta=60,81"]).digest()


@pytest.mark.parametrize("sampler", ["lhs", "random"])
def test_samples_cover_the_ranges(sampler):
    count = 40
    space = Space(["stc_beta=10:200", "stc_alpha=log:60:6000:12",
                   "stc_sign=sat,fuzzy"], samples=count, seed=7,
                  sampler=sampler)
    beta, alpha, sign = (np.array(c) for c in zip(*space.points()))
    assert len(beta) == count
    assert np.all((beta >= 10) & (beta <= 200))
    assert np.all((alpha >= 60) & (alpha <= 6000))
    assert set(sign) == {"sat", "fuzzy"}
    if sampler == "lhs":
        # Latin hypercube: one sample in each of the `count` strata of
        # every range (log strata for the log range).
        for unit in ((beta - 10) / 190,
                     np.log(alpha / 60) / np.log(100)):
            strata = np.floor(unit * count).astype(int)
            assert sorted(strata) == list(range(count))
        assert collections.Counter(sign) == {"sat": count // 2,
                                             "fuzzy": count // 2}
    again = Space(["stc_beta=10:200", "stc_alpha=log:60:6000:12",
                   "stc_sign=sat,fuzzy"], samples=count, seed=7,
                  sampler=sampler)
    assert again.points() == space.points()
    other = Space(["stc_beta=10:200", "stc_alpha=log:60:6000:12",
                   "stc_sign=sat,fuzzy"], samples=count, seed=8,
                  sampler=sampler)
    assert other.points() != space.points()


def _differs(a, b):
    if a is b:
        return False
    try:
        return not np.array_equal(np.asarray(a, float), np.asarray(b, float))
    except (TypeError, ValueError):
        return a != b


def test_a_point_changes_the_scenario_as_its_tables_do():
    base = default_scenario()
    builder = PointBuilder(base)
    # The wall's stiffness is shared with the force PI: the reference is the
    # scenario read from a TOML table with that value.
    point, params = builder.build({"env_stiffness": 2e4})
    reference = scenario_from_dict({"task": {"wall": {"stiffness": 2e4}}})
    assert point.flat_params()["force_env_stiffness"] == 2e4
    base_flat, reference_flat = base.flat_params(), reference.flat_params()
    changed = {k for k in base_flat
               if _differs(base_flat[k], reference_flat[k])}
    assert set(params) == changed == {"env_stiffness",
                                      "force_env_stiffness"}
    for key in params:
        assert params[key] == reference_flat[key]
    assert point.digest() == reference.digest()
    # A key the scenario derives overrides that block alone.
    point, params = builder.build({"force_env_stiffness": 3e4})
    assert params == {"force_env_stiffness": 3e4}
    assert point is base
    # One joint of a per-joint gain.
    _, params = builder.build({"stc_alpha[1]": 300.0})
    np.testing.assert_array_equal(params["stc_alpha"], [600, 300, 600])
    # The plant's stiffness is also the controller's model of it.
    _, params = builder.build({"plant_joint_stiffness[2]": 1e5})
    assert {"plant_joint_stiffness", "idm_joint_stiffness",
            "obs_joint_stiffness", "stc_joint_stiffness"} == set(params)


@pytest.mark.parametrize("specs, options, message", [
    (["stc_beta=10:1:5"], {}, "START must be below STOP"),
    (["stc_bogus=1,2"], {}, "stc_bogus is not a parameter"),
    (["stc_beta=-10,20"], {}, r"stc_beta: must be > 0, got -10"),
    (["stc_alpha=log:-1:10:3"], {}, "log range must start > 0"),
    (["stc_beta=10:200:1"], {}, "COUNT must be >= 2"),
    (["stc_beta=10:200"], {}, "a grid needs a count"),
    (["stc_beta=1,x"], {}, "stc_beta takes finite numbers, got x"),
    (["stc_beta=1e400"], {}, "stc_beta takes finite numbers, got 1e400"),
    (["stc_beta=nan,1"], {}, "values must be finite, got nan"),
    (["stc_beta=1,1"], {}, "repeated value"),
    (["stc_beta=1,2", "stc_beta=3"], {}, "given twice"),
    (["stc_beta=1,2", "stc_beta[0]=3"], {}, "swept as a whole too"),
    (["stc_beta[3]=1,2"], {}, "stc_beta has 3 entries"),
    (["plant_robot=1,2"], {}, "not a number"),
    (["stc_beta=1,2"], {"samples": 0}, "--samples: must be a whole number "
                                       ">= 1, got 0"),
    ([], {}, "no parameters to sweep"),
    (["stc_beta=1:2:1001", "stc_alpha=1:2:1000"], {},
     "the space has 1,001,000 points; a sweep takes at most 1,000,000"),
    (["stc_beta=1:2"], {"samples": 10 ** 7}, "10,000,000 points"),
    (["ref_radius=0.1,5"], {}, "ref_radius=0.1,5: the circle of radius 5 m "
                               "about .* leaves the arm's reach"),
])
def test_bad_specs_are_refused_before_any_run(tmp_path, specs, options,
                                              message):
    def runner(*args, **kwargs):
        raise AssertionError("a bad space reached the runner")
    with pytest.raises(ValueError, match=message):
        space = Space(specs, **options)
        run_sweep(default_scenario(), space, tmp_path, runner=runner,
                  progress=False)
    assert not (tmp_path / "sweep.sqlite").exists()


def test_the_command_line_reports_a_bad_spec_in_one_line(tmp_path,
                                                          monkeypatch,
                                                          capsys):
    monkeypatch.setattr(cli, "_COMMAND_MODULES",
                        ("flexforce.analysis.cli_sweep",))
    status = cli.main(["sweep", "--param", "stc_beta=10:1:5",
                       "--out", str(tmp_path)])
    error = capsys.readouterr().err
    assert status == 2
    assert error.strip().splitlines() == [
        "flexforce: error: --param stc_beta=10:1:5: START must be below "
        "STOP (ranges go up), got 10 and 1"]
    assert cli.main(["sweep", "--param", "stc_lambda=0,10",
                     "--out", str(tmp_path)]) == 2
    assert "stc_lambda: must be > 0" in capsys.readouterr().err


def test_the_command_line_runs_samples_and_resumes(tmp_path, monkeypatch,
                                                   capsys):
    import flexforce.analysis.sweep as sweep_module
    monkeypatch.setattr(cli, "_COMMAND_MODULES",
                        ("flexforce.analysis.cli_sweep",))
    monkeypatch.setattr(sweep_module, "_default_runner",
                        lambda: synthetic_runner)
    command = ["sweep", "--param", "stc_beta=10:200", "--param",
               "stc_alpha=log:60:6000:3", "--samples", "6", "--seed", "3",
               "--horizon", str(SYNTHETIC_HORIZON), "--out", str(tmp_path),
               "--chunk-size", "4", "--quiet"]
    assert cli.main(command) == 0
    assert "6/6 points" in capsys.readouterr().out
    table = load_sweep(tmp_path)
    expected = Space(["stc_beta=10:200", "stc_alpha=log:60:6000:3"],
                     samples=6, seed=3, sampler="lhs").points()
    assert list(zip(table["stc_beta"], table["stc_alpha"])) == expected
    assert cli.main(command) == 2
    assert "--resume" in capsys.readouterr().err
    assert cli.main(command + ["--resume"]) == 0
    assert cli.main(command + ["--sampler", "random"]) == 2
    assert "another space" in capsys.readouterr().err


# -- status ----------------------------------------------------------------

def _force_run(error, horizon=3.0, meta=None):
    time_ = np.linspace(0.0, horizon, int(horizon * 1000) + 1)
    desired = np.full(time_.size, 200.0)
    return SimulationResult(time_, {"F": desired + error(time_),
                                    "F_d": desired},
                            meta=meta or {"status": "ok"})


def test_status_separates_ok_unstable_and_diverged():
    scenario = default_scenario()      # settles at 1 s, payload at 2 s
    # Judged window [2.5, 3] s: the bound is 10% of F_d = 20 N.
    quiet = _force_run(lambda t: 0.5 * np.sin(40 * t))
    assert classify(quiet, scenario) == ("ok", None)
    offset = _force_run(lambda t: np.where(t > 2.9, 30.0, 0.5))
    status, reason = classify(offset, scenario)
    assert status == "unstable" and "reaches 30 N" in reason
    # 2 N peaks in the fourth quarter, 0.5 N in the third: growing.
    growing = _force_run(lambda t: np.where(t < 2.875, 0.5, 2.0)
                         * np.sin(200 * t))
    status, reason = classify(growing, scenario)
    assert status == "unstable" and "grows" in reason
    stopped = _force_run(lambda t: 0 * t, meta={
        "status": "diverged", "reason": "t = 1 s: state q[0] is not finite"})
    assert classify(stopped, scenario) == (
        "diverged", "t = 1 s: state q[0] is not finite")
    short = _force_run(lambda t: 150.0 + 0 * t, horizon=0.5)
    status, reason = classify(short, scenario)
    assert status == "ok" and "too short to judge" in reason


def test_a_run_that_ends_soon_after_the_payload_is_judged_before_it():
    scenario = default_scenario()      # settles at 1 s, payload at 2 s
    # Ends at 2.3 s, before the window after the payload (from 2.5 s).
    wild = _force_run(lambda t: np.where(t < 1.95, 0.5, 300.0), horizon=2.3)
    status, reason = classify(wild, scenario)
    assert (status, reason) == ("unstable", "|F - F_d| reaches 300 N in the "
                                "last 0.1 s of [1, 2] s (bound 20 N)")
    quiet = _force_run(lambda t: 0.5 * np.sin(40 * t), horizon=2.3)
    assert classify(quiet, scenario) == (
        "ok", "judged before the payload only: the window after it starts "
        "at 2.5 s, the run ends at 2.3 s")
    # Leaving the wall between the windows fails the run all the same.
    bounce = _force_run(lambda t: np.where(abs(t - 2.2) < 0.01, -200.0, 0.5))
    assert classify(bounce, scenario) == (
        "unstable", "the arm left the wall: F = 0 N at t = 2.191 s, after "
        "the settling time")
    # Both windows are judged once the run reaches the later one.
    late = _force_run(lambda t: np.where(t > 2.9, 30.0, 0.5))
    assert "of [2.5, 3] s" in classify(late, scenario)[1]


# -- runs ------------------------------------------------------------------

def test_a_small_grid_gives_the_metrics_of_each_point_run_alone(tmp_path):
    base = default_scenario()
    base = base.replace(
        task=dataclasses.replace(base.task, settling_time=0.002),
        solver=dataclasses.replace(base.solver, method="RK45"))
    horizon = 0.005
    table = sweep(base, ["stc_beta=40,80", "stc_alpha=300,900"], tmp_path,
                  runner=python_control_runner, horizon=horizon,
                  chunk_size=3, progress=False)
    assert list(table.index) == [0, 1, 2, 3]
    for point, (beta, alpha) in enumerate([(40, 300), (40, 900), (80, 300),
                                           (80, 900)]):
        # The reference: a scenario with the gains in its table, its own
        # diagram, no params override.
        alone = base.replace(
            task=dataclasses.replace(base.task, horizon=horizon),
            stc=dataclasses.replace(base.stc, beta=beta, alpha=alpha))
        result = simulate(hybrid_force_position(alone), alone,
                          engine="python-control")
        metrics = scenario_metrics(result, alone)
        row = table.loc[point]
        assert (row["stc_beta"], row["stc_alpha"]) == (beta, alpha)
        assert row["status"] == classify(result, alone)[0]
        assert row["scenario_hash"] == alone.replace(
            stc=base.stc).digest()
        # The store's per-joint columns are those compute_metrics gives as
        # lists (observer_error_max_rad starts at 0.1 s: None here).
        listed = {k for k, v in metrics.items() if isinstance(v, list)}
        scalar = {k for k, v in metrics.items()
                  if v is not None and not isinstance(v, list)}
        assert set(JOINT_METRIC_KEYS) - listed == {"observer_error_max_rad"}
        assert not scalar & set(JOINT_METRIC_KEYS)
        for key, value in metrics.items():
            if key in ("wall_time_s", "engine", "solver"):
                continue
            if key in JOINT_METRIC_KEYS:
                stored = [row[f"{key}[{j}]"] for j in range(3)]
            else:
                stored = row[key]
            if value is None:
                assert np.all(pd.isna(stored)), key
            else:
                np.testing.assert_allclose(stored, value, rtol=1e-9,
                                           atol=1e-15, err_msg=key)


def test_a_diverging_point_is_recorded_not_fatal(tmp_path):
    table = synthetic_sweep(tmp_path)
    assert len(table) == 24
    diverged = table["stc_alpha"] > DIVERGING_ALPHA
    assert diverged.sum() == 8
    assert (table.loc[diverged, "status"] == "diverged").all()
    assert (table.loc[diverged, "reason"] == "synthetic divergence").all()
    assert (table.loc[~diverged, "status"] == "ok").all()
    # The run up to the stop still has its metrics.
    assert table.loc[diverged, "simulated_s"].max() < SYNTHETIC_HORIZON
    # Synthetic signals: a force error of amplitude 100 / beta N over whole
    # periods has RMS 100 / (beta sqrt 2).
    ok = table[~diverged]
    np.testing.assert_allclose(ok["force_error_rms_N_post"],
                               100 / ok["stc_beta"] / np.sqrt(2), rtol=2e-3)


def test_resume_after_sigkill_loses_and_repeats_nothing(tmp_path):
    out = tmp_path / "killed"
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_sweep import slow_synthetic_runner, SYNTHETIC_SPACE
        from test_sweep import SYNTHETIC_HORIZON
        from flexforce.analysis.sweep import run_sweep
        from flexforce.diagrams.scenario import default_scenario
        run_sweep(default_scenario(), SYNTHETIC_SPACE, {str(out)!r},
                  runner=slow_synthetic_runner, horizon=SYNTHETIC_HORIZON,
                  chunk_size=2, progress=False)
    """)
    process = subprocess.Popen([sys.executable, "-c", script])
    database = out / "sweep.sqlite"
    stored, deadline = 0, time.monotonic() + 120
    try:
        while stored < 6 and time.monotonic() < deadline:
            assert process.poll() is None, "the sweep ended before the kill"
            time.sleep(0.05)
            try:
                with sqlite3.connect(database) as db:
                    stored = db.execute("SELECT COUNT(*) FROM points") \
                        .fetchone()[0]
            except sqlite3.OperationalError:
                pass
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    assert process.returncode == -signal.SIGKILL
    with sqlite3.connect(database) as db:
        assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        kept = db.execute("SELECT COUNT(*) FROM points").fetchone()[0]
    assert 6 <= kept < 24
    summary = run_sweep(default_scenario(), SYNTHETIC_SPACE, out,
                        runner=synthetic_runner, horizon=SYNTHETIC_HORIZON,
                        chunk_size=2, resume=True, progress=False)
    assert (summary.stored_before, summary.ran) == (kept, 24 - kept)
    resumed = load_sweep(out)
    assert list(resumed.index) == list(range(24))
    fresh = synthetic_sweep(tmp_path / "fresh")
    pd.testing.assert_frame_equal(without_wall_time(resumed),
                                  without_wall_time(fresh))


def test_worker_processes_give_the_rows_of_a_local_run(tmp_path):
    local = synthetic_sweep(tmp_path / "local", chunk_size=5)
    workers = synthetic_sweep(tmp_path / "workers", chunk_size=5, workers=2)
    pd.testing.assert_frame_equal(without_wall_time(workers),
                                  without_wall_time(local))


def test_dask_gives_the_rows_of_a_local_run(tmp_path):
    distributed = pytest.importorskip("distributed")
    local = synthetic_sweep(tmp_path / "local", chunk_size=5)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2,
                                  processes=False,
                                  dashboard_address=None) as cluster:
        on_dask = synthetic_sweep(tmp_path / "dask", chunk_size=5,
                                  dask=cluster.scheduler_address)
    pd.testing.assert_frame_equal(without_wall_time(on_dask),
                                  without_wall_time(local))


# -- storage ---------------------------------------------------------------

def _without_root_overrides(command):
    """`command` run so that file permissions bind, or None if they cannot
    be made to (root without setpriv, or a setpriv this machine forbids)."""
    if os.geteuid() != 0:
        return command
    drop = ["setpriv", "--bounding-set=-dac_override,-dac_read_search",
            "--inh-caps=-dac_override,-dac_read_search"]
    if shutil.which("setpriv") is None or subprocess.run(
            drop + ["true"], capture_output=True).returncode != 0:
        return None
    return drop + command


def test_a_read_only_sweep_folder_can_be_read(tmp_path):
    folder = tmp_path / "sweep"
    synthetic_sweep(folder)
    script = ("import sys\n"
              "from flexforce.analysis.sweep_store import read_points\n"
              "columns, meta = read_points(sys.argv[1])\n"
              "print(len(columns['point']))\n")
    command = _without_root_overrides([sys.executable, "-c", script,
                                       str(folder)])
    if command is None:
        pytest.skip("file permissions do not bind for this user here")
    for path in (folder / "sweep.sqlite", folder / "sweep.lock", folder):
        path.chmod(0o555 if path.is_dir() else 0o444)
    try:
        done = subprocess.run(command, capture_output=True, text=True)
    finally:
        folder.chmod(0o755)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "24"


def test_bad_horizons_and_sampled_values_are_refused_before_the_store(
        tmp_path):
    # Refused before sweep.sqlite exists, so the corrected command runs.
    with pytest.raises(FlexforceError, match=r"horizon: 1e-05 s is not a "
                                             r"whole number of steps "
                                             r"solver.dt = 0.0001 s"):
        sweep(default_scenario(), ["stc_beta=40,60"], tmp_path,
              runner=synthetic_runner, horizon=1e-5, progress=False)
    # ref_direction is +1 or -1: the ends of -1:1 pass, the samples not.
    with pytest.raises(FlexforceError, match=r"--param ref_direction=-1:1: "
                                             r"ref_direction"):
        sweep(default_scenario(), Space(["ref_direction=-1:1"], samples=4),
              tmp_path, runner=synthetic_runner, horizon=SYNTHETIC_HORIZON,
              progress=False)
    assert not (tmp_path / "sweep.sqlite").exists()
    assert len(sweep(default_scenario(), ["ref_direction=-1,1"], tmp_path,
                     runner=synthetic_runner, horizon=SYNTHETIC_HORIZON,
                     progress=False)) == 2


def test_another_seed_is_named_as_what_differs(tmp_path):
    space = ["stc_beta=40:80", "stc_alpha=log:300:1200"]
    sweep(default_scenario(), Space(space, samples=3, seed=3), tmp_path,
          runner=synthetic_runner, horizon=SYNTHETIC_HORIZON, progress=False)
    with pytest.raises(FlexforceError, match=r"another space \(stc_beta=40:80"
                                             r" stc_alpha=log:300:1200; 3 lhs "
                                             r"samples, seed 3, hash \w+; "
                                             r"this one is stc_beta=40:80 "
                                             r"stc_alpha=log:300:1200; 3 lhs "
                                             r"samples, seed 4, hash"):
        sweep(default_scenario(), Space(space, samples=3, seed=4), tmp_path,
              runner=synthetic_runner, horizon=SYNTHETIC_HORIZON,
              resume=True, progress=False)


def test_a_folder_of_another_sweep_is_refused_unless_overwritten(tmp_path):
    synthetic_sweep(tmp_path)
    with pytest.raises(ValueError, match="already holds 24 of the 24 "
                                         "points of this sweep"):
        synthetic_sweep(tmp_path)
    assert len(synthetic_sweep(tmp_path, resume=True)) == 24
    with pytest.raises(ValueError, match="--resume and --overwrite"):
        synthetic_sweep(tmp_path, resume=True, overwrite=True)
    with pytest.raises(ValueError, match="another space"):
        sweep(default_scenario(), ["stc_beta=10:200:5"], tmp_path,
              runner=synthetic_runner, horizon=SYNTHETIC_HORIZON,
              resume=True, progress=False)
    with pytest.raises(ValueError, match=f"another scenario .*, horizon "
                                         f"{SYNTHETIC_HORIZON:g} s where "
                                         f"this one has 2.9 s"):
        sweep(default_scenario(), SYNTHETIC_SPACE, tmp_path,
              runner=synthetic_runner, horizon=2.9, resume=True,
              progress=False)
    table = sweep(default_scenario(), ["stc_beta=10:200:5"], tmp_path,
                  runner=synthetic_runner, horizon=SYNTHETIC_HORIZON,
                  overwrite=True, progress=False)
    assert list(table.columns[:2]) == ["stc_beta", "params"]
    assert len(table) == 5


def test_one_writer_per_folder(tmp_path):
    space = Space(["stc_beta=10,20"])
    first = SweepStore(tmp_path, default_scenario(), space)
    try:
        with pytest.raises(ValueError, match="another process is running"):
            SweepStore(tmp_path, default_scenario(), space, resume=True)
    finally:
        first.close()
    SweepStore(tmp_path, default_scenario(), space, resume=True).close()


def test_csv_export_holds_the_table(tmp_path):
    table = synthetic_sweep(tmp_path)
    path = write_csv(tmp_path)
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == len(table)
    assert list(rows[0]) == ["point", *table.columns]
    for row in rows:
        stored = table.loc[int(row["point"])]
        assert float(row["stc_beta"]) == stored["stc_beta"]
        assert row["status"] == stored["status"]
        value = row["force_error_rms_N_post"]
        if value == "":
            assert pd.isna(stored["force_error_rms_N_post"])
        else:
            assert float(value) == stored["force_error_rms_N_post"]


# -- analysis --------------------------------------------------------------

def test_expressions_evaluate_like_numpy_and_refuse_anything_else():
    rng = np.random.default_rng(3)
    columns = {"a": rng.random(20), "b[0]": rng.random(20),
               "b[1]": rng.random(20), "b[2]": rng.random(20)}
    columns["b[1]"][4] = np.nan
    joints = np.stack([columns[f"b[{j}]"] for j in range(3)])
    condition = parse_expression(
        "a < 0.5 and max(b) < 0.8 or not (mean(b) >= 0.3)", columns,
        "condition")
    expected = (columns["a"] < 0.5) & (np.max(joints, axis=0) < 0.8) | \
        ~(np.mean(joints, axis=0) >= 0.3)
    np.testing.assert_array_equal(condition(columns), expected)
    value = parse_expression("-a + 2 * b[2] / (1 + min(b))", columns,
                             "value")
    np.testing.assert_allclose(
        value(columns), -columns["a"] + 2 * columns["b[2]"]
        / (1 + np.min(joints, axis=0)))
    chained = parse_expression("0.2 < a <= 0.7", columns)(columns)
    np.testing.assert_array_equal(chained, (0.2 < columns["a"])
                                  & (columns["a"] <= 0.7))
    for text, message in [
            ("__import__('os').system('true')", "unexpected"),
            ("a.real < 1", "unexpected '.'"),
            ("b < 1", "one value per joint"),
            ("c < 1", r"unknown column 'c'; numeric columns: a, b \(at"),
            ("aa < 1", "unknown column 'aa'; did you mean a"),
            ("exec(a)", "unknown function 'exec'"),
            ("a and b[0] < 1", "joins conditions"),
            ("a <", "at the end")]:
        with pytest.raises(ValueError, match=message):
            parse_expression(text, columns)
    with pytest.raises(ValueError, match="needs a comparison"):
        parse_expression("a", columns, "condition")


def test_pareto_front_matches_its_definition():
    rng = np.random.default_rng(11)
    x = rng.integers(0, 8, 200).astype(float)
    y = rng.integers(0, 8, 200).astype(float)
    x[[3, 7]] = np.nan
    front = set(pareto_front(x, y).tolist())
    for i in range(len(x)):
        if not (np.isfinite(x[i]) and np.isfinite(y[i])):
            assert i not in front
            continue
        beaten = np.any((x <= x[i]) & (y <= y[i])
                        & ((x < x[i]) | (y < y[i])))
        assert (i in front) == (not beaten)


def test_report_finds_the_best_points_under_constraints(tmp_path,
                                                        monkeypatch, capsys):
    frame = synthetic_sweep(tmp_path)
    table = SweepTable(tmp_path)
    where = "force_error_rms_N_post < 0.6 and max(chattering_index) < 1e4"
    rows, score = best_points(table, where, "mean(chattering_index)", top=3)
    chatter = frame[[f"chattering_index[{j}]" for j in range(3)]]
    expected = frame[(frame["status"] == "ok")
                     & (frame["force_error_rms_N_post"] < 0.6)
                     & (chatter.max(axis=1) < 1e4)].copy()
    expected["score"] = chatter.loc[expected.index].mean(axis=1)
    expected = expected.sort_values("score", kind="stable")
    assert [table.raw["point"][i] for i in rows] == \
        list(expected.index[:3])
    np.testing.assert_allclose(score, expected["score"][:3])
    path = write_heatmap(table, "max(chattering_index)")
    assert path.read_bytes()[:4] == b"\x89PNG"
    path, front = write_pareto(table, "force_error_rms_N_post",
                               "max(chattering_index)")
    assert path.exists() and len(front) >= 1

    monkeypatch.setattr(cli, "_COMMAND_MODULES",
                        ("flexforce.analysis.cli_sweep",))
    assert cli.main(["sweep-report", str(tmp_path), "--csv", "--where",
                     where, "--minimise", "mean(chattering_index)"]) == 0
    printed = capsys.readouterr().out
    assert "points stored: 24 of 24: 16 ok, 0 unstable, 8 diverged" in printed
    assert len(expected) > 5
    assert (f"best 5 of {len(expected)} by smallest mean(chattering_index)"
            in printed)
    assert (tmp_path / "points.csv").exists()
    assert (tmp_path / "pareto.png").exists()
    # A plain filter counts every match, not the --top it lists.
    assert cli.main(["sweep-report", str(tmp_path), "--no-figures",
                     "--where", where, "--top", "2"]) == 0
    assert (f"2 of {len(expected)} points among the ok points with {where}:"
            in capsys.readouterr().out)
    assert cli.main(["sweep-report", str(tmp_path), "--no-figures",
                     "--heatmap", "convergence_s"]) == 2
    assert "--no-figures: cannot be combined with --heatmap" in \
        capsys.readouterr().err
    assert cli.main(["sweep-report", str(tmp_path), "--no-figures",
                     "--where", "max(chattering_index < 1"]) == 2


@pytest.mark.parametrize("option, text, named", [
    ("--where", "bogus < 1", "--where: 'bogus < 1': unknown column 'bogus'"),
    ("--minimise", "force_error_rms_N_post < 1", "--minimise: "),
    ("--heatmap", "bogus", "--heatmap: 'bogus': unknown column"),
    ("--heatmap", "force_error_rms_N_post:stc_beta:bogus",
     "--heatmap: 'bogus' is not a swept parameter"),
    ("--pareto", "force_error_rms_N_post:bogus",
     "--pareto: 'bogus': unknown column"),
    ("--pareto", "flex_max_rad", "--pareto flex_max_rad: expected X_METRIC"),
])
def test_report_errors_name_the_option_before_any_output(
        tmp_path, monkeypatch, capsys, option, text, named):
    synthetic_sweep(tmp_path)
    monkeypatch.setattr(cli, "_COMMAND_MODULES",
                        ("flexforce.analysis.cli_sweep",))
    assert cli.main(["sweep-report", str(tmp_path), option, text]) == 2
    printed = capsys.readouterr()
    assert printed.err.startswith(f"flexforce: error: {named}")
    assert printed.out == ""
    assert not list(tmp_path.glob("*.png"))


# -- error messages of a new user's mistakes -------------------------------

def test_an_unknown_key_is_reported_with_the_keys_that_sweep(
        tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli, "_COMMAND_MODULES",
                        ("flexforce.analysis.cli_sweep",))
    assert cli.main(["sweep", "--param", "foo_bar=1,2", "--out",
                     str(tmp_path / "a"), "--horizon", "0.1"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1
    message = lines[0]
    assert message.startswith("flexforce: error: --param foo_bar=1,2: "
                              "foo_bar is not a parameter of this "
                              "scenario. Keys ")
    assert "did you mean" not in message
    keys = PointBuilder(default_scenario()).sweepable()
    for key in keys:
        assert key in message
    # Grouped by prefix, each group once, numbers and choices alike.
    assert "; env: env_normal, env_rest_position, env_stiffness, " \
           "env_damping;" in message
    assert "; stc: stc_beta, stc_lambda, stc_alpha, " in message
    assert message.count("stc: ") == 1
    assert "stc_sign" in message and "ref_plane" in message
    # What a sweep refuses (robots, rules, flags) is not offered.
    for key in ("plant_robot", "fuzzy_rules", "ikm_right", "obs_saturate"):
        assert key not in message and key not in keys
    # A near miss keeps its hint, before the list.
    with pytest.raises(ValueError) as raised:
        run_sweep(default_scenario(), Space(["stc_beat=1,2"]),
                  tmp_path / "b", progress=False)
    assert str(raised.value).startswith(
        "--param stc_beat=1,2: stc_beat is not a parameter of this "
        "scenario; did you mean stc_beta? Keys ")
    assert "env_stiffness" in str(raised.value)
    assert "stc_alpha" in str(raised.value)
    # No new keys are accepted.
    for specs in (["beta=1,2"], ["stc=1,2"], ["controller_stc_beta=1,2"]):
        with pytest.raises(ValueError, match="is not a parameter"):
            run_sweep(default_scenario(), Space(specs), tmp_path / "c",
                      progress=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "c").exists()


class _FakeDaskClient:
    """A client whose scatter fails as distributed's does when a worker
    cannot unpickle the scenario (the worker's error comes back as a bare
    Exception holding its repr)."""

    def __init__(self, address, error):
        self.address = address
        self.error = error
        self.closed = False

    def scatter(self, data, broadcast=False):
        raise self.error

    def close(self):
        self.closed = True


def _remote_import_error():
    return Exception('ModuleNotFoundError("No module named \'flexforce\'")')


def test_dask_workers_without_flexforce_are_reported_in_one_line(
        tmp_path, monkeypatch, capsys):
    distributed = pytest.importorskip("distributed")
    clients = []

    def client(address):
        clients.append(_FakeDaskClient(address, _remote_import_error()))
        return clients[-1]

    monkeypatch.setattr(distributed, "Client", client)
    monkeypatch.setattr(cli, "_COMMAND_MODULES",
                        ("flexforce.analysis.cli_sweep",))
    monkeypatch.delenv("FLEXFORCE_DEBUG", raising=False)
    assert cli.main(["sweep", "--param", "stc_beta=60,80", "--horizon",
                     "0.02", "--out", str(tmp_path), "--quiet",
                     "--dask", "tcp://127.0.0.1:8786"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(
        "flexforce: error: the Dask workers at tcp://127.0.0.1:8786 cannot "
        "import flexforce (No module named 'flexforce'); install flexforce ")
    assert "environment of the scheduler and of the workers" in lines[0]
    assert [c.closed for c in clients] == [True]
    # The sweep is there, empty, to run again once the workers are fixed.
    assert load_sweep(tmp_path).empty


def test_dask_errors_other_than_imports_are_not_rewritten(tmp_path,
                                                          monkeypatch):
    distributed = pytest.importorskip("distributed")
    from flexforce.analysis.errors import FlexforceError
    boom = Exception("the scheduler is busy")
    with pytest.raises(Exception, match="the scheduler is busy") as raised:
        synthetic_sweep(tmp_path / "a",
                        dask=_FakeDaskClient("tcp://x:1", boom))
    assert raised.value is boom
    # A worker's own ImportError reaches the client as itself.
    with pytest.raises(FlexforceError, match=r"^the Dask workers at the "
                       r"client's scheduler cannot import numba \(No module "
                       r"named 'numba'\); install"):
        synthetic_sweep(tmp_path / "b", dask=_FakeDaskClient(
            "tcp://x:1", ModuleNotFoundError("No module named 'numba'",
                                             name="numba")))
    # A scheduler without workers.
    monkeypatch.setattr(distributed, "Client", lambda address: (
        _FakeDaskClient(address, ValueError("No valid workers found"))))
    with pytest.raises(FlexforceError, match="^the Dask scheduler at "
                       "tcp://x:1 has no workers; start them with: dask "
                       "worker tcp://x:1$"):
        synthetic_sweep(tmp_path / "c", dask="tcp://x:1")


class _MissingOnTheCluster:
    """A runner that unpickles only where a module `name` exists: on a Dask
    cluster, like flexforce's functions on a scheduler without flexforce."""

    def __init__(self, name):
        self.name = name

    def __reduce__(self):
        import importlib
        return importlib.import_module, (self.name,)


def test_a_dask_scheduler_that_cannot_unpickle_the_tasks_is_reported(
        tmp_path):
    distributed = pytest.importorskip("distributed")
    from flexforce.analysis.errors import FlexforceError
    runner = _MissingOnTheCluster("flexforce_is_not_installed_here")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1,
                                  processes=False,
                                  dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        with pytest.raises(FlexforceError) as raised:
            sweep(default_scenario(), SYNTHETIC_SPACE, tmp_path,
                  runner=runner, horizon=SYNTHETIC_HORIZON, progress=False,
                  dask=address)
    assert str(raised.value).startswith(
        f"the Dask scheduler at {address} cannot import "
        f"flexforce_is_not_installed_here (No module named "
        f"'flexforce_is_not_installed_here'); install flexforce ")


# -- diagrams of one's own -------------------------------------------------

def lowpass_diagram(scenario):
    """The paper's diagram with the example's low-pass force sensor."""
    return compiled_sensor.filtered_diagram(
        scenario, compiled_sensor.lowpass_force_sensor())


def slow_controller_diagram(scenario):
    """The paper's diagram with a controller that runs alpha = 300, not the
    scenario's 600."""
    from flexforce.blocks.super_twisting import super_twisting
    controller = super_twisting(scenario.block_params()["controller"],
                                alpha=300.0)
    return hybrid_force_position(scenario, replace={"controller": controller})


SEEN_PARAMS = []


def recording_runner(diagram, scenario, params, horizon=None):
    """The synthetic runner, keeping the params it gets in SEEN_PARAMS."""
    SEEN_PARAMS.extend(params)
    return synthetic_runner(diagram, scenario, params, horizon)


def _short(scenario, horizon):
    return scenario.replace(task=dataclasses.replace(
        scenario.task, horizon=horizon, settling_time=horizon / 2))


def test_a_sweep_of_a_block_of_ones_own_gives_the_batch_of_its_diagram(
        tmp_path):
    from flexforce.analysis.simulate import simulate_batch
    base = _short(default_scenario(), 0.02)
    taus = [1e-3, 1e-2]
    table = sweep(base, [f"lpf_time_constant={taus[0]:g},{taus[1]:g}"],
                  tmp_path, diagram=lowpass_diagram, progress=False)
    assert table.attrs["diagram"] == "test_sweep:lowpass_diagram"
    runs = simulate_batch(lowpass_diagram(base), base,
                          [{"lpf_time_constant": tau} for tau in taus])
    assert list(table["lpf_time_constant"]) == taus
    for point, run in enumerate(runs):
        row = table.loc[point]
        assert row["status"] == classify(run, base)[0]
        assert row["scenario_hash"] == base.digest()
        metrics = scenario_metrics(run, base)
        assert metrics["force_error_rms_N_pre"] is not None
        for key, value in metrics.items():
            if key in ("wall_time_s", "engine", "solver"):
                continue
            stored = [row[f"{key}[{j}]"] for j in range(3)] \
                if key in JOINT_METRIC_KEYS else row[key]
            if value is None:
                assert np.all(pd.isna(stored)), key
            else:
                np.testing.assert_array_equal(stored, value, err_msg=key)
    # The time constant changes the force the PI reads.
    assert table.loc[0, "force_error_rms_N_pre"] != \
        table.loc[1, "force_error_rms_N_pre"]


def test_a_block_of_ones_own_checks_the_swept_values_before_any_run(
        tmp_path):
    def runner(*args, **kwargs):
        raise AssertionError("a bad space reached the runner")
    with pytest.raises(FlexforceError, match=r"^--param lpf_time_constant="
                       r"-1,0.001: lpf_time_constant: must be > 0, got -1"):
        run_sweep(default_scenario(), Space(["lpf_time_constant=-1,0.001"]),
                  tmp_path, runner=runner, diagram=lowpass_diagram,
                  progress=False)
    with pytest.raises(FlexforceError, match="lpf_bias takes finite numbers"):
        run_sweep(default_scenario(), Space(["lpf_bias=0,x"]), tmp_path,
                  runner=runner, diagram=lowpass_diagram, progress=False)
    with pytest.raises(FlexforceError, match="lpf_bogus is not a parameter "
                       "of this scenario or of the blocks of test_sweep:"
                       "lowpass_diagram; did you mean lpf_bias"):
        run_sweep(default_scenario(), Space(["lpf_bogus=1,2"]), tmp_path,
                  runner=runner, diagram=lowpass_diagram, progress=False)
    # Without the diagram, the sensor's key is not there.
    with pytest.raises(FlexforceError, match="lpf_time_constant is not a "
                       "parameter of this scenario"):
        run_sweep(default_scenario(), Space(["lpf_time_constant=1e-3"]),
                  tmp_path, runner=runner, progress=False)
    assert not (tmp_path / "sweep.sqlite").exists()


def test_a_diagram_factory_must_be_a_module_level_function(tmp_path):
    def nested(scenario):
        return lowpass_diagram(scenario)
    factories = [(lambda scenario: lowpass_diagram(scenario), "<lambda>"),
                 (nested, "nested"),
                 (functools.partial(lowpass_diagram), "partial")]
    for factory, named in factories:
        with pytest.raises(FlexforceError, match=r"^diagram: .*is not a "
                                                 r"module-level function"
                           ) as raised:
            sweep(default_scenario(), ["lpf_time_constant=1e-3,2e-3"],
                  tmp_path, runner=synthetic_runner, diagram=factory,
                  progress=False)
        assert named in str(raised.value)
    with pytest.raises(FlexforceError, match="diagram: must be a function"):
        sweep(default_scenario(), ["stc_beta=40,60"], tmp_path,
              runner=synthetic_runner, diagram="lowpass_diagram",
              progress=False)
    assert not (tmp_path / "sweep.sqlite").exists()


def test_resume_with_another_diagram_factory_is_refused(tmp_path):
    options = dict(runner=synthetic_runner, horizon=SYNTHETIC_HORIZON,
                   progress=False)
    space = ["stc_beta=40,60,80"]
    local = sweep(default_scenario(), space, tmp_path / "local",
                  diagram=lowpass_diagram, **options)
    # Worker processes import the factory by name and give the same rows.
    workers = sweep(default_scenario(), space, tmp_path / "workers",
                    diagram=lowpass_diagram, workers=2, chunk_size=2,
                    **options)
    pd.testing.assert_frame_equal(without_wall_time(workers),
                                  without_wall_time(local))
    with pytest.raises(FlexforceError, match=r"holds a sweep of another "
                       r"diagram factory \(test_sweep:lowpass_diagram; this "
                       r"one is flexforce.diagrams.hybrid:"
                       r"hybrid_force_position\)"):
        sweep(default_scenario(), space, tmp_path / "local", resume=True,
              **options)
    with pytest.raises(FlexforceError, match="another diagram factory"):
        sweep(default_scenario(), space, tmp_path / "local", resume=True,
              diagram=slow_controller_diagram, **options)
    resumed = sweep(default_scenario(), space, tmp_path / "local",
                    resume=True, diagram=lowpass_diagram, **options)
    assert len(resumed) == 3
    # A sweep of the default diagram records it, and resumes without it.
    sweep(default_scenario(), space, tmp_path / "default",
          diagram=hybrid_force_position, **options)
    assert len(sweep(default_scenario(), space, tmp_path / "default",
                     resume=True, **options)) == 3


def test_a_replacement_block_gets_every_swept_value(tmp_path):
    # The controller runs alpha = 300; the scenario's 600 must reach it as a
    # param, and the keys of the scenario stay sweepable.
    SEEN_PARAMS.clear()
    sweep(default_scenario(), ["stc_alpha=300,600"], tmp_path,
          runner=recording_runner, horizon=SYNTHETIC_HORIZON,
          diagram=slow_controller_diagram, progress=False)
    assert [set(p) for p in SEEN_PARAMS] == [{"stc_alpha"}] * 2
    np.testing.assert_array_equal(SEEN_PARAMS[0]["stc_alpha"], [300] * 3)
    np.testing.assert_array_equal(SEEN_PARAMS[1]["stc_alpha"], [600] * 3)


def test_the_command_line_sweeps_a_diagram_of_ones_own(tmp_path, monkeypatch,
                                                       capsys):
    import flexforce.analysis.sweep as sweep_module
    monkeypatch.setattr(cli, "_COMMAND_MODULES",
                        ("flexforce.analysis.cli_sweep",))
    monkeypatch.setattr(sweep_module, "_default_runner",
                        lambda: recording_runner)
    monkeypatch.delenv("FLEXFORCE_DEBUG", raising=False)
    SEEN_PARAMS.clear()
    command = ["sweep", "--param", "lpf_time_constant=1e-3,2e-3",
               "--horizon", "0.02", "--out", str(tmp_path / "a"), "--quiet"]
    assert cli.main(command + ["--diagram", "test_sweep:lowpass_diagram"]) \
        == 0
    assert "2/2 points" in capsys.readouterr().out
    assert SEEN_PARAMS == [{"lpf_time_constant": 1e-3},
                           {"lpf_time_constant": 2e-3}]
    assert load_sweep(tmp_path / "a").attrs["diagram"] == \
        "test_sweep:lowpass_diagram"
    for diagram, message in [
            ("no_such_module:f", "--diagram no_such_module:f: cannot import "
             "no_such_module: ModuleNotFoundError: No module named "
             "'no_such_module' (is its folder on sys.path? set PYTHONPATH)"),
            ("test_sweep:SYNTHETIC_SPACE", "--diagram test_sweep:"
             "SYNTHETIC_SPACE: test_sweep.SYNTHETIC_SPACE is not callable "
             "(list); name a function diagram(scenario)"),
            ("test_sweep:no_such_function", "--diagram test_sweep:"
             "no_such_function: module test_sweep has no no_such_function"),
            ("test_sweep", "--diagram test_sweep: expected MODULE:FUNCTION, "
             "e.g. mysensors:lowpass_diagram")]:
        assert cli.main(command[:-3] + ["--out", str(tmp_path / "b"),
                                        "--diagram", diagram]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert lines == [f"flexforce: error: {message}"]
    assert not (tmp_path / "b").exists()


def physical_batch(diagram, scenario, params, horizon=None):
    """simulate_batch with the true values under the measured names, as
    the guide shows: the metrics of the wall's force, not the sensor's."""
    from flexforce.analysis.compare import physical_signals
    from flexforce.analysis.simulate import simulate_batch
    return [physical_signals(run) for run in
            simulate_batch(diagram, scenario, params, horizon=horizon)]


def test_a_runner_can_give_the_metrics_of_the_true_force(tmp_path):
    base = _short(default_scenario(), 0.02)
    table = sweep(base, ["lpf_bias=0,2"], tmp_path, diagram=lowpass_diagram,
                  runner=physical_batch, progress=False)
    runs = physical_batch(lowpass_diagram(base), base,
                          [{"lpf_bias": 0.0}, {"lpf_bias": 2.0}])
    for point, run in enumerate(runs):
        assert "F_measured" in run.signals
        assert table.loc[point, "force_error_rms_N_pre"] == \
            scenario_metrics(run, base)["force_error_rms_N_pre"]


def test_dask_runs_a_diagram_of_ones_own(tmp_path):
    distributed = pytest.importorskip("distributed")
    options = dict(runner=synthetic_runner, horizon=SYNTHETIC_HORIZON,
                   diagram=lowpass_diagram, progress=False)
    local = sweep(default_scenario(), ["lpf_time_constant=1e-3"],
                  tmp_path / "local", **options)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1,
                                  processes=False,
                                  dashboard_address=None) as cluster:
        on_dask = sweep(default_scenario(), ["lpf_time_constant=1e-3"],
                        tmp_path / "dask", dask=cluster.scheduler_address,
                        **options)
    pd.testing.assert_frame_equal(without_wall_time(on_dask),
                                  without_wall_time(local))
