"""The compiled engine against python-control, per simulated second.

Run by hand::

    python benchmarks/bench_engine.py [--case paper|test] [--horizon 6]
        [--pc-horizon 0.05] [--batch 256] [--batch-horizon 0.2]
        [--batch-rounds 3] [--first-launches 4]

On one diagram it measures, from one run:

* over the first ``--pc-horizon`` seconds of the task, python-control's
  ``input_output_response`` with each of RK45, LSODA, BDF and Radau
  (rtol 1e-6, atol 1e-8, max_step 1e-3, the scenario's settings), with
  its right-hand-side count and its largest difference in q from the
  engine, against one engine run (RK4, dt = 1e-4) over the same window;
* over the first ``--batch-horizon`` seconds, a batch of ``--batch``
  members with different parameters, per member, on one thread and on
  all cores, against eight of its members run alone (the mean), in
  ``--batch-rounds`` rounds with the ratios taken within each round and
  their median;
* the whole run of ``--horizon`` seconds (the task's length by default),
  and the engine's cost per evaluation against the sum of the blocks' own
  kernel times along it (what a hand-fused right-hand side would cost);
* the one-off compilation, uncached (fresh engine and numba cache
  directories, so every kernel compiles) and cached (a new process that
  loads it), each in a subprocess timed from launch, and ``flexforce
  run`` timed from launch to the start of its simulation,
  ``--first-launches`` times with empty caches (4 by default: one such
  launch varies by a few seconds with the machine's load) with the helper
  processes that compile kernels meanwhile and as many times without
  them (in pairs, each of the two going first in turn), and four times
  each with the caches filled (where the helper, started at launch,
  only competes for the CPU until the prepared run stops it) and four
  times with the diagram's machine code cached but its prepared run
  removed (:mod:`flexforce.analysis.run_cache`: the run builds the
  diagram, as a changed scenario's first run does). The
  compilations use the command line's LLVM level (NUMBA_OPT=1 unless
  set).

Comparisons are made over the same window because the cost per simulated
second changes along the task.

``--case paper`` is the paper's diagram (``hybrid_force_position`` of
the default scenario), started as ``simulate`` starts it: compiled first,
then its initial state evaluated through the engine, so that the
uncached compilation is timed along the path that users take;
``--case test`` is the diagram of ``tests/test_engine.py`` (a joint PID
pressing the arm against the wall). Wall times are taken as they come:
other load on the machine inflates them, so the load average is printed
with them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import control as ct
import numpy as np
from numba import config as numba_config, njit

from flexforce.analysis.engine import compile_diagram
from flexforce.analysis.engine.helpers import default_helpers
from flexforce.analysis.run_cache import record_path
from flexforce.diagrams.scenario import default_scenario

SOLVERS = ("RK45", "LSODA", "BDF", "Radau")
TESTS = Path(__file__).resolve().parent.parent / "tests"


@dataclasses.dataclass
class Case:
    """A diagram to benchmark: its start and how a batch varies it."""

    name: str
    diagram: object
    x0: np.ndarray
    vary: callable          # member index, batch size -> flat params dict
    task_horizon: float     # the length of the task, s
    compiled: object = None  # its CompiledDiagram, if the start needed one


def test_case():
    """The PID-against-the-wall diagram of tests/test_engine.py."""
    sys.path.insert(0, str(TESTS))
    from test_engine import pid_wall_diagram, pid_wall_start
    diagram = pid_wall_diagram()
    return Case("test (joint PID pressing the wall)", diagram,
                pid_wall_start(diagram),
                lambda m, n: {"pid_kp": 2500.0 + 1000.0 * m / max(n - 1, 1)},
                task_horizon=1.0)


def paper_case():
    """The paper's diagram, started as `simulate` starts it.

    The diagram is compiled first (helper processes compile kernels and
    then the initial state's loops), and the initial state is evaluated
    through the compiled engine.
    """
    from flexforce.analysis.simulate import (compile_for_task,
                                             engine_outputs, initial_state)
    from flexforce.diagrams.hybrid import hybrid_force_position
    scenario = default_scenario()
    diagram = hybrid_force_position(scenario)
    compiled = compile_for_task(diagram, announce=False)
    x0 = initial_state(diagram, scenario, outputs=engine_outputs(compiled))
    return Case("paper (hybrid force/position, 6-s task)", diagram, x0,
                lambda m, n: {"stc_alpha": 540.0 + 120.0 * m / max(n - 1, 1)},
                task_horizon=6.0, compiled=compiled)


def load_case(name):
    return paper_case() if name == "paper" else test_case()


# --------------------------------------------------------------------------

@njit
def _repeat(kernel, count, t, x, u, p):
    # The inputs move a little each call, so that the compiler cannot hoist
    # the kernel's work out of the loop.
    total = 0.0
    for i in range(count):
        wobble = 1e-12 * (i % 2)
        if x.size:
            x[0] += wobble
        if u.size:
            u[0] += wobble
        total += kernel(t + wobble, x, u, p)[0]
    return total


def kernel_floor(diagram, times, states):
    """CPU seconds per evaluation of each block's kernels, averaged over the
    (t, x) samples, called from compiled code with the inputs that
    python-control routes to them there."""
    diagram._update_params({})
    per_block = {block.name: 0.0 for block in diagram.syslist}
    for t, state in zip(times, states):
        inputs, _ = diagram._compute_static_io(t, state,
                                               np.zeros(diagram.ninputs))
        for i, block in enumerate(diagram.syslist):
            x = state[diagram.state_offset[i]:
                      diagram.state_offset[i] + block.nstates].copy()
            u = inputs[diagram.input_offset[i]:
                       diagram.input_offset[i] + block.ninputs].copy()
            p = block.block_params.updated(
                {**block.params, **diagram.params}).pack()
            kernels = [block.output_kernel] + (
                [block.update_kernel] if block.nstates else [])
            for kernel in kernels:
                _repeat(kernel, 1, t, x, u, p)
                count = 2000
                start = time.process_time()
                _repeat(kernel, count, t, x, u, p)
                per_block[block.name] += ((time.process_time() - start)
                                          / count / len(times))
    return per_block


def timed(function, *args, **kwargs):
    """function(*args, **kwargs), its wall and its CPU seconds."""
    wall, cpu = time.perf_counter(), time.process_time()
    value = function(*args, **kwargs)
    return value, time.perf_counter() - wall, time.process_time() - cpu


def python_control_run(case, horizon, method, reference):
    """Wall and CPU time, evaluations and q difference from `reference`."""
    diagram = case.diagram
    count = {"n": 0}
    rhs = diagram._rhs

    def counted(t, x, u):
        count["n"] += 1
        return rhs(t, x, u)

    diagram._rhs = counted
    grid = reference.time[reference.time <= horizon + 1e-12]
    wall, cpu = time.perf_counter(), time.process_time()
    try:
        response = ct.input_output_response(
            diagram, grid, 0.0, case.x0, solve_ivp_method=method,
            solve_ivp_kwargs=dict(rtol=1e-6, atol=1e-8, max_step=1e-3))
    finally:
        del diagram._rhs
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    rows = [case.diagram.output_labels.index(f"q[{i}]") for i in range(3)]
    error = np.abs(response.outputs[rows].T
                   - reference.outputs[0][:grid.size, rows]).max()
    return dict(wall=wall, cpu=cpu, evaluations=count["n"], q_error=error)


def rhs_time_python_control(diagram, x0, repeats=200):
    diagram._update_params({})
    u = np.zeros(diagram.ninputs)
    diagram._rhs(0.0, x0, u)
    start = time.process_time()
    for _ in range(repeats):
        diagram._rhs(0.0, x0, u)
    return (time.process_time() - start) / repeats


def child_compile(case_name):
    """In a fresh process: build, compile, start; timed by the parent."""
    case = load_case(case_name)
    compiled = case.compiled or compile_diagram(case.diagram, announce=False)
    print(json.dumps(dict(compile_time=compiled.compile_time,
                          from_cache=compiled.from_cache)))


def fresh_caches(directory):
    """Environment whose engine and numba caches live under `directory`,
    with the command line's LLVM level (NUMBA_OPT=1 unless set)."""
    env = dict(os.environ, FLEXFORCE_CACHE_DIR=str(directory),
               NUMBA_CACHE_DIR=str(Path(directory) / "numba"))
    env.setdefault("NUMBA_OPT", "1")
    return env


def compile_in_subprocess(case_name, env):
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, __file__, "--child-compile", case_name],
        capture_output=True, text=True, check=True, env=env)
    report = json.loads(done.stdout.strip().splitlines()[-1])
    report["launch_to_ready"] = time.perf_counter() - start
    return report


