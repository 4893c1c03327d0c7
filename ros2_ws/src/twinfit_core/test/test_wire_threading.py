"""Centre lines of wire-like parts and the threading search (a ring slid off a wire)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from twinfit_core import se3
from twinfit_core.freeflying.geometry.centerline import (
    cached_centerline,
    centerline,
    rotation_minimizing_frames,
)
from twinfit_core.freeflying.geometry.engine import TightFitEngine
from twinfit_core.freeflying.geometry.meshes import part_from_arrays
from twinfit_core.freeflying.search.wire_threading import ThreadingConfig, plan_threading


def tube_mesh(curve: np.ndarray, radius: float, sections: int = 24) -> trimesh.Trimesh:
    """A closed tube of ``radius`` around a polyline (rotation-minimizing rings, flat end caps)."""
    frames = rotation_minimizing_frames(curve)
    a = np.linspace(0.0, 2.0 * math.pi, sections, endpoint=False)
    ring = radius * (np.cos(a)[:, None] * frames[:, None, :3, 1] + np.sin(a)[:, None] * frames[:, None, :3, 2])
    V = (curve[:, None, :] + ring).reshape(-1, 3)
    n, m = len(curve), sections
    faces = []
    for i in range(n - 1):
        for j in range(m):
            a0, a1 = i * m + j, i * m + (j + 1) % m
            b0, b1 = a0 + m, a1 + m
            faces += [(a0, a1, b1), (a0, b1, b0)]
    V = np.vstack([V, curve[0], curve[-1]])
    c0, c1 = len(V) - 2, len(V) - 1
    for j in range(m):
        faces.append((c0, (j + 1) % m, j))
        faces.append((c1, (n - 1) * m + j, (n - 1) * m + (j + 1) % m))
    mesh = trimesh.Trimesh(V, np.array(faces), process=True)
    trimesh.repair.fix_normals(mesh)
    assert mesh.is_watertight
    return mesh


def bent_wire(length: float = 0.16, bend_radius: float = 0.03, step: float = 0.002) -> np.ndarray:
    """A straight wire along x that bends a quarter circle up at its far end (metres)."""
    straight = np.stack([np.arange(-length / 2, length / 2, step), np.zeros(0 + int(np.ceil(length / step))),
                         np.zeros(int(np.ceil(length / step)))], axis=1)
    t = np.linspace(0.0, math.pi / 2, 24)[1:]
    arc = np.stack([length / 2 + bend_radius * np.sin(t), np.zeros_like(t), bend_radius * (1 - np.cos(t))], axis=1)
    up = np.stack([np.full(30, length / 2 + bend_radius), np.zeros(30), bend_radius + step * np.arange(1, 31)],
                  axis=1)
    return np.vstack([straight, arc, up])


@pytest.fixture(scope="module")
def ring_on_wire(tmp_path_factory):
    """A 4 mm wire bent at one end and a torus ring (hole 5 mm across) around its middle, 1 mm
    of clearance, the ring's axis along the wire."""
    wire = tube_mesh(bent_wire(), 0.002)
    ring = trimesh.creation.torus(major_radius=0.0055, minor_radius=0.002, major_sections=48, minor_sections=16)
    static = part_from_arrays(wire.vertices, wire.faces, "wire")
    moving = part_from_arrays(ring.vertices, ring.faces, "ring")
    engine = TightFitEngine(static, moving, cache_dir=tmp_path_factory.mktemp("cache"))
    q_start = se3.make(se3.rot_y(math.pi / 2), [-0.02, 0.0, 0.0])  # torus axis z -> wire axis x
    return engine, q_start


def test_centerline_of_a_tube_follows_its_curve():
    curve = bent_wire()
    mesh = tube_mesh(curve, 0.002)
    found = centerline(mesh.vertices, mesh.faces)
    assert found is not None and not found.closed
    assert found.spread < 0.5  # medial points on the curve: a wire
    assert found.radius == pytest.approx(0.002, rel=0.25)
    # every point of the found line lies on the true curve (to a fraction of the radius) ...
    dense = np.concatenate([np.linspace(a, b, 8, endpoint=False) for a, b in zip(curve[:-1], curve[1:], strict=True)])
    gaps = np.min(np.linalg.norm(found.points[:, None] - dense[None], axis=2), axis=1)
    assert float(np.max(gaps)) < 0.6 * 0.002
    # ... and it covers the curve but for the trimmed ends
    true_length = float(np.sum(np.linalg.norm(np.diff(curve, axis=0), axis=1)))
    assert true_length - 12 * 0.002 <= found.length <= true_length
    # the frames do not twist: consecutive normals turn no more than the tangent does
    F = found.frames
    turn_t = np.arccos(np.clip(np.sum(F[1:, :3, 0] * F[:-1, :3, 0], axis=1), -1, 1))
    turn_n = np.arccos(np.clip(np.sum(F[1:, :3, 1] * F[:-1, :3, 1], axis=1), -1, 1))
    assert np.all(turn_n <= turn_t + 1e-6)
    assert np.allclose(np.linalg.det(F[:, :3, :3]), 1.0)


