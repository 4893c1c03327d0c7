"""Grasp geometry of the two grippers: where each part is held and whether the grippers stay clear.

A grasp is the pose of a part's mesh frame in the TCP frame (``left_grasp``: B1 in the left TCP
frame, ``right_grasp``: B2 in the right one); the TCP's z axis is the approach direction, the
fingers close along its y axis. :func:`choose_grasps` gives a problem's grasps: the caller's, else
the assembly's own (:func:`assembly_grasps`) unless those make the grippers collide along the
relative path (capsule model, :func:`grasps_clearance`), else :func:`default_grasps`: each part held
at one end, ``GRASP_DEPTH_M`` of it between the fingers, from the direction whose gripper stays
clearest of both parts along the path (a capsule model of gripper and wrist; the placement search
then checks the full collision model), B2's among those whose opened fingers clear both parts at
the release (opened to :func:`release_opening`, with the cell's safety margin:
:func:`release_needs`) where there are any, and of those first the one whose opened gripper can
also retreat (:func:`retreat_clear`). :func:`grip_opening` is how far a gripper closes on its part;
:func:`release_opening` how far R2 opens at the release, :func:`retreat_distance` how far it must
then move along a free direction of its fingers (:data:`RETREAT_DIRECTIONS`) to be clear of the
assembled pair.

Every gripper term is the cell's tool's (``tool``, a :class:`~twinfit_core.cell.config.ToolConfig`;
None = the default 2F-85 tool, :func:`cell_tool`): its TCP places the wrist behind the part, and a
tool without a gripper (``gripper: none``, the part held at the TCP) has no finger capsules, so no
finger clearance counts, no release opening ranks its grasps and nothing needs a retreat to leave
its fingers.
"""

from __future__ import annotations

import functools
import hashlib
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.cell.config import ToolConfig
from twinfit_core.cell.geometry import gripper_capsules

GRASP_DEPTH_M = 0.02
"""Default grasps: how far (m) a part may reach behind the TCP, towards the gripper."""


def end_grasp(vertices: np.ndarray, approach: np.ndarray, depth_m: float = GRASP_DEPTH_M,
              spin: float = 0.0) -> np.ndarray:
    """Grasp (pose of the part in the TCP frame) of a part held at one end.

    The gripper comes along ``approach`` (a direction in the part's frame, from the gripper into the
    part) = the TCP's z axis; the TCP lies on the line through the part's vertex centroid along that
    axis, ``depth_m`` inside the part's first extreme in that direction (so ``depth_m`` of the part is
    between the fingers and the rest sticks out beyond the fingertips). ``spin`` turns the TCP's x/y
    (the fingers close along y) about z from a fixed orthonormal choice.
    """
    v = np.asarray(vertices, dtype=float)
    a = np.asarray(approach, dtype=float)
    a = a / np.linalg.norm(a)
    c = v.mean(axis=0)
    s_min = float((v @ a).min())
    tcp_origin = c - (c @ a) * a + (s_min + depth_m) * a
    helper = np.eye(3)[int(np.argmin(np.abs(a)))]
    x = np.cross(helper, a)
    x /= np.linalg.norm(x)
    y = np.cross(a, x)
    x, y = np.cos(spin) * x + np.sin(spin) * y, -np.sin(spin) * x + np.cos(spin) * y
    R = np.column_stack([x, y, a])  # TCP axes in the part frame
    return se3.inverse(se3.make(R, tcp_origin))


def grip_opening(vertices: np.ndarray, grasp: np.ndarray, stroke: float = 0.085, margin_m: float = 0.002) -> float:
    """Gripper opening (m) for a grasp: twice the part's largest |y| (TCP frame) between the finger
    pads (TCP z in [-0.035, 0.005]) plus ``margin_m`` each side, at most ``stroke``."""
    pts = se3.transform_points(np.asarray(grasp, dtype=float), np.asarray(vertices, dtype=float))
    region = pts[(pts[:, 2] >= -0.035) & (pts[:, 2] <= 0.005)]
    if len(region) == 0:
        return float(stroke)
    return float(min(stroke, 2.0 * np.abs(region[:, 1]).max() + 2.0 * margin_m))


