"""``twinfit bag info|recover DIR``: what a rosbag2 MCAP bag holds; rebuild one a crash left unreadable.

``info`` prints the topics (type, count), the time span and the duration from the bag's metadata.
``recover`` rebuilds a bag whose recorder was killed (no ``metadata.yaml``, no MCAP summary) from
the messages that reached the disk (:mod:`twinfit_core.bag_recovery`); the original files stay
beside the new ones as ``*.damaged``. A complete bag is left as it is (``--force`` rebuilds it).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from twinfit_core.commands._output import dumps, format_table


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    info = sub.add_parser("info", help="topics, counts and time span of a bag")
    info.add_argument("bag", type=Path, help="bag directory")
    info.add_argument("--json", action="store_true", help="machine-readable output on stdout")
    rec = sub.add_parser("recover", help="rebuild a bag a killed recorder left without metadata/summary")
    rec.add_argument("bag", type=Path, help="bag directory")
    rec.add_argument("--force", action="store_true", help="rebuild even a complete bag")
    rec.add_argument("--json", action="store_true", help="machine-readable output on stdout")


def run(args: argparse.Namespace) -> int:
    if args.action == "info":
        return _info(args)
    return _recover(args)


def _info(args: argparse.Namespace) -> int:
    from twinfit_core.bag_recovery import bag_files
    from twinfit_core.bags import bag_info

    bag_files(args.bag)  # a one-line reason for a directory that is not an MCAP bag
    info = bag_info(args.bag)
    if args.json:
        print(dumps(info))
        return 0
    print(f"bag {info['path']}: {info['messages']} messages, {info['duration_s']:.3f} s")
    rows = [{"topic": t, "type": m["type"], "count": m["count"], "latched": m["latched"]}
            for t, m in sorted(info["topics"].items())]
    print(format_table(rows, ["topic", "type", "count", "latched"]))
    return 0


def _recover(args: argparse.Namespace) -> int:
    import sys

    from twinfit_core.bag_recovery import recover_bag

    report = recover_bag(args.bag, force=bool(args.force))
    if args.json:
        print(dumps(report.to_dict()))
        return 0
    if report.status == "complete":
        print(f"bag {report.path} is complete; nothing to recover (--force rebuilds it)")
        return 0
    span = (report.end_ns - report.start_ns) * 1e-9 if report.messages else 0.0
    print(f"recovered {report.messages} messages ({span:.3f} s) into {report.path}; "
          f"originals kept as {', '.join(report.kept_as)}")
    rows = [{"topic": t, "count": n} for t, n in sorted(report.topics.items())]
    print(format_table(rows, ["topic", "count"]))
    if report.stopped_reason:
        print(f"twinfit bag recover: {report.stopped_reason}; {report.dropped_bytes} bytes after it were "
              f"not readable", file=sys.stderr)
    return 0
