"""Distance fields built once and kept on disk: the cache of :class:`~.engine.TightFitEngine`.

A field is stored as ``sdf-<sha256 of mesh + parameters>.npz`` in ``cache_dir`` (default
``$TWINFIT_CACHE`` or ``~/.cache/twinfit``); the directory is pruned oldest-first to
``$TWINFIT_CACHE_MAX_MB`` (default 4096 MB). A corrupt or outdated file is rebuilt; a read-only
cache only costs time.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

from twinfit_core.freeflying.budget import OutOfTime
from twinfit_core.freeflying.geometry.meshes import Part, mesh_digest
from twinfit_core.freeflying.geometry.sdf import FORMAT_VERSION, SparseSDF, build_sparse_sdf, field_grid

BRICK = 2  # fine steps per SDF cell edge: thinner narrow band than 4, half the exact distances
FIELD_LOG_PERIOD_S = 2.0  # progress lines of a field build at most this often


def default_cache_dir() -> Path:
    """``$TWINFIT_CACHE``, else ``~/.cache/twinfit``."""
    env = os.environ.get("TWINFIT_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "twinfit"


def cached_field(part: Part, h: float, cache_dir: Path, log: Callable[[str], None] | None = None,
                 should_stop: Callable[[], bool] | None = None) -> tuple[SparseSDF, bool]:
    """The distance field of ``part`` at spacing ``h``, from the cache when there (True) or built and
    cached (False). ``log`` and ``should_stop`` as for :class:`~.engine.TightFitEngine`."""
    grid = field_grid(part.vertices, part.faces, h, BRICK)
    grid.check(part.limits.max_field_bytes, part.name)  # also for a cached field: the same answer
    digest = mesh_digest(part.vertices, part.faces, f"h={h!r};brick={BRICK};format={FORMAT_VERSION}")
    path = cache_dir / f"sdf-{digest[:32]}.npz"
    if path.is_file():
        try:
            field = SparseSDF.load(path)
            os.utime(path)  # most recently used
            return field, True
        except (OSError, ValueError, KeyError):
            pass  # corrupt or old: rebuild
    if log is not None:
        log(f"building the distance field of {part.name}: {' x '.join(map(str, grid.cells))} cells at "
            f"spacing {h:.4g}, about {grid.samples} surface samples")
    started = time.perf_counter()
    last = [started]

    def tick(step: str, done: int, total: int) -> None:
        now = time.perf_counter()
        what = f"{step} {done} of {total} nodes" if step == "exact distances" else step
        if should_stop is not None and should_stop():
            raise OutOfTime(f"the distance field of {part.name} was not finished within the budget "
                            f"({what} after {now - started:.1f} s of its build; a finished field is cached, "
                            "so a run with a larger budget builds it once)")
        if log is not None and now - last[0] >= FIELD_LOG_PERIOD_S:
            last[0] = now
            log(f"distance field of {part.name}: {what} ({now - started:.0f} s)")

    field = build_sparse_sdf(part.vertices, part.faces, h=h, brick=BRICK, max_bytes=part.limits.max_field_bytes,
                             name=part.name, tick=tick)
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
        field.save(path)
        prune_cache(cache_dir, keep=path)
    except OSError:
        pass  # a read-only cache only costs time
    return field, False


def prune_cache(cache_dir: Path, keep: Path) -> None:
    """Deletes the oldest fields (by last use) until the cache fits ``$TWINFIT_CACHE_MAX_MB``; never ``keep``."""
    limit = float(os.environ.get("TWINFIT_CACHE_MAX_MB", "4096")) * 1e6
    files = sorted(cache_dir.glob("sdf-*.npz"), key=lambda p: p.stat().st_mtime)
    total = sum(p.stat().st_size for p in files)
    for p in files:
        if total <= limit:
            break
        if p == keep:
            continue
        total -= p.stat().st_size
        p.unlink(missing_ok=True)
