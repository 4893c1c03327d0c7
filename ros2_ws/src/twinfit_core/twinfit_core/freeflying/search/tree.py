"""The pose tree both free-flying searches grow: poses, parents and the arrays of the weighted
nearest-node search (``|delta centre| + rho * angle``), grown by doubling."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from twinfit_core import se3
from twinfit_core.freeflying.geometry import kernels
from twinfit_core.freeflying.geometry.twists import TwistFrame

FloatArray = NDArray[np.float64]


def _node_keys(pose: FloatArray, frame: TwistFrame) -> tuple[FloatArray, FloatArray]:
    """A node's centre and quaternion (``frame.world_center``, ``se3.matrix_to_quat``), by the
    compiled loop when there is one (the same values to rounding)."""
    if kernels.available():
        keys = np.empty(7)
        kernels.center_quat_into(pose, frame.center, keys)
        if keys[6] == keys[6]:  # NaN: a degenerate rotation, which matrix_to_quat rejects
            return keys[:3], keys[3:]
    return frame.world_center(pose), se3.matrix_to_quat(pose[:3, :3])


class PoseTree:
    """Per node: pose, parent, signed distance ``sd`` (the sliding RRT's) and ``subdivisions``
    (the checked poses on the edge from the parent, RRT-Connect's)."""

    def __init__(self, root: FloatArray, frame: TwistFrame, capacity: int = 1024, sd: float = 0.0) -> None:
        self.frame = frame
        self.poses = np.zeros((capacity, 4, 4))
        self.centers = np.zeros((capacity, 3))
        self.quats = np.zeros((capacity, 4))
        self.parents = np.full(capacity, -1, dtype=np.int64)
        self.sd = np.zeros(capacity)
        self.subdivisions = np.ones(capacity, dtype=np.int64)
        self.size = 0
        self.add(root, -1, sd=sd)

    def add(self, pose: FloatArray, parent: int, subdivisions: int = 1, sd: float = 0.0) -> int:
        if self.size == self.poses.shape[0]:
            n = self.size
            self.poses = np.concatenate([self.poses, np.zeros((n, 4, 4))])
            self.centers = np.concatenate([self.centers, np.zeros((n, 3))])
            self.quats = np.concatenate([self.quats, np.zeros((n, 4))])
            self.parents = np.concatenate([self.parents, np.full(n, -1, dtype=np.int64)])
            self.sd = np.concatenate([self.sd, np.zeros(n)])
            self.subdivisions = np.concatenate([self.subdivisions, np.ones(n, dtype=np.int64)])
        i = self.size
        self.poses[i] = pose
        self.centers[i], self.quats[i] = _node_keys(self.poses[i], self.frame)
        self.parents[i] = parent
        self.sd[i] = sd
        self.subdivisions[i] = subdivisions
        self.size += 1
        return i

    def distances(self, pose: FloatArray) -> FloatArray:
        """Weighted distance ``|delta centre| + rho * angle`` of every node to ``pose``."""
        n = self.size
        dc = se3.norm3(self.centers[:n] - self.frame.world_center(pose))
        dots = np.abs(self.quats[:n] @ se3.matrix_to_quat(pose[:3, :3]))
        return dc + self.frame.rho * 2.0 * np.arccos(np.clip(dots, 0.0, 1.0))

    def nearest(self, pose: FloatArray) -> int:
        return int(np.argmin(self.distances(pose)))

    def chain(self, i: int) -> list[int]:
        """Node indices from the root to ``i``."""
        out = []
        while i >= 0:
            out.append(i)
            i = int(self.parents[i])
        return out[::-1]

    def path_to(self, i: int) -> FloatArray:
        """The poses from the root to node ``i``."""
        return self.poses[self.chain(i)].copy()
