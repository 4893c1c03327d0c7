"""Plans stored by id in one directory: ``<dir>/<plan_id>.npz`` (or ``.json``).

The planner node saves every plan it makes here and the trajectory streamer loads plans by id
from the same directory. An id comes from a request, so it is checked against
:data:`PLAN_ID_PATTERN` (letters, digits, ``_`` and ``-``; no path separator, no ``.`` so no
``..``, not absolute, at most 64 characters) before any file is touched; :func:`make_plan_id`
ids (16 hex digits) match it. The same check guards other request strings that could name a file
(:func:`check_name`).

A damaged store never stops a reader: :meth:`PlanStore.ids` skips what is not a readable plan
file (a dangling link, a directory named like a plan, a file that vanished while listing) and
reports it through ``warn`` (once per file version); :meth:`PlanStore.load` raises a one-line
InputError for it (and, given the cell in use, for a plan of another cell). A truncated ``.npz`` is
found by its missing zip directory, a truncated ``.json`` by parsing it; each file version is
checked once.
"""

from __future__ import annotations

import json
import os
import re
import threading
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from twinfit_core.errors import InputError
from twinfit_core.plan import AssemblyPlan

PLAN_ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
PLAN_SUFFIXES = (".npz", ".json")


def check_name(value: str, what: str = "plan_id") -> str:
    """``value`` if it matches :data:`PLAN_ID_PATTERN`, else a one-line InputError naming ``what``."""
    text = str(value)
    if PLAN_ID_PATTERN.fullmatch(text) is None:
        shown = text if len(text) <= 80 else text[:77] + "..."
        raise InputError(f"{what} {shown!r} is not a valid id: use 1-64 letters, digits, '_' or '-' "
                         f"(no path separators, dots or absolute paths)")
    return text


def check_plan_id(plan_id: str) -> str:
    return check_name(plan_id, "plan_id")


class PlanStore:
    """Plans by id in ``directory`` (see the module doc)."""

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.directory = Path(directory)
        self._checked: dict[tuple[str, int, int], str] = {}  # (name, mtime ns, size) -> why unreadable
        self._warned: set[tuple[str, int, int]] = set()
        self._lock = threading.Lock()

    def _damage(self, path: Path, st: os.stat_result) -> str:
        """Why ``path`` is not a readable plan file ('' if it looks whole), cached per file version."""
        key = (path.name, st.st_mtime_ns, st.st_size)
        with self._lock:
            if key in self._checked:
                return self._checked[key]
        if st.st_size == 0:
            reason = "empty file"
        elif path.suffix == ".npz":
            reason = "" if zipfile.is_zipfile(path) else "truncated or not a zip archive"
        else:
            try:
                json.loads(path.read_bytes())
                reason = ""
            except (ValueError, UnicodeDecodeError):
                reason = "truncated or not JSON"
        with self._lock:
            self._checked[key] = reason
        return reason

    def path(self, plan_id: str, suffix: str = ".npz") -> Path:
        """The file of ``plan_id`` (checked) with ``suffix``."""
        if suffix not in PLAN_SUFFIXES:
            raise InputError(f"plan files end in {' or '.join(PLAN_SUFFIXES)}, not {suffix!r}")
        return self.directory / f"{check_plan_id(plan_id)}{suffix}"

    def save(self, plan: AssemblyPlan) -> Path:
        """Write ``plan`` atomically as ``<plan_id>.npz``."""
        return plan.save(self.path(plan.plan_id))

    def load(self, plan_id: str, cell: Any = None) -> AssemblyPlan:
        """The stored plan ``plan_id`` (``.npz`` first, then ``.json``); one-line InputError if the
        id is invalid, no plan has it, its file is damaged or, with ``cell`` (the ``CellConfig`` it
        is to run or be checked in), it was planned in another cell (:func:`~twinfit_core.plan.check_plan_cell`)."""
        check_plan_id(plan_id)
        for suffix in PLAN_SUFFIXES:
            path = self.path(plan_id, suffix)
            if path.is_symlink() and not path.exists():
                raise InputError(f"plan {plan_id!r}: {path} is a dangling link")
            if path.is_file():
                return AssemblyPlan.load(path, cell=cell)
        raise InputError(f"plan {plan_id!r} not found in {self.directory}")

    def ids(self, limit: int = 200, warn: Callable[[str], None] | None = None) -> list[str]:
        """Stored plan ids, oldest first (the newest ``limit``). Entries that are not readable
        plan files are skipped and each is passed to ``warn`` (never raised)."""
        try:
            if not self.directory.is_dir():
                return []
            candidates = [p for p in self.directory.iterdir() if p.suffix in PLAN_SUFFIXES]
        except OSError as exc:
            if warn is not None:
                warn(f"cannot list the plan store {self.directory}: {exc}")
            return []
        found: dict[str, float] = {}
        for p in candidates:
            reason = ""
            try:
                st = p.stat()  # follows links: a dangling one raises
                if not p.is_file():
                    reason = "not a regular file"
                elif PLAN_ID_PATTERN.fullmatch(p.stem) is None:
                    reason = "its name is not a plan id"
                else:
                    reason = self._damage(p, st)
            except OSError as exc:
                reason = "dangling link" if p.is_symlink() else f"{type(exc).__name__}: {exc.strerror or exc}"
                st = None
            if reason:
                key = (p.name, st.st_mtime_ns if st else 0, st.st_size if st else -1)
                with self._lock:
                    first = key not in self._warned
                    self._warned.add(key)
                if warn is not None and first:
                    warn(f"plan store: skipping {p.name} ({reason})")
                continue
            found[p.stem] = max(found.get(p.stem, 0.0), st.st_mtime)
        ordered = sorted(found, key=lambda k: (found[k], k))
        return ordered[-limit:] if limit > 0 else []
