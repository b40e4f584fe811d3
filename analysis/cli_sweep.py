"""The ``flexforce sweep`` and ``flexforce sweep-report`` subcommands."""

from __future__ import annotations

import argparse
import sys

from .cli import positive_float, whole_number

__all__ = ["register"]

_SPEC_HELP = """\
parameter specs (KEY is a flat params key, e.g. stc_beta, force_kp,
obs_gain, stc_phi; KEY[i] for joint i of a per-joint one):
  KEY=START:STOP:COUNT       linear grid (START < STOP, COUNT >= 2)
  KEY=log:START:STOP:COUNT   logarithmic grid
  KEY=V1,V2,...              these values (or choices: stc_sign=sat,fuzzy)
  KEY=START:STOP             a range, with --samples
with --diagram MODULE:FUNCTION, KEY may also be a key of that diagram's
blocks that the scenario does not have (a sensor's lpf_time_constant)
"""


def _load_factory(text):
    """The function that ``--diagram MODULE:FUNCTION`` names."""
    import importlib

    from .errors import FlexforceError

    module_name, _, name = text.partition(":")
    if not (module_name and name):
        raise FlexforceError(f"--diagram {text}: expected MODULE:FUNCTION, "
                             f"e.g. mysensors:lowpass_diagram")
    try:
        module = importlib.import_module(module_name)
    except Exception as error:
        found = "" if not isinstance(error, ImportError) else \
            " (is its folder on sys.path? set PYTHONPATH)"
        raise FlexforceError(f"--diagram {text}: cannot import "
                             f"{module_name}: {type(error).__name__}: "
                             f"{error}{found}") from None
    factory = module
    for part in name.split("."):
        factory = getattr(factory, part, None)
        if factory is None:
            raise FlexforceError(f"--diagram {text}: module {module_name} "
                                 f"has no {name}")
    if not callable(factory):
        raise FlexforceError(f"--diagram {text}: {module_name}.{name} is "
                             f"not callable ({type(factory).__name__}); "
                             f"name a function diagram(scenario)")
    return factory


def _cmd_sweep(args):
    from flexforce.diagrams.scenario import load_scenario

    from .errors import FlexforceError
    from .sweep import DEFAULT_CHUNK_SIZE, run_sweep
    from .sweep_space import Space

    if args.samples is None and args.sampler is not None:
        raise FlexforceError("--sampler needs --samples N")
    factory = _load_factory(args.diagram) if args.diagram else None
    scenario = load_scenario(args.scenario)
    space = Space(args.param or [], samples=args.samples, seed=args.seed,
                  sampler=args.sampler or "lhs")
    try:
        summary = run_sweep(
            scenario, space, args.out, workers=args.workers, dask=args.dask,
            chunk_size=args.chunk_size or DEFAULT_CHUNK_SIZE,
            resume=args.resume, overwrite=args.overwrite, horizon=args.horizon,
            progress=not args.quiet, diagram=factory)
    except KeyboardInterrupt:
        print(f"\nflexforce: interrupted; the completed chunks are in "
              f"{args.out}; continue with --resume", file=sys.stderr)
        return 130
    print(summary)
    print(f"report: flexforce sweep-report {args.out}")
    return 0


def _split_heatmap(text):
    parts = text.split(":")
    if len(parts) not in (1, 3):
        from .errors import FlexforceError
        raise FlexforceError(f"--heatmap {text}: expected METRIC or "
                             f"METRIC:X:Y")
    return parts[0], (parts[1] if len(parts) == 3 else None), \
        (parts[2] if len(parts) == 3 else None)