def default_grasp(vertices: np.ndarray, depth_m: float = GRASP_DEPTH_M) -> np.ndarray:
    """:func:`end_grasp` approaching along the part's +z axis."""
    return end_grasp(vertices, np.array([0.0, 0.0, 1.0]), depth_m)


def exit_direction(moving_vertices: np.ndarray, relative_path: np.ndarray) -> np.ndarray:
    """Unit direction (B1's frame) in which B2's centroid leaves: from the assembled pose (last) to the
    first pose of the assembly-direction path; +z when the centroid does not move."""
    c = np.asarray(moving_vertices, dtype=float).mean(axis=0)
    path = np.asarray(relative_path, dtype=float)
    d = se3.transform_points(path[0], c[None])[0] - se3.transform_points(path[-1], c[None])[0]
    n = float(np.linalg.norm(d))
    return d / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])


WRIST_CAPSULE = ((0.0, 0.0, 0.0), (0.0, 0.0, -0.1), 0.045)
"""Default grasps: wrist 3 behind the flange (flange frame ``tool0``, m), added to the tool's capsules."""
DEFAULT_TOOL = ToolConfig()
"""The 2F-85 tool of the default cell: what the grasp functions rank with when given no tool."""
SPINS = (0.0, 0.25 * np.pi, 0.5 * np.pi, 0.75 * np.pi)


def _directions() -> np.ndarray:
    """The 26 unit directions of a cube's faces, edges and corners."""
    g = np.array([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)],
                 dtype=float)
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def _subsample(points: np.ndarray, count: int) -> np.ndarray:
    if len(points) <= count:
        return points
    return points[np.random.default_rng(0).choice(len(points), count, replace=False)]


def _segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of ``points (P, 3)`` to the segments ``a[k] -> b[k]`` (``(K, 3)`` each) -> ``(P, K)``."""
    ab = b - a  # (K, 3)
    rel = points[:, None, :] - a[None]  # (P, K, 3)
    t = np.clip(np.einsum("pkj,kj->pk", rel, ab) / np.maximum(np.einsum("kj,kj->k", ab, ab), 1e-18), 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * ab[None], axis=-1)


def cell_tool(cell: Any) -> ToolConfig:
    """The tool the grasps of ``cell`` are ranked with: its ``tool`` (a ToolConfig), else the 2F-85's."""
    tool = getattr(cell, "tool", None)
    return tool if isinstance(tool, ToolConfig) else DEFAULT_TOOL


def _capsule_arrays(opening: float, tool: ToolConfig | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The tool's gripper (the cell geometry's 2F-85 at ``opening``; none without a gripper) plus the
    wrist, in the TCP frame: ``(p0 (K, 3), p1 (K, 3), radius (K,), is_finger (K,))``."""
    return _tool_capsules(round(float(opening), 6), DEFAULT_TOOL if tool is None else tool)


@functools.lru_cache(maxsize=256)
def _tool_capsules(opening: float, tool: ToolConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    tool0_tcp = tool.tool0_tcp  # the capsules come in the flange frame: bring them to the TCP's
    to_tcp = se3.inverse(tool0_tcp)
    caps = gripper_capsules(tool0_tcp, opening) if tool.has_gripper else ()
    p0 = np.array([c.p0 for c in caps] + [WRIST_CAPSULE[0]], dtype=float)
    p1 = np.array([c.p1 for c in caps] + [WRIST_CAPSULE[1]], dtype=float)
    radius = np.array([c.radius for c in caps] + [WRIST_CAPSULE[2]], dtype=float)
    finger = np.array([c.kind.startswith("finger") for c in caps] + [False], dtype=bool)
    return se3.transform_points(to_tcp, p0), se3.transform_points(to_tcp, p1), radius, finger


def gripper_points(grasp: np.ndarray, opening: float, per_capsule: int = 8,
                   tool: ToolConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Points along the axes of the tool's gripper (+ wrist) capsules in the held PART's frame, and their radii."""
    p0, p1, radius, _ = _capsule_arrays(opening, tool)
    s = np.linspace(0.0, 1.0, per_capsule)[None, :, None]
    pts = (p0[:, None, :] + s * (p1 - p0)[:, None, :]).reshape(-1, 3)
    return se3.transform_points(se3.inverse(np.asarray(grasp, dtype=float)), pts), np.repeat(radius, per_capsule)


