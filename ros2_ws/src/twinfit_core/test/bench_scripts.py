"""The repository's ``bench/*.py`` scripts as modules, for the tests that check them."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[4]


def bench_script(name: str) -> ModuleType:
    """``bench/<name>.py`` as a module (skips where the tree does not have it: the installed
    package only)."""
    script = REPO / "bench" / f"{name}.py"
    if not script.exists():
        pytest.skip(f"{script} is not in this tree (installed package only)")
    spec = importlib.util.spec_from_file_location(name, script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
