"""``twinfit view PLAN_OR_BAG``: a plan or a bag in the browser, on the collision model's cell.

PLAN_OR_BAG is a plan file (``.npz``/``.json``), a bag directory (the recorder's, or a ``make demo``
run directory with its ``rosbag/``; its executed joint states play beside the plan), or a plan id
of the plan store (``$TWINFIT_PLAN_DIR``, else ``~/.cache/twinfit/plans``). The page is served on
``http://HOST:PORT`` (viser; no ROS, no build step) until Ctrl-C. See docs/viewer.md.
"""

from __future__ import annotations

import argparse
import sys

from twinfit_core.errors import InputError
from twinfit_core.progress import StderrProgress
from twinfit_core.viewer.model import DEFAULT_HORIZON_M, DEFAULT_SAMPLES, MAX_SAMPLES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", metavar="PLAN_OR_BAG", help="plan file, bag directory or stored plan id")
    parser.add_argument("--port", type=int, default=8080, help="HTTP port (default 8080; the next free one if taken)")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine)")
    parser.add_argument("--cell", default=None, help="cell config YAML (default: the built-in cell, as the nodes)")
    parser.add_argument("--execution", default=None,
                        help="the streamer's parameter file for the operation (default: config/execution.yaml)")
    parser.add_argument("--samples", type=int, default=DEFAULT_SAMPLES,
                        help=f"clearance samples along the operation (2..{MAX_SAMPLES}, default {DEFAULT_SAMPLES})")
    parser.add_argument("--horizon", type=float, default=DEFAULT_HORIZON_M,
                        help=f"clearance is exact up to this distance in m (default {DEFAULT_HORIZON_M})")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args: argparse.Namespace) -> int:
    from twinfit_core.viewer.model import model_from_source
    from twinfit_core.viewer.source import load_source

    if not 0 <= args.port <= 65535:
        raise InputError(f"--port must be within 0..65535, got {args.port}")
    if not 2 <= args.samples <= MAX_SAMPLES:
        raise InputError(f"--samples must be within 2..{MAX_SAMPLES}, got {args.samples}")
    source = load_source(args.source)
    progress = None if args.quiet else StderrProgress("view clearance")
    model = model_from_source(source, cell_path=args.cell, execution_path=args.execution, samples=args.samples,
                              horizon=args.horizon, progress=progress)
    from twinfit_core.viewer.app import ViewerApp

    try:
        app = ViewerApp(model, host=args.host, port=args.port)
    except OSError as exc:
        raise InputError(f"cannot serve on {args.host}:{args.port}: {exc.strerror or exc}") from None
    c = model.clearance
    if not args.quiet and c is not None:
        print(f"twinfit view: plan {model.plan.plan_id}, {model.duration:.2f} s, min clearance "
              f"{1e3 * float(c.distance.min()):.1f} mm ({len(c.times)} samples in {c.seconds:.1f} s)",
              file=sys.stderr)
    print(f"twinfit view: open {app.url} (Ctrl-C stops)", flush=True)
    try:
        app.wait()
    finally:
        app.close()
    return 0