def _grasp_clearance(own: np.ndarray, other: np.ndarray, grasp: np.ndarray, opening: float,
                     other_gripper: tuple[np.ndarray, np.ndarray] | None = None,
                     tool: ToolConfig | None = None) -> float:
    """Smallest clearance (m) of the tool at ``grasp`` to the held part ``own (M, 3)`` (fingers
    excluded: they hold it), to the other part at every path pose ``other (N, M, 3)`` (own frame) and,
    if given, to the other gripper's capsule points ``(N, K, 3)`` with radii ``(K,)``."""
    p0, p1, radius, finger = _capsule_arrays(opening, tool)
    best = _gripper_clearance(other.reshape(-1, 3), grasp, opening, tool)
    body = ~finger
    own_d = _segment_distances(se3.transform_points(grasp, own), p0[body], p1[body]) - radius[body]
    best = min(best, float(own_d.min()))
    if other_gripper is not None:
        pts, r = other_gripper
        g_r = np.broadcast_to(r, pts.shape[:-1]).reshape(-1)
        d = _segment_distances(se3.transform_points(grasp, pts.reshape(-1, 3)), p0, p1) - radius - g_r[:, None]
        best = min(best, float(d.min()))
    return best


def _path_sample(relative_path: np.ndarray, count: int) -> np.ndarray:
    path = np.asarray(relative_path, dtype=float)
    return path[np.unique(np.linspace(0, len(path) - 1, min(len(path), count)).round().astype(int))]


def grasps_clearance(static_vertices: np.ndarray, moving_vertices: np.ndarray, relative_path: np.ndarray,
                     left_grasp: np.ndarray, right_grasp: np.ndarray, path_samples: int = 40,
                     points: int = 120, tool: ToolConfig | None = None) -> float:
    """Smallest clearance (m, capsule model of ``tool``) of the two grippers to the parts and to each
    other along the relative path (negative: they collide wherever the placement is)."""
    V1 = _subsample(np.asarray(static_vertices, dtype=float), points)
    V2 = _subsample(np.asarray(moving_vertices, dtype=float), points)
    q = _path_sample(relative_path, path_samples)
    w1, w2 = grip_opening(V1, left_grasp), grip_opening(V2, right_grasp)
    c1 = _grasp_clearance(V1, se3.transform_points(q, V2), left_grasp, w1, tool=tool)
    g1_pts, g1_r = gripper_points(left_grasp, w1, tool=tool)
    c2 = _grasp_clearance(V2, se3.transform_points(se3.inverse(q), V1), right_grasp, w2,
                          (se3.transform_points(se3.inverse(q), g1_pts), g1_r), tool)
    return min(c1, c2)


def release_clearance(static_vertices: np.ndarray, moving_vertices: np.ndarray, assembled: np.ndarray,
                      right_grasp: np.ndarray, opening: float, points: int = 120,
                      tool: ToolConfig | None = None) -> float:
    """Smallest clearance (m, capsule model, fingers included) of R2's gripper at ``right_grasp``
    opened to ``opening`` from both parts at the ``assembled`` relative pose: the release, where the
    cell's collision world counts R2's opened fingers against B2 too (within its safety margin)."""
    V1 = _subsample(np.asarray(static_vertices, dtype=float), points)
    V2 = _subsample(np.asarray(moving_vertices, dtype=float), points)
    return _gripper_clearance(_release_points(V1, V2, assembled), right_grasp, opening, tool)


def _release_points(V1: np.ndarray, V2: np.ndarray, assembled: np.ndarray) -> np.ndarray:
    """Both parts' points at the ``assembled`` relative pose in B2's frame: what R2's opened
    fingers must clear at the release."""
    return np.vstack([V2, se3.transform_points(se3.inverse(np.asarray(assembled, dtype=float)), V1)])