def run_launch(env, out_dir):
    """Seconds from launching ``flexforce run`` to its simulation's start.

    The run is 1 ms of the task; its own report of the simulation's wall
    time is taken off the moment that report arrives.
    """
    command = [str(Path(sys.executable).with_name("flexforce")), "run",
               "--horizon", "0.001", "--out", str(out_dir)]
    start = time.perf_counter()
    child = subprocess.Popen(command, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True, env=env)
    launch = None
    for line in child.stderr:
        if line.strip().startswith("simulated"):
            simulated = float(line.split(" in ")[1].split()[0])
            launch = time.perf_counter() - start - simulated
    if child.wait() != 0 or launch is None:
        raise RuntimeError(f"{' '.join(command)} failed")
    return launch


# --------------------------------------------------------------------------

def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--case", choices=("paper", "test"), default="paper")
    parser.add_argument("--horizon", type=float, default=None,
                        help="engine run, s (default: the task's length)")
    parser.add_argument("--pc-horizon", type=float, default=0.05,
                        help="python-control runs, s")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--batch-horizon", type=float, default=0.2)
    parser.add_argument("--batch-rounds", type=int, default=3,
                        help="rounds of single runs and batches")
    parser.add_argument("--first-launches", type=int, default=4,
                        help="flexforce run launches with empty caches, "
                             "each with and without the compile helpers")
    parser.add_argument("--child-compile", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.first_launches < 0:
        parser.error(f"--first-launches: must be >= 0, got "
                     f"{args.first_launches}")
    if args.batch_rounds < 1:
        parser.error(f"--batch-rounds: must be >= 1, got "
                     f"{args.batch_rounds}")
    if args.child_compile:
        child_compile(args.child_compile)
        return

    case = load_case(args.case)
    horizon = args.horizon or case.task_horizon
    print(f"diagram: {case.name}: {len(case.diagram.syslist)} blocks, "
          f"{case.diagram.nstates} states; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")

    with tempfile.TemporaryDirectory() as fresh:
        env = fresh_caches(fresh)
        uncached = compile_in_subprocess(args.case, env)
        cached = compile_in_subprocess(args.case, env)
        # `flexforce run` runs the paper's task and keeps its prepared run.
        run_launch(env, Path(fresh) / "run")
        record = record_path(default_scenario(), fresh)
        # With and without the helper, which a cached launch stops once
        # it has found the run prepared, in turn; then without the
        # prepared run (a changed scenario of the same diagram), which
        # builds the diagram and finds its machine code cached.
        launches = {"default": [], "0": [], "unprepared": []}
        for _ in range(4):
            for kind in launches:
                launch_env = dict(env, FLEXFORCE_COMPILE_HELPERS="0") \
                    if kind == "0" else env
                if kind == "unprepared":
                    record.unlink()
                launches[kind].append(
                    run_launch(launch_env, Path(fresh) / "run"))
    first_launches = {"default": [], "0": []}
    for launch in range(args.first_launches):
        # In turn first and second, as the machine's speed drifts.
        order = ["default", "0"] if launch % 2 == 0 else ["0", "default"]
        for helpers in order:
            times = first_launches[helpers]
            with tempfile.TemporaryDirectory() as fresh:
                env = fresh_caches(fresh)
                if helpers != "default":
                    env["FLEXFORCE_COMPILE_HELPERS"] = helpers
                times.append(run_launch(env, Path(fresh) / "run"))
    compiled = case.compiled or compile_diagram(case.diagram)

    simulate = compiled.simulate
    # Each comparison is over the same window of the task: the cost per
    # simulated second changes along it (the fuzzy sign costs more once
    # sliding than at the start).
    window, window_wall, window_cpu = timed(simulate, args.pc_horizon,
                                            x0=case.x0, log_every=10)
    runs = {}
    for method in SOLVERS:
        try:
            runs[method] = python_control_run(case, args.pc_horizon, method,
                                              window)
        except Exception as error:      # a solver that fails is reported
            print(f"  python-control {method} failed: {error}")
    engine = (window_wall / args.pc_horizon, window_cpu / args.pc_horizon)
    rates = {m: (r["wall"] / args.pc_horizon, r["cpu"] / args.pc_horizon)
             for m, r in runs.items()}
    best = min(rates, key=lambda m: rates[m][1])
    print(f"\nfirst {args.pc_horizon:g} s of the task, seconds per simulated "
          f"second (wall | CPU of this process)")
    print(f"  {'':<26}{'wall':>9}{'CPU':>9}{'evals/sim-s':>13}"
          f"{'max|dq| rad':>13}{'CPU / engine':>14}")
    for method, (wall, cpu) in rates.items():
        run = runs[method]
        print(f"  {'python-control ' + method:<26}{wall:>9.2f}{cpu:>9.2f}"
              f"{run['evaluations'] / args.pc_horizon:>13.0f}"
              f"{run['q_error']:>13.1e}{cpu / engine[1]:>13.0f}x")
    print(f"  {'engine, one run':<26}{engine[0]:>9.3f}{engine[1]:>9.3f}"
          f"{window.rhs_evaluations[0] / args.pc_horizon:>13.0f}"
          f"{'':>13}{1:>13.0f}x")
    print(f"  python-control's best ({best}) / engine: "
          f"{rates[best][1] / engine[1]:.0f}x CPU, "
          f"{rates[best][0] / engine[0]:.0f}x wall   (target >= 50x)")

    members = [case.vary(m, args.batch) for m in range(args.batch)]
    options = dict(x0=case.x0, log_every=10, log_states=False)
    # The baseline is the batch's own members run alone, spread over its
    # parameter range (a member's cost depends on its parameters). The
    # machine's speed drifts by more than the ratios measured, so each
    # round runs half of them before its batches and half after, each
    # half after an untimed run (the batch's members run warm), and the
    # ratios are taken within a round.
    baseline = members[::max(args.batch // 8, 1)]
    threads = numba_config.NUMBA_NUM_THREADS

    def run_alone(group):
        simulate(args.batch_horizon, params=group[0], **options)
        return [timed(simulate, args.batch_horizon, params=p, **options)
                for p in group]

    print(f"\nfirst {args.batch_horizon:g} s, batch of {args.batch} "
          f"(varied parameters) against its members run alone (mean of "
          f"{len(baseline)}), per member, wall (CPU); {args.batch_rounds} "
          f"rounds")
    print(f"  {'round':<7}{'one run, s':>18}{'1 thread, s':>18}"
          f"{f'{threads} threads, s':>18}{'1 thread / one':>16}"
          f"{f'{threads} threads / one':>18}{'speed-up':>10}")
    ratios = []
    for number in range(args.batch_rounds):
        single_runs = run_alone(baseline[::2])
        _, serial_wall, serial_cpu = timed(
            simulate, args.batch_horizon, params=members, threads=1,
            **options)
        batch, batch_wall, batch_cpu = timed(
            simulate, args.batch_horizon, params=members, threads=threads,
            **options)
        single_runs += run_alone(baseline[1::2])
        one_wall = np.mean([wall for _, wall, _ in single_runs])
        one_cpu = np.mean([cpu for _, _, cpu in single_runs])
        serial_wall, serial_cpu, batch_wall, batch_cpu = (
            value / args.batch for value in
            (serial_wall, serial_cpu, batch_wall, batch_cpu))
        ratios.append((serial_wall / one_wall, batch_wall / one_wall))
        stopped = sum(s != "finished" for s in batch.status)
        print(f"  {number + 1:<7}{one_wall:>9.4f} ({one_cpu:.4f})"
              f"{serial_wall:>9.4f} ({serial_cpu:.4f})"
              f"{batch_wall:>9.4f} ({batch_cpu:.4f})"
              f"{serial_wall / one_wall:>9.2f} ({serial_cpu / one_cpu:.2f})"
              f"{batch_wall / one_wall:>11.2f} ({batch_cpu / one_cpu:.2f})"
              f"{serial_wall / batch_wall:>10.2f}"
              + (f"   {stopped} stopped" if stopped else ""))
    serial_ratio, batch_ratio = np.median(ratios, axis=0)
    print(f"  median: a member on 1 thread {serial_ratio:.2f} of one run, on "
          f"{threads} threads {batch_ratio:.2f}   (target <= 0.25; "
          f"{os.cpu_count()} cores shared with the load)")

    single, single_wall, single_cpu = timed(simulate, horizon, x0=case.x0,
                                            log_every=10)
    evaluations = single.rhs_evaluations[0]
    print(f"\nthe whole run of {horizon:g} s: {single_wall:.2f} s wall, "
          f"{single_cpu:.2f} s CPU, {evaluations} evaluations "
          f"({single.status[0]})   (target < 5 s for the 6-s task)")
    samples = np.linspace(0, single.time.size - 1, 7).astype(int)
    floor = kernel_floor(case.diagram, single.time[samples],
                         single.states[0][samples])
    floor_eval = sum(floor.values())
    pc_eval = rhs_time_python_control(case.diagram, case.x0)
    engine_eval = single_cpu / evaluations
    print("cost of one right-hand-side evaluation, CPU microseconds "
          "(kernels: mean over 7 states of the run)")
    print(f"  python-control _rhs at x0 (sweep, Python calls): "
          f"{pc_eval * 1e6:8.1f}")
    print(f"  engine (fused, compiled, with RK4, logging):     "
          f"{engine_eval * 1e6:8.1f}")
    print(f"  sum of the blocks' kernels (the floor):          "
          f"{floor_eval * 1e6:8.1f}")
    print("    " + ", ".join(f"{k} {v * 1e6:.1f}" for k, v in floor.items()))
    if compiled.cycles:
        print(f"    (the engine evaluates the cycles {compiled.cycles} "
              f"twice or more per evaluation)")

    print("\ncompilation (subprocesses, timed from launch)")
    print(f"  uncached: {uncached['compile_time']:.1f} s compiling, "
          f"{uncached['launch_to_ready']:.1f} s from launch (target < 30 s)")
    print(f"  cached:   {cached['compile_time']:.2f} s loading "
          f"(from cache: {cached['from_cache']}), "
          f"{cached['launch_to_ready']:.1f} s from launch")
    print("  `flexforce run`, launch to the simulation's start, with empty "
          "caches (every kernel compiling; target < 30 s):")
    with_helpers, alone = first_launches["default"], first_launches["0"]
    if with_helpers:
        print(f"    with helper processes ({default_helpers()}): "
              f"{', '.join(f'{t:.1f}' for t in with_helpers)} s")
        print(f"    without (FLEXFORCE_COMPILE_HELPERS=0): "
              f"{', '.join(f'{t:.1f}' for t in alone)} s")
        print(f"    with / without: "
              f"{np.mean(with_helpers) / np.mean(alone):.2f} (means)")
    else:
        print("    not measured (--first-launches 0)")
    print(f"  the same, cached (target < 3 s): with the helper "
          f"{', '.join(f'{t:.2f}' for t in launches['default'])} s, "
          f"without {', '.join(f'{t:.2f}' for t in launches['0'])} s; "
          f"with / without "
          f"{np.mean(launches['default']) / np.mean(launches['0']):.2f}")
    unprepared = np.mean(launches["unprepared"])
    print(f"    the run not prepared (the diagram built, its machine code "
          f"cached): "
          f"{', '.join(f'{t:.2f}' for t in launches['unprepared'])} s; "
          f"prepared / not {np.mean(launches['default']) / unprepared:.2f}")


if __name__ == "__main__":
    main()
