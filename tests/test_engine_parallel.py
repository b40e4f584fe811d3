"""The kernels compiled by helper processes on a diagram's first use."""

import io
import itertools
import json
import os
import subprocess
import sys
import textwrap
import time
import types
from pathlib import Path

import numba
import numpy as np
import pytest

import parallel_kernels
from flexforce.analysis.engine import helpers, parallel
from flexforce.analysis.engine.parallel import SIGNATURE

TESTS = Path(__file__).parent

# Run in a new process with its own numba cache, so that nothing is
# compiled or cached before. The first kernel this process compiles waits
# until the helper has claimed every other one, which makes the helper's
# share deterministic: all kernels but that one. With "prefetch" the
# helper then compiles `doubled`, which this process calls once the
# helper has exited.
SCRIPT = textwrap.dedent("""
    import glob, importlib.util, json, os, sys, tempfile, warnings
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
    pk.compile_after_the_helper_claims(kernels)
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


def run_in_new_process(tmp_path, script, *arguments):
    """Run `script` in a new interpreter with its own numba cache and
    temporary directory; what it prints, read as JSON."""
    temporary = tmp_path / "tmp"
    temporary.mkdir(exist_ok=True)
    environment = dict(
        os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"),
        TMPDIR=str(temporary),
        PYTHONPATH=os.pathsep.join([str(TESTS), *sys.path]))
    done = subprocess.run([sys.executable, "-c", script, *arguments],
                          env=environment, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def run_script(tmp_path, mode):
    module = tmp_path / "unlisted.py"
    module.write_text(UNLISTED)
    return run_in_new_process(tmp_path, SCRIPT, str(module), mode)


def test_helper_compiles_the_kernels_this_process_then_loads(tmp_path):
    report = run_script(tmp_path, "importable")
    assert report["by_helpers"] == 5
    assert report["still_running"] == 0
    assert report["doubled_from_cache"] == 0
    assert all(report["compiled"])
    assert sorted(report["from_cache"]) == [0, 1, 1, 1, 1, 1]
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
    status = parallel.helper(claims, [2, 3, 0, 1], references)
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
    for cpus, expected in [(1, 0), (2, 1), (3, 2), (16, helpers.MAX_HELPERS)]:
        monkeypatch.setattr(helpers, "_cpus", lambda: cpus)
        assert helpers.default_helpers() == expected


def test_helpers_from_the_environment(monkeypatch):
    monkeypatch.setattr(helpers, "_cpus", lambda: 8)
    monkeypatch.setenv("FLEXFORCE_COMPILE_HELPERS", "0")
    assert helpers.default_helpers() == 0
    monkeypatch.setenv("FLEXFORCE_COMPILE_HELPERS", " 5 ")
    assert helpers.default_helpers() == 5
    monkeypatch.setenv("FLEXFORCE_COMPILE_HELPERS", "-1")
    with pytest.raises(ValueError, match="FLEXFORCE_COMPILE_HELPERS: '-1'"):
        helpers.default_helpers()


# --------------------------------------------------------------------------
# Work orders
# --------------------------------------------------------------------------

ORDERED = [parallel_kernels.modelled, parallel_kernels.shifted,
           parallel_kernels.modelled_twice, parallel_kernels.scaled,
           parallel_kernels.summed, parallel_kernels.reversed_state]


def objective(kernels, groups, delays):
    """The end of the last process's work and the total, from the
    estimated compile times of each process's functions."""
    memo, ends = {}, []
    for delay, group in zip(delays, groups):
        functions = {}
        for index in group:
            functions.update(parallel._closure(kernels[index], memo))
        ends.append(delay + sum(functions.values()))
    return max(ends), sum(ends)


def test_callees_are_the_jitted_globals_nested_functions_included():
    pk = parallel_kernels
    assert parallel.callees(pk.modelled) == [pk._model]
    assert parallel.callees(pk.modelled_twice) == [pk._model]
    assert parallel.callees(pk.shifted) == []


@pytest.mark.parametrize("delays", [[0.0, 0.0], [0.0, 0.5]])
def test_two_way_orders_are_the_best_of_every_split(delays):
    orders = parallel.work_orders(ORDERED, 2, delays=delays)
    assert sorted(orders[0] + orders[1]) == list(range(len(ORDERED)))
    best = min(objective(ORDERED, [
        [i for i, w in enumerate(split) if w == worker] for worker in (0, 1)],
        delays) for split in itertools.product((0, 1), repeat=len(ORDERED)))
    assert objective(ORDERED, orders, delays) == pytest.approx(best)
    # The two kernels of the shared model go to one process.
    assert {0, 2} <= set(orders[0]) or {0, 2} <= set(orders[1])
    for order in orders:
        sizes = [objective(ORDERED, [[i]], [0.0])[0] for i in order]
        assert sizes == sorted(sizes, reverse=True)


def test_pinned_kernels_stay_here_and_a_late_helper_gets_none():
    orders = parallel.work_orders(ORDERED, 2, pinned={1})
    assert 1 in orders[0]
    assert parallel.work_orders(ORDERED, 2, delays=[0.0, 1e3])[1] == []


def test_orders_for_more_processes_are_improved_until_no_move_helps():
    delays = [0.0, 0.2, 0.2]
    orders = parallel.work_orders(ORDERED, 3, pinned={3}, delays=delays)
    assert sorted(sum(orders, [])) == list(range(len(ORDERED)))
    assert 3 in orders[0]
    reached = objective(ORDERED, orders, delays)
    for index in set(range(len(ORDERED))) - {3}:
        owner = next(w for w, order in enumerate(orders) if index in order)
        for target in set(range(3)) - {owner}:
            moved = [[i for i in order if i != index] for order in orders]
            moved[target].append(index)
            assert objective(ORDERED, moved, delays) >= reached


def test_a_process_takes_its_own_kernels_then_the_others_from_the_end():
    assert parallel._sequence([[0, 1], [2, 3], [4]], 1) == [2, 3, 1, 0, 4]


# --------------------------------------------------------------------------
# Helpers started ahead
# --------------------------------------------------------------------------

AHEAD = textwrap.dedent("""
    import json, os, sys, time
    import numpy as np
    import parallel_kernels as pk
    from flexforce.analysis.engine import helpers, parallel

    started = helpers.start_helpers(prefetch=["parallel_kernels:PREFETCH"],
                                    imports=["parallel_kernels"], helpers=1)
    process, claims = helpers._WAITING[0][:2]
    helpers.wait_for_prefetch()
    report = {"started": started,
              "prefetched": os.path.exists(os.path.join(claims,
                                                        "prefetched")),
              "doubled": pk.doubled(np.array([1.0, 2.0])).tolist(),
              "doubled_from_cache": sum(pk.doubled.stats.cache_hits.values())}
    if sys.argv[1] == "compile":
        deadline = time.monotonic() + 120
        while not os.path.exists(os.path.join(claims, "ready-0")) \\
                and time.monotonic() < deadline:
            time.sleep(0.05)
        kernels = [pk.shifted, pk.scaled, pk.summed, pk.squared]
        pk.compile_after_the_helper_claims(kernels)
        spawned = []
        start_helper = parallel.start_helper
        parallel.start_helper = lambda *a: spawned.append(a) or \
            start_helper(*a)
        report["by_helpers"] = parallel.compile_kernels(kernels, helpers=1)
        report["spawned"] = len(spawned)
        report["waiting"] = len(helpers._WAITING)
        report["claims_left"] = os.path.exists(claims)
    else:
        process.stdin.close()    # no work: the helper ends
        report["helper_status"] = process.wait(timeout=120)
        report["imported"] = os.path.exists(os.path.join(claims, "ready-0"))
    print(json.dumps(report))
""")


def test_a_helper_started_ahead_prefetches_then_takes_its_share(tmp_path):
    report = run_in_new_process(tmp_path, AHEAD, "compile")
    assert report["started"] == 1
    assert report["prefetched"]
    assert report["doubled"] == [2.0, 4.0]
    assert report["doubled_from_cache"] == 1
    # That helper did its share: compile_kernels started none.
    assert report["by_helpers"] == 3 and report["spawned"] == 0
    assert report["waiting"] == 0
    assert not report["claims_left"]


def test_a_cached_prefetch_skips_the_helpers_imports(tmp_path):
    first = run_in_new_process(tmp_path, AHEAD, "probe")
    assert first["prefetched"] and first["imported"]
    assert first["doubled_from_cache"] == 1
    again = run_in_new_process(tmp_path, AHEAD, "probe")
    assert again["prefetched"] and not again["imported"]
    assert again["helper_status"] == 0


def test_stopping_started_helpers_kills_them_and_cleans_up(monkeypatch):
    with helpers.started_helpers(1):
        [(process, claims, _, _)] = helpers._WAITING
        assert os.path.isdir(claims)
    assert helpers._WAITING == []
    assert process.poll() is not None
    assert not os.path.exists(claims)
    assert helpers.start_helpers(helpers=0) == 0 and helpers._WAITING == []
    # Without a prefetch there is nothing to wait for: no polling.
    def polled(seconds):
        raise AssertionError("wait_for_prefetch polled")

    monkeypatch.setattr(helpers, "time", types.SimpleNamespace(
        monotonic=time.monotonic, sleep=polled))
    with helpers.started_helpers(1):
        helpers.wait_for_prefetch()
        [(process, claims, _, _)] = helpers._WAITING
        assert process.poll() is None
        assert not os.path.exists(os.path.join(claims, "prefetched"))
    with pytest.raises(ValueError, match="helpers: -1 must be 0 or more"):
        helpers.start_helpers(helpers=-1)


def test_helper_main_prefetches_marks_and_ends_without_work(tmp_path,
                                                            monkeypatch):
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    setup = json.dumps({"prefetch": ["parallel_kernels:PREFETCH",
                                     "no_such_module_here:TABLE"],
                        "imports": ["no_such_module_here"]})
    assert helpers.helper_main(str(tmp_path), "0", setup) == 0
    assert sorted(os.listdir(tmp_path)) == ["prefetched", "ready-0"]
    assert parallel_kernels.doubled.signatures == [
        (numba.types.float64[::1],)]


POSE_CHECK = textwrap.dedent("""
    import json
    from numba.core import sigutils
    from flexforce.blocks.robot import POSE_FUNCTIONS
    from flexforce.diagrams.hybrid import hybrid_force_position
    from flexforce.diagrams.scenario import default_scenario

    hybrid_force_position(default_scenario())
    print(json.dumps({
        name: function.signatures == [
            tuple(sigutils.normalize_signature(signature)[0])]
        for name, (function, signature) in POSE_FUNCTIONS.items()}))
""")


def test_the_pose_functions_are_what_building_the_diagram_compiles(
        tmp_path):
    """flexforce run's helper compiles them while the command imports, so
    their table must hold the signatures the IKM's path check needs."""
    assert run_in_new_process(tmp_path, POSE_CHECK) == {
        "inverse_kinematics": True, "wrist_jacobian": True}