RELEASE_SLACK_M = 0.002
"""Added to the cell's safety margin for the release clearance of :func:`default_grasps` (its
vertices are subsampled; the collision world checks the whole meshes)."""


def release_needs(cell: Any) -> tuple[float, float] | None:
    """``(stroke, clearance)`` of a cell's release for :func:`default_grasps`: the widest opening of
    its gripper and the clearance its collision world needs at the release, the safety margin plus
    :data:`RELEASE_SLACK_M` (None for a cell without them, or whose tool has no gripper: no fingers
    open there). R2 opens to :func:`release_opening`."""
    if not cell_tool(cell).has_gripper:
        return None
    gripper = getattr(cell, "gripper", None)
    stroke, margin = getattr(gripper, "stroke", None), getattr(cell, "safety_margin", None)
    if stroke is None or margin is None:
        return None
    return float(stroke), float(margin) + RELEASE_SLACK_M


RETREAT_CHECK_M = 0.05
""":func:`default_grasps`: how far R2's opened gripper must be able to retreat (the operation's default)."""
RELEASE_OPENINGS = 5
""":func:`release_opening` compares this many openings, from the part's width plus the clearance to the stroke."""


def release_opening(static_vertices: np.ndarray, moving_vertices: np.ndarray, assembled: np.ndarray,
                    right_grasp: np.ndarray, stroke: float, clearance: float,
                    tool: ToolConfig | None = None) -> float:
    """R2's opening (m) at the release: at least B2's width between the pads plus ``clearance`` each
    side (:func:`grip_opening`), at most ``stroke``; of :data:`RELEASE_OPENINGS` openings in that
    range, the one whose gripper stays clearest of both parts at the ``assembled`` relative pose
    (capsule model, every vertex), the smallest among those within 1 mm of the best. Opening wider
    than the part needs only moves the fingers towards whatever lies beside them."""
    V2 = np.asarray(moving_vertices, dtype=float)
    points = _release_points(np.asarray(static_vertices, dtype=float), V2, assembled)
    openings = _release_openings(V2, right_grasp, stroke, clearance)
    clear = np.array([_gripper_clearance(points, right_grasp, w, tool) for w in openings])
    return float(openings[int(np.flatnonzero(clear >= clear.max() - 1e-3)[0])])


def _release_openings(moving_vertices: np.ndarray, grasp: np.ndarray, stroke: float, clearance: float) -> np.ndarray:
    """The openings :func:`release_opening` compares, narrowest first."""
    narrow = grip_opening(moving_vertices, grasp, stroke, margin_m=clearance)
    return np.unique(np.linspace(narrow, float(stroke), RELEASE_OPENINGS).round(6))


RETREAT_DIRECTIONS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("back along its tool z", (0.0, 0.0, -1.0)),
    ("along its tool x", (1.0, 0.0, 0.0)),
    ("along its tool -x", (-1.0, 0.0, 0.0)),
    ("back and along its tool x", (0.5 ** 0.5, 0.0, -(0.5 ** 0.5))),
    ("back and along its tool -x", (-(0.5 ** 0.5), 0.0, -(0.5 ** 0.5))),
)
"""Free directions of an opened parallel gripper (its TCP frame), in the order R2's retreat tries
them: back along the tool axis, then in the plane of the finger pads (normal to the closing axis y,
so the part slides out between the pads), then both at once. Along y a pad would push into the part."""
RETREAT_MAX_M = 0.3


