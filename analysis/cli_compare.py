"""``flexforce compare``: controllers x conditions on one scenario."""

from __future__ import annotations

from pathlib import Path

from .cli import positive_float

__all__ = ["register"]

DEFAULT_OUT = Path("flexforce-out") / "compare"


def _names(text):
    return [name.strip() for name in text.split(",") if name.strip()]


def _cmd_compare(args):
    from flexforce.diagrams.scenario import load_scenario
    from .compare import check_names, compare
    from .compare_names import CONDITIONS, CONTROLLERS
    if args.list:
        print("controllers:")
        for name, text in CONTROLLERS.items():
            print(f"  {name:10s} {text}")
        print("conditions (join with '+' to combine):")
        for name, text in CONDITIONS.items():
            print(f"  {name:13s} {text}")
        print("  and the patterns digital-<f>khz (a rate f > 0 whose hold "
              "1/f is a whole number of steps dt/n, n <= 10; the S' filter's "
              "bandwidth capped at f), heavy-<n> and light-<n> "
              "(any n < 100 %)")
        return 0
    controllers, conditions = _names(args.controllers), _names(args.conditions)
    check_names(controllers, conditions)
    scenario = load_scenario(args.scenario)
    log = (lambda line: None) if args.quiet else print
    result = compare(scenario, controllers, conditions, Path(args.out),
                     horizon=args.horizon, engine=args.engine, log=log)
    completed = sum(run.ok for run in result.runs)
    print(f"{completed} of {len(result.runs)} runs completed the task; wrote "
          f"{result.files['markdown']}, {result.files['csv']} and "
          f"{len(result.files['figures'])} figures")
    for claim in result.claims:
        against = f" vs {claim['against']}" if claim["against"] else ""
        print(f"  {claim['claim']}{against} @ {claim['condition']}: "
              f"{claim['verdict']}")
    return 0


def register(commands):
    """Add the ``compare`` subcommand to argparse `commands`."""
    from .compare_names import DEFAULT_CONDITIONS, DEFAULT_CONTROLLERS
    parser = commands.add_parser(
        "compare", help="simulate controllers under conditions and tabulate "
                        "the metrics, torques and the paper's claims")
    parser.add_argument("scenario", nargs="?", help="scenario TOML file "
                        "(default: the paper's task)")
    parser.add_argument("--controllers", default=",".join(DEFAULT_CONTROLLERS),
                        help="comma-separated controller names (default: "
                             "%(default)s)")
    parser.add_argument("--conditions", default=",".join(DEFAULT_CONDITIONS),
                        help="comma-separated condition names (default: "
                             "%(default)s); --list shows them")
    parser.add_argument("--horizon", type=positive_float,
                        help="simulated time, s (default: the scenario's)")
    parser.add_argument("--engine", choices=("compiled", "python-control"),
                        help="simulation engine (default: compiled when "
                             "available)")
    parser.add_argument("--out", default=str(DEFAULT_OUT),
                        help="output folder (default: %(default)s)")
    parser.add_argument("--list", action="store_true",
                        help="list the controllers and conditions and exit")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress lines")
    parser.set_defaults(handler=_cmd_compare)
