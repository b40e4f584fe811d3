"""The kernels compiled by helper processes on a diagram's first use."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import parallel_kernels
from flexforce.analysis.engine import parallel
from flexforce.analysis.engine.parallel import SIGNATURE

TESTS = Path(__file__).parent

# Run in a new process with its own numba cache, so that nothing is
# compiled or cached before. The first kernel waits, before it compiles,
# until the helper has claimed every other one, which makes the helper's
# share deterministic: all kernels but the first. With "prefetch" the
# helper then compiles `doubled`, which this process calls once the
# helper has exited.
SCRIPT = textwrap.dedent("""
    import glob, importlib.util, json, os, sys, tempfile, time, warnings
    import numpy as np
    import parallel_kernels as pk
    from flexforce.analysis.engine import parallel

    spec = importlib.util.spec_from_file_location(
        "flexforce_test_unlisted", sys.argv[1])
    unlisted = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = unlisted
    spec.loader.exec_module(unlisted)
    kernels = [pk.shifted, pk.scaled, pk.summed, pk.squared,
               pk.reversed_state, pk.accumulated]
    if sys.argv[2] == "unlisted":
        kernels.append(unlisted.unlisted)
    compile_first = kernels[0].compile

    def wait_for_helper(signature):
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            claims = glob.glob(os.path.join(tempfile.gettempdir(),
                                            "flexforce-claims-*", "[0-9]"))
            if len(claims) == len(kernels) - 1:
                break
            time.sleep(0.05)
        return compile_first(signature)

    kernels[0].compile = wait_for_helper
    prefetch = [(pk.doubled, "(float64[::1],)")] \\
        if sys.argv[2] == "prefetch" else []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        by_helpers = parallel.compile_kernels(kernels, helpers=1,
                                              prefetch=prefetch)
    running = [p for processes, _ in parallel._BACKGROUND for p in processes]
    for process in running:
        process.wait(timeout=120)
    x, u, p = np.array([1.0, 2.0, 4.0]), np.array([0.5, 0.25, 0.125]), \\
        np.array([3.0])
    doubled = pk.doubled(x).tolist()
    parallel._reap()
    print(json.dumps({
        "by_helpers": by_helpers,
        "still_running": len(running),
        "doubled": doubled,
        "doubled_from_cache": sum(pk.doubled.stats.cache_hits.values()),
        "compiled": [k.signatures == [parallel.SIGNATURE] for k in kernels],
        "from_cache": [sum(k.stats.cache_hits.values()) for k in kernels],
        "agree": [bool(np.array_equal(k(0.5, x, u, p),
                                      k.py_func(0.5, x, u, p)))
                  for k in kernels],
        "claims_left": glob.glob(os.path.join(tempfile.gettempdir(),
                                              "flexforce-claims-*")),
        "warnings": [str(w.message) for w in caught]}))
""")

UNLISTED = textwrap.dedent("""
    from numba import njit

    @njit(cache=True)
    def unlisted(t, x, u, params):
        return x - u
""")


def run_script(tmp_path, mode):
    module = tmp_path / "unlisted.py"
    module.write_text(UNLISTED)
    temporary = tmp_path / "tmp"
    temporary.mkdir()
    environment = dict(
        os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"),
        TMPDIR=str(temporary),
        PYTHONPATH=os.pathsep.join([str(TESTS), *sys.path]))
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(module), mode],
                          env=environment, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_helper_compiles_the_kernels_this_process_then_loads(tmp_path):
    report = run_script(tmp_path, "importable")
    assert report["by_helpers"] == 5
    assert report["still_running"] == 0
    assert report["doubled_from_cache"] == 0
    assert all(report["compiled"])
    assert report["from_cache"] == [0, 1, 1, 1, 1, 1]
    assert all(report["agree"])
    assert report["claims_left"] == []
    assert report["warnings"] == []


def test_helper_compiles_the_prefetch_without_this_process_waiting(
        tmp_path):
    report = run_script(tmp_path, "prefetch")
    assert report["by_helpers"] == 5
    assert report["still_running"] == 1
    assert report["doubled"] == [2.0, 4.0, 8.0]
    assert report["doubled_from_cache"] == 1
    assert all(report["compiled"]) and all(report["agree"])
    assert report["claims_left"] == []
    assert report["warnings"] == []


def test_a_failing_helper_leaves_its_kernel_to_this_process(tmp_path):
    report = run_script(tmp_path, "unlisted")
    assert report["by_helpers"] == 6
    assert all(report["compiled"]) and all(report["agree"])
    # Compiled here: the helper could not import it.
    assert report["from_cache"][-1] == 0
    [warning] = report["warnings"]
    assert "flexforce_test_unlisted:unlisted" in warning
    assert "ModuleNotFoundError" in warning


def test_helper_skips_claimed_and_reports_failures(tmp_path):
    claims = str(tmp_path)
    Path(claims, "1").write_text("main")
    references = ["parallel_kernels:squared", "parallel_kernels:summed",
                  "no_such_module_here:kernel", ""]
    status = parallel.helper(claims, "2", *references)
    assert status == 0
    assert parallel_kernels.squared.signatures == [SIGNATURE]
    assert parallel_kernels.summed.signatures == []
    assert sorted(os.listdir(claims)) == ["0", "0.done", "1", "2", "2.done"]
    assert Path(claims, "0").read_text() == "helper"
    assert Path(claims, "0.done").read_text() == ""
    assert Path(claims, "2.done").read_text().startswith(
        "no_such_module_here:kernel: ModuleNotFoundError")


def test_without_helpers_everything_compiles_here():
    kernels = [parallel_kernels.accumulated, parallel_kernels.accumulated]
    assert parallel.compile_kernels(kernels, helpers=0) == 0
    assert parallel_kernels.accumulated.signatures == [SIGNATURE]
    x = np.array([1.0, 2.0])
    assert np.array_equal(parallel_kernels.accumulated(0.0, x, x, x),
                          [1.0, 3.0])


def test_negative_helpers_are_refused():
    with pytest.raises(ValueError, match="helpers: -1 must be 0 or more"):
        parallel.compile_kernels([parallel_kernels.scaled], helpers=-1)


def test_default_helpers_leave_this_process_a_cpu(monkeypatch):
    monkeypatch.delenv("FLEXFORCE_COMPILE_HELPERS", raising=False)
    for cpus, expected in [(1, 0), (2, 1), (3, 2), (16, parallel.MAX_HELPERS)]:
        monkeypatch.setattr(parallel, "_cpus", lambda: cpus)
        assert parallel.default_helpers() == expected


def test_helpers_from_the_environment(monkeypatch):
    monkeypatch.setattr(parallel, "_cpus", lambda: 8)
    monkeypatch.setenv("FLEXFORCE_COMPILE_HELPERS", "0")
    assert parallel.default_helpers() == 0
    monkeypatch.setenv("FLEXFORCE_COMPILE_HELPERS", " 5 ")
    assert parallel.default_helpers() == 5
    monkeypatch.setenv("FLEXFORCE_COMPILE_HELPERS", "-1")
    with pytest.raises(ValueError, match="FLEXFORCE_COMPILE_HELPERS: '-1'"):
        parallel.default_helpers()