def retreat_distance(points_tcp: np.ndarray, opening: float, direction: np.ndarray, clearance: float,
                     max_m: float = RETREAT_MAX_M, tool: ToolConfig | None = None) -> float | None:
    """How far (m, rounded up to the mm) a gripper opened to ``opening`` must move along
    ``direction`` (its TCP frame) until no point of ``points_tcp`` (the assembled pair in its TCP
    frame, e.g. :func:`surface_points`) lies between or beside its fingers any more: inside the box
    around both fingers (pads and linkages, capsule model) grown by ``clearance``, now or later on
    the way. None if farther than ``max_m``. However wide the gripper opened, a part between its
    fingers is not released until it is out of that box: the arm holding it could not move it away.
    A ``tool`` without fingers has nothing to leave: 0."""
    p0, p1, radius, finger = _capsule_arrays(opening, tool)
    if not np.any(finger):
        return 0.0
    ends = np.vstack([p0[finger], p1[finger]])
    grow = float(radius[finger].max()) + float(clearance)
    lo, hi = ends.min(axis=0) - grow, ends.max(axis=0) + grow
    u = np.asarray(direction, dtype=float)
    u = u / np.linalg.norm(u)
    pts = np.asarray(points_tcp, dtype=float)
    # the gripper moved by d u = the points moved by -d u: point p is in the box for d in [d_in, d_out]
    d_in, d_out = np.zeros(len(pts)), np.full(len(pts), np.inf)
    for i in range(3):
        if abs(u[i]) < 1e-12:
            inside = (pts[:, i] >= lo[i]) & (pts[:, i] <= hi[i])
            d_out = np.where(inside, d_out, -np.inf)
            continue
        a, b = (pts[:, i] - hi[i]) / u[i], (pts[:, i] - lo[i]) / u[i]
        d_in, d_out = np.maximum(d_in, np.minimum(a, b)), np.minimum(d_out, np.maximum(a, b))
    crossing = d_out >= d_in
    if not np.any(crossing):
        return 0.0
    d = float(np.ceil(d_out[crossing].max() * 1000.0 - 1e-9) / 1000.0)
    return d if d <= max_m else None


def retreat_clear(points: np.ndarray, grasp: np.ndarray, opening: float, distance_m: float, clearance: float,
                  samples: int = 4, tool: ToolConfig | None = None) -> bool:
    """Whether the gripper at ``grasp`` opened to ``opening`` can move ``distance_m`` along one of
    :data:`RETREAT_DIRECTIONS` keeping ``clearance`` from ``points`` (the parts at the release, in the
    held part's frame; capsule model, ``samples`` positions along each direction)."""
    pts = se3.transform_points(np.asarray(grasp, dtype=float), np.asarray(points, dtype=float))
    p0, p1, radius, _ = _capsule_arrays(opening, tool)
    steps = np.linspace(0.0, float(distance_m), samples + 1)[1:]
    for _, u in RETREAT_DIRECTIONS:
        moved = pts[None, :, :] - steps[:, None, None] * np.asarray(u)[None, None, :]
        if float((_segment_distances(moved.reshape(-1, 3), p0, p1) - radius).min()) >= clearance:
            return True
    return False


def surface_points(vertices: np.ndarray, faces: np.ndarray, spacing_m: float = 0.005,
                   max_points: int = 50_000) -> np.ndarray:
    """Points on a mesh's surface about ``spacing_m`` apart (area-weighted random samples, seeded,
    at most ``max_points``) plus its vertices: what a vertex-only test misses on large faces."""
    V = np.asarray(vertices, dtype=float)
    F = np.asarray(faces, dtype=np.int64)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    count = int(min(max_points, np.ceil(area.sum() / spacing_m ** 2)))
    if count <= 0 or area.sum() <= 0.0:
        return V
    rng = np.random.default_rng(0)
    face = rng.choice(len(F), size=count, p=area / area.sum())
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    w = np.column_stack([1.0 - s, s * (1.0 - r2), s * r2])
    return np.vstack([V, w[:, :1] * a[face] + w[:, 1:2] * b[face] + w[:, 2:] * c[face]])


def _gripper_clearance(points: np.ndarray, grasp: np.ndarray, opening: float, tool: ToolConfig | None = None) -> float:
    """Smallest clearance of all the tool's capsules (fingers included) at ``opening`` from
    ``points`` in the held part's frame."""
    p0, p1, radius, _ = _capsule_arrays(opening, tool)
    return float((_segment_distances(se3.transform_points(grasp, points), p0, p1) - radius).min())


