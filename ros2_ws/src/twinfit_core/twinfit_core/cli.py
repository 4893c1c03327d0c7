"""The ``twinfit`` command line (usable without ROS).

Each subcommand lives in ``twinfit_core.commands.<module>`` and provides
``add_arguments(parser)`` and ``run(args) -> int``. Expected errors
(:class:`~twinfit_core.errors.TwinfitError`) end the program with a one-line
reason on stderr and exit code 2; nothing prints a traceback for bad input.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from twinfit_core import __version__
from twinfit_core.errors import TwinfitError

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "ik": ("twinfit_core.commands.ik", "all analytic IK solutions of a UR5e TCP pose"),
    "plan-free": ("twinfit_core.commands.plan_free", "tight free-flying path of a two-part assembly"),
    "plan": ("twinfit_core.commands.plan", "a whole dual-arm plan (path-wise IK + placement search)"),
    "experiment": ("twinfit_core.commands.experiment", "reproduce the published placement-search tables"),
    "bench": ("twinfit_core.commands.bench", "benchmarks: printed tables, JSON under bench/results/"),
    "assemblies": ("twinfit_core.commands.assemblies", "list or export the known assemblies"),
    "bag": ("twinfit_core.commands.bag", "inspect a rosbag2 MCAP bag or recover one a crash left unreadable"),
    "view": ("twinfit_core.commands.view", "a plan or a bag in the browser: cell, motion, clearance"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, as for other bad input
        self.exit(2, f"twinfit: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="twinfit", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"twinfit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue  # not built yet
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "_run"):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._run(args) or 0)
    except TwinfitError as exc:
        print(f"twinfit {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"twinfit {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