def _check_expressions(table, args):
    """Parse every expression given on the command line, before any output,
    so that an error names the option it came from."""
    from .errors import FlexforceError
    checks = []
    for text in args.heatmap:
        metric, x, y = _split_heatmap(text)
        checks.append(("--heatmap", metric, "value"))
        checks += [("--heatmap", axis, "parameter") for axis in (x, y)
                   if axis is not None]
    if args.pareto:
        x_metric, _, y_metric = args.pareto.partition(":")
        if not (x_metric and y_metric):
            raise FlexforceError(f"--pareto {args.pareto}: expected "
                                 f"X_METRIC:Y_METRIC")
        checks += [("--pareto", x_metric, "value"),
                   ("--pareto", y_metric, "value")]
    if args.where:
        checks.append(("--where", args.where, "condition"))
    for option in ("minimise", "maximise"):
        if getattr(args, option):
            checks.append((f"--{option}", getattr(args, option), "value"))
    for option, text, want in checks:
        try:
            if want == "parameter":
                table.parameter(text)
            else:
                table.expression(text, want)
        except FlexforceError as error:
            raise FlexforceError(f"{option}: {error}") from None


def _cmd_report(args):
    import numpy as np

    from .errors import FlexforceError
    from .sweep_report import (DEFAULT_HEATMAPS, DEFAULT_PARETO_Y,
                               SweepTable, best_points, format_rows,
                               summary_lines, write_heatmap, write_pareto)
    from .sweep_store import write_csv

    if args.minimise and args.maximise:
        raise FlexforceError("--minimise and --maximise: choose one")
    if args.no_figures and (args.heatmap or args.pareto):
        raise FlexforceError("--no-figures: cannot be combined with "
                             "--heatmap or --pareto, which draw figures")
    table = SweepTable(args.dir)
    _check_expressions(table, args)
    for line in summary_lines(table):
        print(line)
    if args.csv is not None:
        print(f"wrote {write_csv(args.dir, args.csv or None)}")
    written = []
    if not args.no_figures and len(table):
        heatmaps = [_split_heatmap(h) for h in args.heatmap]
        if not heatmaps and len(table.parameters) >= 2:
            # The defaults that this sweep can draw (a run too short for the
            # payload has no post-disturbance metrics).
            heatmaps = [(m, None, None) for m in DEFAULT_HEATMAPS
                        if np.isfinite(table.values(m)[table.ok()]).any()]
        for metric, x, y in heatmaps:
            written.append(write_heatmap(table, metric, x, y))
        if args.pareto:
            x_metric, _, y_metric = args.pareto.partition(":")
        else:
            def measured(expression):
                return np.isfinite(table.values(expression)[table.ok()]).any()
            x_metric = next((m for m in ("force_error_rms_N_post",
                                         "force_error_rms_N_pre")
                             if measured(m)), None)
            y_metric = DEFAULT_PARETO_Y
            if x_metric is None or not measured(y_metric):
                # The summary has said which metrics no ok point has.
                x_metric = None
        if x_metric is not None:
            path, front = write_pareto(table, x_metric, y_metric)
            written.append(path)
            print(f"Pareto front of {x_metric} and {y_metric} "
                  f"({len(front)} points):")
            for line in format_rows(table, front, [
                    (x_metric, table.values(x_metric)),
                    (y_metric, table.values(y_metric))]):
                print("  " + line)
    for path in written:
        print(f"wrote {path}")
    if args.where or args.minimise or args.maximise:
        objective = args.minimise or args.maximise
        rows, _ = best_points(table, args.where, objective,
                              maximise=bool(args.maximise), top=None)
        matching = len(rows)
        rows = rows[:args.top]
        extra = []
        if objective:
            extra.append((objective, table.values(objective)))
        if args.where:
            names = table.expression(args.where, "condition").names
            extra += [(n, table.columns[n]) for n in dict.fromkeys(names)
                      if n not in table.parameters and n != objective]
        what = (f"best {len(rows)} of {matching} by "
                f"{'largest' if args.maximise else 'smallest'} {objective}"
                if objective else f"{len(rows)} of {matching} points")
        print(f"{what} among the ok points"
              + (f" with {args.where}" if args.where else "") + ":")
        if rows.size:
            for line in format_rows(table, rows, extra):
                print("  " + line)
        else:
            print("  none")
    return 0


