"""The `rlqr` command."""

import argparse

from robustlqr.experiments import adp, table1, table2

EXPERIMENTS = {"table1": table1.main, "table2": table2.main, "adp": adp.main}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        prog="rlqr", description="Learn robust linear controllers from demonstrations."
    )
    commands = parser.add_subparsers(dest="command", required=True)
    experiment = commands.add_parser("experiment", help="run one of the paper's experiments")
    experiment.add_argument("name", choices=sorted(EXPERIMENTS))
    experiment.add_argument(
        "options", nargs=argparse.REMAINDER, help="options of the experiment (see --help)"
    )
    args = parser.parse_args(argv)
    if args.command == "experiment":
        EXPERIMENTS[args.name](args.options)


if __name__ == "__main__":
    main()
