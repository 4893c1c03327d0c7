#!/usr/bin/env python3
"""Regenerate ``bags/reference/``: the small reference bag of the regression test.

Runs the demo (``scripts/demo.py``, collision checks on) with GPW-IK only on the built-in assembly (seed 0, at most
``--valid`` valid placements, so the search stops at its target and is deterministic), executes
the plan on the driver stubs and records it; parts are drawn with few triangles to keep the bag
small. The result replaces ``bags/reference/`` only when the run succeeded:
``bags/reference/rosbag/`` (the rosbag2 bag) plus ``report.json`` / ``report.md``.

    source env.sh && python scripts/make_reference_bag.py [demo.py options]
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))

import demo  # noqa: E402

# Extra demo.py options of the reference run (e.g. "--no-collisions" to plan and check transfers
# without the collision world). Arguments given replace these; empty arguments are dropped, so
# `make_reference_bag.py ""` runs with none.
DEFAULT_OPTIONS: list[str] = []


def main() -> int:
    target = REPO / "bags" / "reference"
    work = REPO / "bags" / ".reference-new"
    if work.exists():
        shutil.rmtree(work)
    code = demo.main(["--out", str(work), "--algorithms", "gpw", "--valid", "1", "--budget", "60",
                      "--seed", "0", "--marker-triangles", "300",
                      *[a for a in (sys.argv[1:] or DEFAULT_OPTIONS) if a]])
    if code != 0:
        print(f"make_reference_bag: the run failed; {target} is unchanged (see {work})", file=sys.stderr)
        return code
    shutil.rmtree(work / "logs", ignore_errors=True)
    shutil.rmtree(work / "plans", ignore_errors=True)
    old = REPO / "bags" / ".reference-old"
    if target.exists():
        shutil.rmtree(old, ignore_errors=True)
        target.rename(old)
    work.rename(target)
    shutil.rmtree(old, ignore_errors=True)
    size = sum(f.stat().st_size for f in target.rglob("*") if f.is_file())
    print(f"make_reference_bag: wrote {target} ({size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