def test_a_ring_is_closed_and_a_block_is_not_a_wire(tmp_path):
    torus = trimesh.creation.torus(major_radius=0.02, minor_radius=0.003, major_sections=64, minor_sections=16)
    ring = centerline(torus.vertices, torus.faces)
    assert ring is None or ring.closed
    box = trimesh.creation.box((0.04, 0.03, 0.02))
    block = centerline(box.vertices, box.faces)
    assert block is None or block.spread > 1.2
    # the cache gives the same line back
    tube = tube_mesh(bent_wire(), 0.002)
    first = cached_centerline(tube.vertices, tube.faces, tmp_path)
    again = cached_centerline(tube.vertices, tube.faces, tmp_path)
    assert first is not None and again is not None and len(list(tmp_path.glob("centerline-*.npz"))) == 1
    assert np.allclose(first.points, again.points) and np.allclose(first.frames, again.frames)


def test_a_loop_whose_tree_path_skips_a_bend_is_still_closed():
    from twinfit_core.freeflying.geometry.centerline import _ends_meet

    radius = 0.004
    a = np.linspace(0.0, 2.0 * math.pi, 360, endpoint=False)
    ring = np.stack([0.02 * np.cos(a), 0.02 * np.sin(a), 0.0 * a], axis=1)
    # the longest tree path of a ring may leave out a bend (a triangular ring: a corner)
    cut = ring[30:-30]  # 60 degrees left out
    assert np.linalg.norm(cut[-1] - cut[0]) > 2.0 * radius  # the ends alone do not meet
    assert _ends_meet(cut, ring, radius)  # but the chord between them runs inside the wire
    # an open C (a quarter left open): its chord crosses the opening, away from the wire
    c_wire = np.stack([0.04 * np.cos(a[:270]), 0.04 * np.sin(a[:270]), 0.0 * a[:270]], axis=1)
    assert not _ends_meet(c_wire, c_wire, radius)


def test_the_centerline_cache_keeps_the_newest_files(tmp_path):
    import os

    from twinfit_core.freeflying.geometry.centerline import prune_centerlines

    for i in range(6):
        f = tmp_path / f"centerline-{i}.npz"
        f.write_bytes(b"x")
        os.utime(f, (1000 + i, 1000 + i))
    (tmp_path / "sdf-other.npz").write_bytes(b"x")  # not a centre line: left alone
    prune_centerlines(tmp_path, keep=tmp_path / "centerline-0.npz", max_files=3)
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == ["centerline-0.npz", "centerline-3.npz", "centerline-4.npz", "centerline-5.npz", "sdf-other.npz"]
    # cached_centerline prunes after writing: a cache full of old files gets bounded
    tube = tube_mesh(bent_wire(), 0.002)
    for i in range(3):
        (tmp_path / f"centerline-old{i}.npz").write_bytes(b"x")
        os.utime(tmp_path / f"centerline-old{i}.npz", (10 + i, 10 + i))
    assert cached_centerline(tube.vertices, tube.faces, tmp_path, max_files=4) is not None
    assert len(list(tmp_path.glob("centerline-*.npz"))) == 4
    assert not list(tmp_path.glob("centerline-old*.npz"))