def default_grasps(static_vertices: np.ndarray, moving_vertices: np.ndarray, relative_path: np.ndarray,
                   depth_m: float = GRASP_DEPTH_M, path_samples: int = 40, points: int = 120,
                   left_grasp: np.ndarray | None = None,
                   release: tuple[float, float] | None = None,
                   tool: ToolConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) grasps for an assembly without its own: each part held at one end (:func:`end_grasp`).

    First B1's grasp (unless ``left_grasp`` is given), then B2's: among 26 approach directions (cube
    faces, edges, corners; part frame) x 4 finger orientations x 3 depths (``depth_m``, its half and
    quarter), the grasp whose gripper (``tool``'s capsules: the 2F-85's at :func:`grip_opening`, none
    for a tool without a gripper, plus the wrist behind its flange) keeps the largest clearance from the held part, from the other part and (for B2) from B1's
    gripper over the relative path (``path_samples`` poses, ``points`` vertices); among those within
    1 mm of the best, the deepest, then the one closest to the natural choice: B2 held from the side
    it leaves towards (:func:`exit_direction`), B1 from the opposite side. With ``release``
    (``(stroke, clearance)``: the cell's widest gripper opening and the clearance its collision
    world needs, its safety margin and a little for the subsampled vertices), B2's grasps whose
    :func:`release_clearance` reaches that clearance at one of the openings :func:`release_opening`
    compares come first (ranked as above), the others after them by the least of both clearances:
    opened at the assembled pose, R2's fingers must clear both parts, or no placement can release
    B2; of those, the first whose opened gripper also moves :data:`RETREAT_CHECK_M` along one of
    :data:`RETREAT_DIRECTIONS` with that clearance (:func:`retreat_clear`) comes first.
    """
    V1 = _subsample(np.asarray(static_vertices, dtype=float), points)
    V2 = _subsample(np.asarray(moving_vertices, dtype=float), points)
    path = np.asarray(relative_path, dtype=float)
    q = _path_sample(path, path_samples)
    d = exit_direction(moving_vertices, path)
    R_asm = path[-1, :3, :3]
    dirs = _directions()

    def ranked(own: np.ndarray, other: np.ndarray, natural: np.ndarray,
               other_gripper: tuple[np.ndarray, np.ndarray] | None,
               release_points: np.ndarray | None = None) -> list[tuple[float, bool, np.ndarray]]:
        """Candidates best first: (score, releases, grasp of the subsampled part) -- releases (with
        ``release_points``: the release clear), score, depth, naturalness."""
        depths = [dp for dp in (depth_m, depth_m / 2, depth_m / 4) if dp > 0]
        cands = [(natural, 0.0, dp) for dp in depths] + [(a, sp, dp) for dp in depths for a in dirs for sp in SPINS]
        out = []
        for i, (a, sp, dp) in enumerate(cands):
            g = end_grasp(own, a, dp, sp)
            score = _grasp_clearance(own, other, g, grip_opening(own, g), other_gripper, tool)
            releases, opening = True, 0.0
            if release_points is not None and release is not None:
                # releases where one of release_opening's openings (narrowest first) clears both parts
                opened = -np.inf
                for opening in _release_openings(own, g, release[0], release[1]):
                    opened = max(opened, _gripper_clearance(release_points, g, opening, tool))
                    if opened >= release[1]:
                        break
                releases = opened >= release[1]
                score = score if releases else min(score, opened)
            out.append((releases, round(score, 3), dp, float(a @ natural), -i, a, sp, g, opening))
        out.sort(key=lambda t: t[:5], reverse=True)
        if release_points is not None and release is not None:
            # of the grasps that release, the first whose opened gripper can also retreat comes first
            # (checked best first, so mostly once)
            for k, t in enumerate(out):
                if not t[0]:
                    break
                if retreat_clear(release_points, t[7], t[8], RETREAT_CHECK_M, release[1], tool=tool):
                    out.insert(0, out.pop(k))
                    break
        return [(t[1], t[0], (t[5], t[6], t[2])) for t in out]

    inv_q = se3.inverse(q)
    release_points = _release_points(V1, V2, path[-1]) if release is not None else None
    if left_grasp is not None:
        left_options = [left_grasp]
    else:  # the three best distinct approach directions for B1; B2's choice decides between them
        left_options, seen = [], []
        for _, _, (a, sp, dp) in ranked(V1, se3.transform_points(q, V2), d, None):
            if any(float(a @ b) > 0.99 for b in seen):
                continue
            seen.append(a)
            left_options.append(end_grasp(static_vertices, a, dp, sp))
            if len(left_options) == 3:
                break
    best: tuple[bool, float, np.ndarray, np.ndarray] | None = None
    for left in left_options:
        g1_pts, g1_r = gripper_points(left, grip_opening(V1, left), tool=tool)
        score, releases, (a, sp, dp) = ranked(V2, se3.transform_points(inv_q, V1), -(R_asm.T @ d),
                                              (se3.transform_points(inv_q, g1_pts), g1_r), release_points)[0]
        right = end_grasp(moving_vertices, a, dp, sp)
        total = min(score, grasps_clearance(V1, V2, path, left, right, path_samples, points, tool))
        if best is None or (releases and not best[0]) or (releases == best[0] and total > best[1] + 1e-3):
            best = (releases, total, left, right)
    assert best is not None
    return best[2], best[3]


def assembly_grasps(assembly: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The grasps an Assembly suggests: ``metadata["grasps"]`` (``{"static": Grasp, "moving": Grasp}``
    with ``part_in_tcp``, as the built-in assembly has) or attributes ``left_grasp``/``right_grasp``."""
    left = getattr(assembly, "left_grasp", None)
    right = getattr(assembly, "right_grasp", None)
    grasps = (getattr(assembly, "metadata", None) or {}).get("grasps")
    if isinstance(grasps, dict):
        for key, side in (("static", "left"), ("moving", "right")):
            g = grasps.get(key, grasps.get(side))
            g = getattr(g, "part_in_tcp", g)
            if g is not None:
                if side == "left":
                    left = g
                else:
                    right = g
    return (None if left is None else np.asarray(left, dtype=float),
            None if right is None else np.asarray(right, dtype=float))


