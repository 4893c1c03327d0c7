"""The engine interface the searches and post-processing use (what :class:`~.engine.TightFitEngine` offers).

Structural types: any object with these members will do (a coarser copy of the engine for the
search, a test's stand-in). :class:`SearchEngine` is what the sliding searches ask;
:class:`Engine` adds the parts and the exact checks of RRT-Connect's validity and of
post-processing. Relative poses ``q`` are ``(N, 4, 4)`` (or one ``(4, 4)``), as in :mod:`.engine`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twinfit_core.freeflying.geometry.meshes import Part

FloatArray = NDArray[np.float64]
Contacts = tuple[FloatArray, FloatArray, FloatArray]  # points, unit normals, signed distances


class SearchEngine(Protocol):
    """Approximate queries: signed distances, their body-twist gradients and the sampled contacts."""

    @property
    def scale(self) -> float: ...

    def signed_distance(self, q: ArrayLike) -> FloatArray: ...

    def signed_distance_grad(self, q: ArrayLike) -> tuple[FloatArray, FloatArray]: ...

    def contacts(self, q: ArrayLike, threshold: float) -> Contacts: ...


class Engine(SearchEngine, Protocol):
    """A :class:`SearchEngine` with its parts, dense samples and exact (coal) checks."""

    @property
    def static(self) -> Part: ...

    @property
    def moving(self) -> Part: ...

    @property
    def slack(self) -> float: ...

    def signed_distance_dense(self, q: ArrayLike) -> FloatArray: ...

    def dense_contacts(self, q: ArrayLike, threshold: float, exact: bool = False) -> Contacts: ...

    def sample_distance_exact(self, q: ArrayLike) -> FloatArray: ...

    def collide_exact(self, q: ArrayLike) -> NDArray[np.bool_]: ...

    def distance_exact(self, q: ArrayLike) -> FloatArray: ...

    def penetration_exact(self, q: ArrayLike, depth: str | None = None) -> FloatArray: ...
