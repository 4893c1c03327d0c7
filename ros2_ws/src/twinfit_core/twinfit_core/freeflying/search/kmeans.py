"""Small deterministic k-means with silhouette model selection (numpy only).

Used by sliding to group the contact normals of a pose into a few directions:
tight fits produce hundreds of near-duplicate contacts and only their distinct
directions constrain a step. scikit-learn is not in the stack; these sets are
small (tens to a few hundred points), so plain Lloyd iterations suffice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Clustering:
    """``labels`` (N,) in ``0..k-1``, ``centers`` (k, D) and the silhouette of the split."""

    labels: IntArray
    centers: FloatArray
    silhouette: float

    @property
    def k(self) -> int:
        return int(self.centers.shape[0])


def kmeans(points: FloatArray, k: int, rng: np.random.Generator, iterations: int = 30) -> tuple[IntArray,
                                                                                                FloatArray]:
    """Lloyd's k-means with k-means++ seeding; returns ``(labels, centers)``."""
    x = np.asarray(points, dtype=float)
    n = x.shape[0]
    if n == 0:
        raise ValueError("kmeans of an empty set")
    k = max(1, min(int(k), n))
    centers = np.empty((k, x.shape[1]))
    centers[0] = x[rng.integers(n)]
    d2 = np.sum((x - centers[0]) ** 2, axis=1)
    for i in range(1, k):
        total = d2.sum()
        idx = int(rng.choice(n, p=d2 / total)) if total > 1e-300 else int(rng.integers(n))
        centers[i] = x[idx]
        d2 = np.minimum(d2, np.sum((x - centers[i]) ** 2, axis=1))
    labels = np.zeros(n, dtype=np.int64)
    for it in range(iterations):
        dist = np.sum((x[:, None, :] - centers[None, :, :]) ** 2, axis=2)
        new = np.argmin(dist, axis=1)
        if it > 0 and np.array_equal(new, labels):
            break
        labels = new
        counts = np.bincount(labels, minlength=k)
        sums = np.zeros_like(centers)
        np.add.at(sums, labels, x)
        nonempty = counts > 0
        centers[nonempty] = sums[nonempty] / counts[nonempty, None]
    return labels, centers


def pairwise_distances(points: FloatArray) -> FloatArray:
    """Euclidean distances between all pairs of rows, ``(N, N)``."""
    x = np.asarray(points, dtype=float)
    return np.sqrt(np.maximum(np.sum((x[:, None, :] - x[None, :, :]) ** 2, axis=2), 0.0))


def silhouette(points: FloatArray, labels: IntArray, dist: FloatArray | None = None) -> float:
    """Mean silhouette coefficient (Rousseeuw 1987); 0 for a single cluster. ``dist``: the
    points' :func:`pairwise_distances`, when the caller scores several labelings of them."""
    x = np.asarray(points, dtype=float)
    labels = np.asarray(labels)
    ks = np.unique(labels)
    if ks.size < 2 or ks.size >= x.shape[0]:
        return 0.0
    if dist is None:
        dist = pairwise_distances(x)
    onehot = (labels[:, None] == ks[None, :]).astype(float)  # (N, k)
    counts = onehot.sum(axis=0)
    mean_to = dist @ onehot  # (N, k) summed distances to each cluster
    own = np.searchsorted(ks, labels)
    own_count = counts[own]
    a = mean_to[np.arange(x.shape[0]), own] / np.maximum(own_count - 1, 1)
    other = mean_to / counts[None, :]
    other[np.arange(x.shape[0]), own] = np.inf
    b = other.min(axis=1)
    s = np.where(own_count > 1, (b - a) / np.maximum(np.maximum(a, b), 1e-300), 0.0)
    return float(np.mean(s))


def cluster_by_silhouette(points: FloatArray, rng: np.random.Generator, k_max: int = 6,
                          max_points: int = 200, spread_tol: float = 0.05) -> Clustering:
    """k-means with k in ``1..k_max`` chosen by the best silhouette.

    k = 1 is kept when every point lies within ``spread_tol`` of the mean (a silhouette
    cannot score one cluster). At most ``max_points`` points (a deterministic
    subsample) are used to choose k; every point gets a label of the chosen split.
    """
    x = np.asarray(points, dtype=float)
    n = x.shape[0]
    if n == 0:
        raise ValueError("clustering of an empty set")
    mean = x.mean(axis=0, keepdims=True)
    if n == 1 or float(np.max(np.linalg.norm(x - mean, axis=1))) <= spread_tol:
        return Clustering(np.zeros(n, dtype=np.int64), mean, 0.0)
    sub = x if n <= max_points else x[rng.choice(n, size=max_points, replace=False)]
    best: tuple[float, FloatArray] | None = None
    dist = pairwise_distances(sub)  # once for every k (post-processing clusters at every retract)
    for k in range(2, min(k_max, sub.shape[0] - 1) + 1):
        labels, centers = kmeans(sub, k, rng)
        score = silhouette(sub, labels, dist)
        if best is None or score > best[0] + 1e-9:
            best = (score, centers)
    if best is None:  # two or three points: split them all
        labels, centers = kmeans(x, min(n, k_max), rng)
        return Clustering(labels, centers, 0.0)
    centers = best[1]
    labels = np.argmin(np.sum((x[:, None, :] - centers[None, :, :]) ** 2, axis=2), axis=1)
    return Clustering(labels.astype(np.int64), centers, best[0])
