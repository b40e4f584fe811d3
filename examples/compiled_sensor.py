"""A compiled block of your own: a first-order low-pass force sensor.

The wall's normal force passes through a low-pass filter before the force
PI sees it::

    tau_f F_filtered' = F_true - F_filtered,    F = F_filtered + bias

The block is a :class:`~flexforce.blocks.system.KernelSystem`, so the
compiled engine runs it: its parameters are a frozen ``BlockParams``
dataclass (keys ``lpf_time_constant`` and ``lpf_bias``), its equations two
numba kernels defined at module level in this file. It plugs in by
renaming the wall's output ``F`` to ``F_true`` and publishing ``F``
itself. This example

1. simulates the paper's diagram with the filter (time constant 3 ms)
   through the compiled engine and writes its signals and metrics to
   ``--out``, with the true force under ``F`` and the filtered one under
   ``F_measured`` (``physical_signals``);
2. runs a batch of three time constants (1, 3 and 10 ms) with
   ``simulate_batch``, one flat params dict per member, and prints for
   each how far the filtered force lags the true one and the force error
   that the metrics see (the true force's), writing them to
   ``lowpass.json``.

    python examples/compiled_sensor.py                       # 2 s
    python examples/compiled_sensor.py --horizon 0.02 --out flexforce-out/lpf

The first run compiles the diagram (20 to 40 s); numba caches the
machine code, so a repeated run starts in seconds. A ``--horizon`` shorter
than twice the settling time (1 s) lowers it to half the horizon, so that
the steady-state metrics measure the run's second half.
"""

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import ClassVar

import numpy as np
from numba import njit

from flexforce.analysis.compare import physical_signals
from flexforce.analysis.errors import SimulationDiverged
from flexforce.analysis.run import scenario_metrics
from flexforce.analysis.simulate import simulate, simulate_batch
from flexforce.blocks.environment import wall
from flexforce.blocks.params import BlockParams, Layout, as_vector
from flexforce.diagrams.hybrid import hybrid_force_position
from flexforce.diagrams.scenario import default_scenario

TIME_CONSTANT = 3e-3
"""Time constant of the single run, s."""

BATCH_TIME_CONSTANTS = (1e-3, 3e-3, 1e-2)
"""Time constants of the batch, s."""


@dataclasses.dataclass(frozen=True)
class LowPassParams(BlockParams):
    """Parameters of the low-pass force sensor (keys ``lpf_*``).

    Parameters
    ----------
    time_constant : float
        The filter's time constant tau_f, s, > 0.
    bias : float
        Offset added to the filtered force, N.
    """

    prefix: ClassVar[str] = "lpf_"
    layout: ClassVar[Layout] = Layout(("time_constant", 1), ("bias", 1))

    time_constant: float = TIME_CONSTANT
    bias: float = 0.0

    def __post_init__(self):
        # Validated on every change (params= and each batch member too):
        # a bad value fails with its key, "lpf_time_constant: must be > 0".
        object.__setattr__(self, "time_constant", float(as_vector(
            self.key("time_constant"), self.time_constant, 1,
            positive=True)[0]))
        object.__setattr__(self, "bias", float(as_vector(
            self.key("bias"), self.bias, 1)[0]))


# Offsets in the packed vector, constants to the compiled kernels.
_TAU, _BIAS = (LowPassParams.layout.start[name]
               for name in ("time_constant", "bias"))


@njit(cache=True)
def lowpass_update(t, x, u, p):
    """State derivative: ``(F_true - F_filtered) / tau_f``."""
    dx = np.empty(1)
    dx[0] = (u[0] - x[0]) / p[_TAU]
    return dx


@njit(cache=True)
def lowpass_output(t, x, u, p):
    """Output ``F = F_filtered + bias``: the state only, no feedthrough."""
    y = np.empty(1)
    y[0] = x[0] + p[_BIAS]
    return y


def lowpass_force_sensor(params=None, name="force_lpf", **overrides):
    """Create the low-pass force sensor.

    Parameters
    ----------
    params : LowPassParams, optional
    name : str, optional
    **overrides
        Fields of :class:`LowPassParams`, e.g. ``time_constant=1e-3``.

    Returns
    -------
    KernelSystem
        Input ``F_true``, output ``F``, state ``F_filtered`` (0 at the
        task's start, when the force is 0).
    """
    params = LowPassParams.replaced(params, **overrides)
    from flexforce.blocks.system import KernelSystem
    return KernelSystem(params, update=lowpass_update, output=lowpass_output,
                        inputs=["F_true"], outputs=["F"],
                        states=["F_filtered"], name=name, feedthrough=False)


