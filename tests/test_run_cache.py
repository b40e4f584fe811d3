"""Prepared runs kept between runs of a scenario (analysis.run_cache)."""

import dataclasses
import errno
import json
import os
import pathlib
import pickle
import subprocess
import sys
import textwrap
import time
import types

import numpy as np
import pytest

from flexforce.analysis import run_cache
from flexforce.analysis.engine import run_compiled
from flexforce.analysis.run import run_scenario
from flexforce.analysis.simulate import (compile_for_task, engine_outputs,
                                         initial_state)
from flexforce.diagrams.hybrid import hybrid_force_position
from flexforce.diagrams.scenario import default_scenario

# Its own gains, so that its record is this file's alone; the diagram, and
# so its machine code, is the paper's.
SCENARIO = default_scenario().replace(
    name="run-cache", stc=dataclasses.replace(default_scenario().stc,
                                              alpha=310.0))


@pytest.fixture(scope="module")
def prepared():
    diagram = hybrid_force_position(SCENARIO)
    compiled = compile_for_task(diagram)
    return compiled, initial_state(diagram, SCENARIO, None,
                                   engine_outputs(compiled))


def test_the_key_covers_the_scenario_and_the_code_but_not_the_horizon(
        monkeypatch):
    key = run_cache.run_key(SCENARIO)
    longer = SCENARIO.replace(task=dataclasses.replace(SCENARIO.task,
                                                       horizon=0.5))
    assert run_cache.run_key(longer) == key
    stiffer = SCENARIO.replace(stc=dataclasses.replace(SCENARIO.stc,
                                                       beta=41.0))
    assert run_cache.run_key(stiffer) != key
    monkeypatch.setattr(run_cache, "_source_digest", lambda: "edited")
    assert run_cache.run_key(SCENARIO) != key


def test_a_repeated_run_reuses_the_prepared_run(tmp_path):
    lines = []
    first, _ = run_scenario(SCENARIO, tmp_path / "first", horizon=0.01,
                            log=lines.append, reuse=False, progress=False)
    assert any(line.startswith("building the diagram") for line in lines)
    assert run_cache.record_path(SCENARIO).is_file()
    lines.clear()
    # A longer horizon: the same record, and the same first 0.01 s.
    again, _ = run_scenario(SCENARIO, tmp_path / "again", horizon=0.02,
                            log=lines.append, progress=False)
    assert lines[0].startswith("reusing the compiled diagram")
    assert not any(line.startswith("building") for line in lines)
    rows = len(first.time)
    assert np.array_equal(again.time[:rows], first.time)
    for name, values in first.signals.items():
        assert np.array_equal(again.signals[name][:rows], values), name


def test_a_new_process_simulates_a_stored_run_without_python_control(
        prepared, tmp_path):
    compiled, initial = prepared
    run_cache.store(SCENARIO, compiled, initial)
    here = run_compiled(compiled, SCENARIO, horizon=0.01, initial=initial)
    (tmp_path / "scenario.toml").write_text(SCENARIO.to_toml())
    script = textwrap.dedent(f"""
        import json, sys
        from flexforce.analysis.run import run_scenario
        from flexforce.diagrams.scenario import load_scenario
        seen = []
        def log(line):
            seen.append([line, "control" in sys.modules])
        scenario = load_scenario({str(tmp_path / "scenario.toml")!r})
        result, _ = run_scenario(scenario, {str(tmp_path / "there")!r},
                                 horizon=0.01, progress=False, log=log)
        print(json.dumps({{"log": seen,
                          "F": result.signals["F"].tolist()}}))
    """)
    output = subprocess.run([sys.executable, "-c", script],
                            capture_output=True, text=True, check=True)
    report = json.loads(output.stdout)
    lines = dict(report["log"])
    assert any(line.startswith("reusing") for line in lines)
    [simulating] = [line for line in lines if line.startswith("simulating")]
    assert lines[simulating] is False, "python-control imported before " \
        "the simulation"
    assert np.array_equal(report["F"], here.signals["F"])


def test_a_compiled_diagram_pickles_without_python_control(prepared):
    compiled, initial = prepared
    copy = pickle.loads(pickle.dumps(compiled))
    assert copy.system is None and compiled.system is not None
    assert copy.name == compiled.name
    ours = compiled.simulate(0.005, x0=initial, params={"stc_alpha": 300.0})
    theirs = copy.simulate(0.005, x0=initial, params={"stc_alpha": 300.0})
    assert np.array_equal(theirs.outputs, ours.outputs)
    assert np.array_equal(theirs.states, ours.states)
    with pytest.raises(ValueError, match="unknown key 'stc_alfa'"):
        copy.simulate(0.005, x0=initial, params={"stc_alfa": 300.0})