def test_threading_slides_the_ring_off_the_wire(ring_on_wire):
    engine, q_start = ring_on_wire
    assert float(engine.signed_distance(q_start[None])[0]) > 0.0005
    reports: list[dict] = []
    q_goal = se3.make(np.eye(3), [-0.3, 0.0, 0.0])
    result = plan_threading(engine, q_start, ThreadingConfig(time_budget_s=60.0), progress=reports.append,
                            q_goal=q_goal, progress_hz=200.0)
    assert result.success, result.message
    assert reports and {"iterations", "tree_size", "best_distance_to_goal", "elapsed_s"} <= set(reports[-1])
    assert reports[-1]["iterations"] >= reports[0]["iterations"] and math.isfinite(reports[-1]["best_distance_to_goal"])
    path = result.path
    assert np.allclose(path[0], q_start)
    floor = -result.stats["tolerance"]
    assert float(np.min(engine.signed_distance(path))) >= floor - 1e-9
    # it ends clear of the wire, far away: the ring came off an end
    end_centre = path[-1][:3, 3]
    assert float(engine.distance_exact(path[-1:])[0]) > 0.003
    assert float(np.linalg.norm(end_centre)) > 0.08
    # before the escape, the ring travelled along the wire: its centre stayed near the wire's axis
    wire_points = bent_wire()
    centres = path[:, :3, 3]
    near = np.min(np.linalg.norm(centres[:, None] - wire_points[None], axis=2), axis=1)
    assert np.mean(near < 0.004) > 0.5


def test_auto_threads_first_only_a_tight_ring(ring_on_wire):
    """The ring has 1.5 mm (0.008 L) of play on the wire: "auto" leaves threading out for it
    below ``threading_clearance`` 0.005 L and the sliding search takes it off; with the bound
    raised above its clearance, "auto" threads it first."""
    from twinfit_core.freeflying.auto import PlannerConfig, plan_free_flying

    engine, q_start = ring_on_wire
    clearance = float(engine.signed_distance(q_start[None])[0]) / engine.scale
    assert 0.005 < clearance < 0.01
    q_goal = se3.make(np.eye(3), [0.11, 0.0, 0.16])  # past the bent end, turned with it
    loose = plan_free_flying(engine, q_start, q_goal, PlannerConfig(seed=0, time_budget_s=60.0, postprocess=False))
    assert loose.success, loose.message
    assert loose.stats["algorithm"] == "sliding" and "threading_message" not in loose.stats
    tight = plan_free_flying(engine, q_start, q_goal, PlannerConfig(seed=0, time_budget_s=60.0, postprocess=False,
                                                                    threading_clearance=0.01))
    assert tight.success, tight.message
    assert tight.stats["algorithm"] == "threading" and "threaded off" in tight.message


def test_a_ring_that_cannot_come_off_fails_cleanly(tmp_path):
    """The ring on a closed loop of wire: nothing to slide off; a clean "not found"."""
    loop = trimesh.creation.torus(major_radius=0.03, minor_radius=0.002, major_sections=96, minor_sections=16)
    ring = trimesh.creation.torus(major_radius=0.0055, minor_radius=0.002, major_sections=48, minor_sections=16)
    engine = TightFitEngine(part_from_arrays(loop.vertices, loop.faces, "loop"),
                            part_from_arrays(ring.vertices, ring.faces, "ring"), cache_dir=tmp_path)
    q_start = se3.make(se3.rot_x(math.pi / 2), [0.03, 0.0, 0.0])  # ring around the loop's wire at +x
    assert float(engine.signed_distance(q_start[None])[0]) > 0.0005
    result = plan_threading(engine, q_start, ThreadingConfig(time_budget_s=20.0))
    assert not result.success
    assert result.message.startswith("no threading route")
    assert result.path.shape == (1, 4, 4)


def test_dataset_06397_ring_is_threaded_off_its_wire():
    """The ring on a bent wire of the dataset (touching when assembled), slow for the sliding
    RRT: threading finds the way off the wire's end (the search, before post-processing;
    ``twinfit bench freeflying`` measures the whole planner)."""
    from twinfit_core.freeflying import datasets_root, load_dataset_assembly
    from twinfit_core.freeflying.geometry.engine import search_engine

    root = datasets_root()
    if root is None or not (root / "general" / "06397").is_dir():
        pytest.skip("dataset ../shared/datasets/tight-assemblies not found")
    a = load_dataset_assembly(root / "general" / "06397")
    engine = search_engine(TightFitEngine(a.static, a.moving), 2048)
    result = plan_threading(engine, a.q_start, ThreadingConfig(time_budget_s=60.0))
    assert result.success, result.message
    assert "static part's wire" in result.message  # the wire is the static part; the ring slides
    assert result.stats["static_spread"] < 0.5
    floor = -result.stats["tolerance"]
    assert float(np.min(engine.signed_distance(result.path[1:]))) >= floor - 1e-9
    assert float(engine.distance_exact(result.path[-1:])[0]) > 0.02