def filtered_diagram(scenario, sensor):
    """The paper's diagram with `sensor` between the wall and the force PI.

    The wall's ``F`` becomes ``F_true``; the sensor reads it and publishes
    ``F``, which the force PI reads. The wall's force vector ``f`` (the
    plant's and the observer's input) stays true.
    """
    contact = wall(scenario.block_params()["wall"])
    contact.update_names(outputs=["F_true" if label == "F" else label
                                  for label in contact.output_labels])
    return hybrid_force_position(scenario, replace={"wall": contact},
                                 add=[sensor], name="lowpass_force_sensor")


def force_lag(result):
    """Largest ``|F_measured - F_true|``, N, of a physical_signals result."""
    signals = result.signals
    return float(np.max(np.abs(signals["F_measured"] - signals["F"])))


def _shown(row, kind):
    value = row[f"force_error_{kind}_N_pre"]
    return "None" if value is None else f"{value:.4f} N"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=float, default=2.0,
                        help="simulated time, s (default 2, until the "
                             "payload arrives)")
    parser.add_argument("--bias", type=float, default=0.0,
                        help="the sensor's bias, N (default 0)")
    parser.add_argument("--out", default="flexforce-out/compiled_sensor",
                        help="output folder")
    args = parser.parse_args(argv)
    out = Path(args.out)
    scenario = default_scenario().shortened(args.horizon)
    sensor = lowpass_force_sensor(time_constant=TIME_CONSTANT,
                                  bias=args.bias)
    diagram = filtered_diagram(scenario, sensor)

    print(f"simulating {args.horizon:g} s with the compiled engine "
          f"(time constant {TIME_CONSTANT * 1e3:g} ms)")
    try:
        result = simulate(diagram, scenario, progress=True)
    except SimulationDiverged as error:
        print(f"{error}", file=sys.stderr)
        return 1
    # The metrics read "F": here the sensor's output, so give them the
    # wall's F_true under that name (the filtered force -> F_measured).
    physical = physical_signals(result)
    metrics = scenario_metrics(physical, scenario)
    physical.save(out, metrics)
    print(f"  largest |F_measured - F_true| {force_lag(physical):.3f} N")

    # A batch: one flat params dict per member, each its own time constant
    # (the bias stays the sensor's own, args.bias).
    members = [{"lpf_time_constant": tau} for tau in BATCH_TIME_CONSTANTS]
    print(f"a batch of {len(members)} time constants; the metrics read the "
          f"true force")
    print("  tau_f (ms)  status  largest |F_measured - F_true| (N)  "
          "force_error_rms_N_pre  force_error_max_N_pre")
    rows = []
    for member, run in zip(members, simulate_batch(diagram, scenario,
                                                   members)):
        row = dict(member, status=run.meta["status"])
        if run.meta["status"] == "ok":
            physical = physical_signals(run)
            measured = scenario_metrics(physical, scenario)
            row.update(lag_N=force_lag(physical),
                       force_error_rms_N_pre=measured["force_error_rms_N_pre"],
                       force_error_max_N_pre=measured["force_error_max_N_pre"])
            print(f"  {member['lpf_time_constant'] * 1e3:10g}  ok      "
                  f"{row['lag_N']:33.3f}  {_shown(row, 'rms'):>21}  "
                  f"{_shown(row, 'max'):>21}")
        else:
            row["reason"] = run.meta["reason"]
            print(f"  {member['lpf_time_constant'] * 1e3:10g}  "
                  f"{row['status']}: {row['reason']}")
        rows.append(row)
    with open(out / "lowpass.json", "w") as handle:
        json.dump({"run": {"lpf_time_constant": TIME_CONSTANT,
                           "lpf_bias": args.bias},
                   "batch": rows}, handle, indent=2)
        handle.write("\n")
    print(f"signals, metrics.json and lowpass.json in {out}")
    return 0 if all(row["status"] == "ok" for row in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
