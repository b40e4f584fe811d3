"""Compare the fuzzy super-twisting controller with classical baselines.

Runs the paper's task with the fuzzy super-twisting controller, the plain
sign, a boundary layer, classical SMC, a motor PD and a controller that
ignores the joints' flexibility, ideal and with the controller sampled at
1 kHz, and writes the table of metrics, torque plots and spectra, and a
summary of which of the paper's claims hold.

    python examples/compare_controllers.py                  # 6 s per run
    python examples/compare_controllers.py --horizon 0.05   # a smoke run

A horizon below 0.5 s runs only fstsmc and stsmc-bl, ideal. Bad input (a
horizon that is not a finite number > 0 or not a whole number of engine
steps of 1e-4 s, an output folder that cannot be written) is reported in
one line with exit status 2.
"""

import argparse

from flexforce.analysis.cli import positive_float
from flexforce.analysis.compare import compare
from flexforce.diagrams.scenario import default_scenario


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=positive_float, default=None,
                        help="simulated time of each run, s, > 0 (default: "
                             "the scenario's 6 s)")
    parser.add_argument("--out", default="flexforce-out/compare",
                        help="output folder (default: %(default)s)")
    args = parser.parse_args(argv)
    controllers = ("fstsmc", "stsmc", "stsmc-bl", "smc", "pd", "rigid")
    conditions = ("ideal", "digital-1khz")
    if args.horizon is not None and args.horizon < 0.5:
        controllers, conditions = ("fstsmc", "stsmc-bl"), ("ideal",)
    try:
        compare(default_scenario(), controllers, conditions, args.out,
                horizon=args.horizon)
    except ValueError as error:
        # compare() checks its input (a horizon off the engine's step, for
        # one) before any run.
        parser.error(str(error))
    except OSError as error:
        # An --out that is a file, or a folder that cannot be written.
        where = error.filename if error.filename is not None else args.out
        parser.error(f"--out: {where}: {error.strerror or error}")
    print(f"wrote the comparison to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