def test_unusable_records_are_misses(prepared, tmp_path):
    compiled, initial = prepared
    assert run_cache.load(SCENARIO, tmp_path) is None
    path = run_cache.store(SCENARIO, compiled, initial, tmp_path)
    loaded, start = run_cache.load(SCENARIO, tmp_path)
    assert np.array_equal(start, initial) and loaded.from_cache
    path.write_bytes(path.read_bytes()[:100])
    assert run_cache.load(SCENARIO, tmp_path) is None
    # Its machine code cleared from the engine's cache.
    cleared = pickle.loads(pickle.dumps(compiled))
    cleared._module_file = str(tmp_path / "diagram_0123456789abcdef0123.py")
    run_cache.store(SCENARIO, cleared, initial, tmp_path)
    assert run_cache.load(SCENARIO, tmp_path) is None


def test_only_the_most_recently_used_records_are_kept(monkeypatch,
                                                      tmp_path):
    monkeypatch.setattr(run_cache, "KEPT_RECORDS", 2)
    scenarios = [SCENARIO.replace(name=f"kept-{k}") for k in range(3)]
    for when, scenario in zip((1000.0, 2000.0), scenarios):
        path = run_cache.store(scenario, types.SimpleNamespace(), None,
                               tmp_path)
        os.utime(path, (when, when))
    assert run_cache.load(scenarios[0], tmp_path) is not None  # used now
    run_cache.store(scenarios[2], types.SimpleNamespace(), None, tmp_path)
    assert len(list((tmp_path / "runs").glob("*.pickle"))) == 2
    assert run_cache.load(scenarios[1], tmp_path) is None
    assert run_cache.load(scenarios[0], tmp_path) is not None
    assert run_cache.load(scenarios[2], tmp_path) is not None


def test_a_record_that_cannot_be_written_is_skipped_with_a_warning(
        monkeypatch, tmp_path, capsys):
    runs = tmp_path / "runs"
    replace = os.replace

    def denied(source, target):
        if pathlib.Path(target).parent.name == "runs":
            raise PermissionError(errno.EACCES, "Permission denied",
                                  str(target))
        return replace(source, target)

    monkeypatch.setattr(os, "replace", denied)
    assert run_cache.store(SCENARIO, types.SimpleNamespace(), None,
                           tmp_path) is None
    warning = capsys.readouterr().err
    assert f"cannot keep the prepared run in {runs}" in warning
    assert "FLEXFORCE_CACHE_DIR" in warning
    assert list(runs.iterdir()) == []                # no partial file left
    assert run_cache.load(SCENARIO, tmp_path) is None
    # A run in the default cache goes on without its record.
    result, _ = run_scenario(SCENARIO, tmp_path / "out", horizon=0.01,
                             log=lambda line: None, reuse=False,
                             progress=False)
    assert result.ok
    assert "cannot keep the prepared run" in capsys.readouterr().err


def test_partial_files_of_crashed_writers_are_removed(tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    crashed, writing = runs / "crashed.123.tmp", runs / "writing.456.tmp"
    for partial in (crashed, writing):
        partial.write_bytes(b"part of a record")
    hours_ago = time.time() - 2 * 3600.0
    os.utime(crashed, (hours_ago, hours_ago))
    run_cache.store(SCENARIO, types.SimpleNamespace(), None, tmp_path)
    assert not crashed.exists() and writing.exists()


def test_an_altered_record_is_a_miss_and_is_rebuilt(prepared, tmp_path):
    compiled, initial = prepared
    path = run_cache.store(SCENARIO, compiled, initial, tmp_path)
    data = bytearray(path.read_bytes())
    # One bit of the initial state: the record would still unpickle.
    at = data.find(np.ascontiguousarray(initial).tobytes())
    assert at > 0
    data[at] ^= 1
    path.write_bytes(data)
    assert run_cache.load(SCENARIO, tmp_path) is None
    run_cache.store(SCENARIO, compiled, initial, tmp_path)
    _, start = run_cache.load(SCENARIO, tmp_path)
    assert np.array_equal(start, initial)
