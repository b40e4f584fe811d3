"""Sweep the super-twisting gains lambda and alpha over a small grid.

Each point is a run of the paper's task through the batched compiled
engine; the results go to an SQLite file, and the report draws a heatmap of
the force error before the payload arrives (``force_error_rms_N_pre``) and
lists the best points by the in-plane tracking error.

    python examples/gain_sweep.py                     # 3 x 3 points, 6 s each
    python examples/gain_sweep.py --horizon 0.05      # a smoke run

A ``--horizon`` also lowers the settling time to half of it when it is
shorter, so that a short run's steady-state metrics measure its second half
instead of staying empty.
"""

import argparse
from pathlib import Path

from flexforce.analysis.sweep import sweep
from flexforce.analysis.sweep_report import (SweepTable, best_points,
                                             format_rows, write_heatmap)
from flexforce.diagrams.scenario import default_scenario


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=float, default=None,
                        help="simulated time of each point, s")
    parser.add_argument("--out", default="flexforce-out/gain_sweep")
    args = parser.parse_args(argv)

    scenario = default_scenario()
    if args.horizon is not None:
        scenario = scenario.shortened(args.horizon)
    table = sweep(scenario,
                  ["stc_lambda=20:80:3", "stc_alpha=log:300:1200:3"],
                  out_dir=args.out, overwrite=True)
    columns = ["stc_lambda", "stc_alpha", "status",
               "force_error_rms_N_pre", "position_error_rms_m"]
    print(table[columns].to_string(index=False))
    stored = SweepTable(Path(args.out))
    print("wrote", write_heatmap(stored, "force_error_rms_N_pre"))
    rows, errors = best_points(stored, where="convergence_s < 1",
                               objective="position_error_rms_m")
    print("best points by the in-plane tracking error:")
    print("\n".join(format_rows(stored, rows, [("position_error_rms_m",
                                                 stored.columns[
                                                     "position_error_rms_m"])])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