_GRASP_CACHE: dict[str, tuple[np.ndarray, np.ndarray]] = {}
"""Default grasps by a hash of the parts, the path, B1's grasp, the release needs and the tool."""


def _cached_default_grasps(V1: np.ndarray, V2: np.ndarray, path: np.ndarray, left: np.ndarray | None,
                           release: tuple[float, float] | None, tool: ToolConfig) -> tuple[np.ndarray, np.ndarray]:
    h = hashlib.sha256()
    for arr in (V1, V2, path) + ((left,) if left is not None else ()):
        h.update(np.ascontiguousarray(arr, dtype=float).tobytes())
    h.update(repr((release, tool.gripper, tool.tcp_xyz, tool.tcp_rpy)).encode())
    key = h.hexdigest()
    if key not in _GRASP_CACHE:
        _GRASP_CACHE[key] = default_grasps(V1, V2, path, left_grasp=left, release=release, tool=tool)
    return _GRASP_CACHE[key]


def choose_grasps(assembly: Any, relative_path: np.ndarray, cell: Any, left_grasp: np.ndarray | None = None,
                  right_grasp: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(left, right)`` grasps of a problem: the caller's, else the assembly's own, else the default
    (see the module doc), each judged with ``cell``'s tool (:func:`cell_tool`)."""
    tool = cell_tool(cell)
    V1 = np.asarray(assembly.static.vertices, dtype=float)
    V2 = np.asarray(assembly.moving.vertices, dtype=float)
    path = np.asarray(relative_path, dtype=float)
    own_left, own_right = assembly_grasps(assembly)
    lg = left_grasp if left_grasp is not None else own_left
    rg = right_grasp if right_grasp is not None else own_right
    if lg is None or rg is None or (
            (left_grasp is None or right_grasp is None)
            and grasps_clearance(V1, V2, path, lg, rg, tool=tool) < 0.0):
        # no grasps, or the assembly's own make the grippers collide along this path: choose B2's
        # (and B1's if it has none) so that the grippers stay clear of each other and the parts
        keep_left = left_grasp if left_grasp is not None else lg if rg is not None or right_grasp is None else None
        lg, rg_auto = _cached_default_grasps(V1, V2, path, keep_left, release_needs(cell), tool)
        rg = right_grasp if right_grasp is not None else rg_auto
    return lg, rg
