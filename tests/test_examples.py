"""Every script in examples/ runs with a short horizon and writes its files.

The examples run as a user runs them, each in its own process, two at a
time (the machine's cores), with ``--horizon`` short and ``--out`` in a
temporary folder.
"""

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = sorted((Path(__file__).resolve().parent.parent / "examples")
                  .glob("*.py"))
HORIZON = 0.02

# Files each known example must write; any other example must write
# something to its --out folder.
EXPECTED_FILES = {
    "reproduce_paper": ("metrics.json", "report.md", "signals.npz",
                        "fig12_force.png"),
    "custom_block": ("metrics.json", "signals.npz", "diagram.dot"),
    "compiled_sensor": ("metrics.json", "signals.npz", "lowpass.json"),
}


def _run(example, out_dir, cwd):
    return subprocess.run(
        [sys.executable, str(example), "--horizon", str(HORIZON),
         "--out", str(out_dir)], cwd=cwd, capture_output=True, text=True,
        timeout=600)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Example stem -> (CompletedProcess, out folder), run in parallel."""
    root = tmp_path_factory.mktemp("examples")
    outs = {example.stem: root / example.stem for example in EXAMPLES}
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {example.stem: pool.submit(_run, example,
                                             outs[example.stem], root)
                   for example in EXAMPLES}
        return {stem: (future.result(), outs[stem])
                for stem, future in futures.items()}


def test_the_examples_are_there():
    assert {"reproduce_paper", "custom_block", "compiled_sensor"} <= {
        e.stem for e in EXAMPLES}


@pytest.mark.parametrize("stem", [example.stem for example in EXAMPLES])
def test_example_runs_and_writes_its_files(runs, stem):
    completed, out_dir = runs[stem]
    assert completed.returncode == 0, (
        f"{stem} exited {completed.returncode}:\n{completed.stderr[-3000:]}")
    for name in EXPECTED_FILES.get(stem, ()):
        assert (out_dir / name).is_file(), f"{stem} did not write {name}"
    assert any(out_dir.iterdir()), f"{stem} wrote nothing to {out_dir}"


@pytest.mark.parametrize("stem", sorted(set(EXPECTED_FILES) & {
    example.stem for example in EXAMPLES}))
def test_simulating_examples_cover_the_short_horizon(runs, stem):
    completed, out_dir = runs[stem]
    assert completed.returncode == 0
    metrics = json.loads((out_dir / "metrics.json").read_text())
    assert metrics["simulated_s"] == pytest.approx(HORIZON)
    with np.load(out_dir / "signals.npz") as signals:
        assert signals["t"][-1] == pytest.approx(HORIZON)
        # The run starts touching the wall (F = 0) and presses into it
        # without losing the contact.
        assert signals["F"][0] == pytest.approx(0.0, abs=1e-9)
        assert np.all(signals["F"][1:] > 0.0)
        assert np.all(np.diff(signals["F"][:20]) > 0.0)


def test_custom_block_diagram_shows_the_swapped_blocks(runs):
    completed, out_dir = runs["custom_block"]
    assert completed.returncode == 0
    dot = (out_dir / "diagram.dot").read_text()
    assert '"theta_sensor" [label="theta_sensor\\nNonlinearIOSystem' in dot
    assert '"controller" [label="controller\\nNonlinearIOSystem' in dot
    assert '"plant" -> "theta_sensor" [label="theta_raw[0..2]"]' in dot


def _first_order_response(time, signal, time_constant):
    """The exact response of ``T y' = u - y``, y(0) = 0, to `signal`
    taken as linear between its samples."""
    step = np.diff(time)
    decay = np.exp(-step / time_constant)
    ramp = 1.0 - (time_constant / step) * (1.0 - decay)
    response = np.zeros_like(signal)
    for k in range(len(signal) - 1):
        response[k + 1] = (decay[k] * response[k]
                           + (1.0 - decay[k]) * signal[k]
                           + ramp[k] * (signal[k + 1] - signal[k]))
    return response


def test_compiled_sensor_is_a_first_order_lag_of_the_true_force(runs):
    completed, out_dir = runs["compiled_sensor"]
    assert completed.returncode == 0, completed.stderr[-3000:]
    summary = json.loads((out_dir / "lowpass.json").read_text())
    time_constant = summary["run"]["lpf_time_constant"]
    bias = summary["run"]["lpf_bias"]
    with np.load(out_dir / "signals.npz") as signals:
        time, true, measured = (signals["t"], signals["F"],
                                signals["F_measured"])
    # The metrics' F is the wall's (physical_signals), the filtered one
    # F_measured: the filter lags visibly behind the rising force ...
    lag = np.max(np.abs(measured - true))
    assert lag > 1.0
    # ... by exactly its first-order response to the logged true force.
    expected = _first_order_response(time, true, time_constant) + bias
    assert np.max(np.abs(measured - expected)) < 1e-3 * lag
    # The batch: every member ran, the lag grows with the time constant,
    # and the member with the single run's time constant is that run.
    batch = sorted(summary["batch"], key=lambda row: row["lpf_time_constant"])
    assert [row["status"] for row in batch] == ["ok"] * len(batch)
    lags = [row["lag_N"] for row in batch]
    assert len(lags) == 3 and lags[0] < lags[1] < lags[2]
    same = [row for row in batch
            if row["lpf_time_constant"] == time_constant]
    assert len(same) == 1 and same[0]["lag_N"] == pytest.approx(lag,
                                                                 rel=1e-9)
