"""The tight-assemblies dataset: where it lies, and which of its assemblies the registry names.

The assembly registry file (``config/assemblies.yaml``, :mod:`twinfit_core.registry`) is the one
list of the dataset's assemblies and their scales (mesh units -> metres). This module reads only
its ``dataset:`` entries, without the registry's validation, so that the free-flying package and
the experiments can use them: the registry builds its assemblies with the free-flying package, so
that package cannot import the registry.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")

REGISTRY_FILE = Path("config") / "assemblies.yaml"
"""The registry file, relative to the repository (or ``$TWINFIT_ROOT``)."""
DATASETS_DIR = Path("shared") / "datasets" / "tight-assemblies"
"""The dataset, relative to the folder that holds the repository (without ``$TWINFIT_DATASETS``)."""
DEFAULT_SCALE = 0.1
"""Scale of a dataset assembly whose registry entry gives none."""


@dataclass(frozen=True)
class DatasetEntry:
    """A registry entry of the dataset: its name, its folder below the datasets root, its scale."""

    name: str
    folder: str
    scale: float = DEFAULT_SCALE


def datasets_root() -> Path | None:
    """``$TWINFIT_DATASETS``, else ``<repo>/../shared/datasets/tight-assemblies`` if it exists."""
    env = os.environ.get("TWINFIT_DATASETS")
    if env:
        return Path(env).expanduser()
    for parent in Path(__file__).resolve().parents:
        candidate = parent.parent / DATASETS_DIR
        if (parent / "ros2_ws").is_dir() and candidate.is_dir():
            return candidate
    return None


def default_registry_path() -> Path | None:
    """``$TWINFIT_ROOT/config/assemblies.yaml``, else the repository's (found from this file)."""
    root = os.environ.get("TWINFIT_ROOT")
    candidates = [Path(root) / REGISTRY_FILE] if root else []
    candidates += [p / REGISTRY_FILE for p in Path(__file__).resolve().parents]
    return next((c for c in candidates if c.is_file()), None)


def read_dataset_entries(path: str | os.PathLike[str] | None) -> tuple[DatasetEntry, ...]:
    """The ``dataset:`` entries of a registry file in its order; none when it is missing or unreadable
    (the registry itself reports what is wrong with it)."""
    if path is None:
        return ()
    try:
        data: Any = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError):
        return ()
    raw = data.get("assemblies") if isinstance(data, dict) else None
    if not isinstance(raw, dict):
        return ()
    entries = []
    for name, entry in raw.items():
        if not isinstance(entry, dict) or not isinstance(entry.get("dataset"), str):
            continue
        scale = entry.get("scale")
        ok = isinstance(scale, (int, float)) and not isinstance(scale, bool) and scale > 0
        entries.append(DatasetEntry(str(name), entry["dataset"], float(scale) if ok else DEFAULT_SCALE))
    return tuple(entries)


DATASET_ENTRIES: tuple[DatasetEntry, ...] = read_dataset_entries(default_registry_path())
"""The dataset entries of the default registry file."""
DATASET_ASSEMBLIES: tuple[str, ...] = tuple(e.folder for e in DATASET_ENTRIES)
"""Their folders below the datasets root (``CATEGORY/NAME``)."""


def _by_name(value: Callable[[DatasetEntry], T]) -> dict[str, T]:
    """``value`` of each dataset entry by its registry name, then by its folder's own name."""
    out = {e.name: value(e) for e in DATASET_ENTRIES}
    for e in DATASET_ENTRIES:
        out.setdefault(Path(e.folder).name, value(e))
    return out


DATASET_DIRS: dict[str, str] = _by_name(lambda e: e.folder)
"""Folder of each dataset assembly by its registry name and by its folder's own name."""
DATASET_SCALES: dict[str, float] = _by_name(lambda e: e.scale)
"""Scale of each dataset assembly by its registry name and by its folder's own name."""


def registry_name(folder_name: str) -> str:
    """The registry name of a dataset folder's own name (``folder_name`` itself when none)."""
    return next((e.name for e in DATASET_ENTRIES if Path(e.folder).name == folder_name), folder_name)