def register(commands):
    """Add ``sweep`` and ``sweep-report`` to the CLI's subparsers.

    Parameters
    ----------
    commands : argparse._SubParsersAction
        The ``flexforce`` parser's subcommands.
    """
    sweep = commands.add_parser(
        "sweep", formatter_class=argparse.RawDescriptionHelpFormatter,
        help="run a scenario over grids or samples of block parameters "
             "and store every point's metrics in DIR/sweep.sqlite",
        epilog=_SPEC_HELP)
    sweep.add_argument("scenario", nargs="?", help="scenario TOML file "
                       "(default: the paper's task)")
    sweep.add_argument("--param", action="append", metavar="KEY=SPEC",
                       help="a swept parameter (repeat for more)")
    sweep.add_argument("--samples", type=whole_number(1), metavar="N",
                       help="N samples over the specs' ranges instead of "
                            "the full grid")
    sweep.add_argument("--seed", type=whole_number(0), default=0,
                       help="seed of the samples (default 0)")
    sweep.add_argument("--sampler", choices=("lhs", "random"),
                       help="Latin hypercube (default) or random samples")
    sweep.add_argument("--diagram", metavar="MODULE:FUNCTION",
                       help="run the points on the diagram that "
                            "FUNCTION(scenario) builds (a module-level "
                            "function, importable here and on the "
                            "workers); its blocks' keys are sweepable "
                            "too (default: the paper's diagram)")
    sweep.add_argument("--horizon", type=positive_float,
                       help="simulated time of each point, s (default: the "
                            "scenario's)")
    sweep.add_argument("--out", required=True, metavar="DIR",
                       help="the sweep's folder")
    sweep.add_argument("--workers", type=whole_number(1), default=1,
                       help="local worker processes (default 1)")
    sweep.add_argument("--dask", metavar="tcp://HOST:PORT",
                       help="run the chunks on this Dask scheduler")
    sweep.add_argument("--chunk-size", type=whole_number(1), default=None,
                       help="points per engine batch and per transaction "
                            "(default 8)")
    sweep.add_argument("--resume", action="store_true",
                       help="continue an interrupted sweep in DIR")
    sweep.add_argument("--overwrite", "--force", action="store_true",
                       help="replace the sweep that DIR holds")
    sweep.add_argument("--quiet", action="store_true",
                       help="no progress bar")
    sweep.set_defaults(handler=_cmd_sweep)

    report = commands.add_parser(
        "sweep-report", help="summarise a sweep: heatmaps, Pareto front, "
                             "best points under constraints, CSV export")
    report.add_argument("dir", metavar="DIR", help="the sweep's folder")
    report.add_argument("--csv", nargs="?", const="", metavar="PATH",
                        help="export the points to CSV (default "
                             "DIR/points.csv)")
    report.add_argument("--heatmap", action="append", default=[],
                        metavar="METRIC[:X:Y]",
                        help="heatmap of a metric expression over two swept "
                             "parameters (default: the first two); repeat "
                             "for more")
    report.add_argument("--pareto", metavar="X_METRIC:Y_METRIC",
                        help="Pareto front of two metric expressions, both "
                             "minimised (default force_error_rms_N_post:"
                             "max(chattering_index))")
    report.add_argument("--where", metavar="CONDITION",
                        help='e.g. "force_error_rms_N_post<0.5 and '
                             'max(chattering_index)<500"')
    report.add_argument("--minimise", "--minimize", metavar="METRIC",
                        help="rank the points by this expression")
    report.add_argument("--maximise", "--maximize", metavar="METRIC")
    report.add_argument("--top", type=whole_number(1), default=5,
                        help="how many best points to list (default 5)")
    report.add_argument("--no-figures", action="store_true",
                        help="no heatmaps or Pareto figure")
    report.set_defaults(handler=_cmd_report)
