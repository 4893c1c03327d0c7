"""The compiled loops (numba) against the numpy code they replace: the same SDF values and
gradients, separating twists, one-pose moves and lookups to rounding, and a process with
``TWINFIT_KERNELS=numpy`` runs the numpy code.

The two are different code paths: they agree to the last bit only where OpenBLAS's and
numpy's kernels round as the compiled loops do, which another CPU (or another
``OPENBLAS_CORETYPE``) need not. So values are compared to tolerances far below anything the
search resolves: distances to 1e-12 of the parts' size, unit vectors and rotations to 1e-9."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from collections.abc import Callable
from typing import TypeVar

import numpy as np
import pytest
from twinfit_core.freeflying import TightFitEngine, builtin_assembly
from twinfit_core.freeflying.geometry import kernels
from twinfit_core.freeflying.search.sliding import separating_twist

T = TypeVar("T")

REL = 1e-12  # distances, relative to the parts' size (a picometre on a 0.1 m part)
UNIT = 1e-9  # gradients and rotation entries (unitless, of order one)

pytestmark = pytest.mark.skipif(not kernels.available(), reason="numba is not installed (or TWINFIT_KERNELS=numpy): "
                                "the compiled loops are optional, the numpy code is tested everywhere else")


@pytest.fixture(scope="module")
def fields():
    a = builtin_assembly()
    engine = TightFitEngine(a.static, a.moving, resolution=2e-4)
    return [engine.sdf_static, engine.sdf_moving]


@pytest.fixture
def numpy_only(monkeypatch):
    """Runs the numpy code in this process (the compiled loops taken out for the test)."""
    monkeypatch.setattr(kernels, "_compiled", {"done": True})


def _probe_points(field, seed: int) -> np.ndarray:
    """Points inside the field's box (fine bricks and far cells), beyond it, and on brick nodes."""
    rng = np.random.default_rng(seed)
    lo = field.origin
    hi = field.origin + np.asarray(field.cell_index.shape) * field.h * field.brick
    span = hi - lo
    inside = rng.uniform(lo, hi, (6000, 3))
    beyond = rng.uniform(lo - 0.3 * span, hi + 0.3 * span, (3000, 3))
    nodes = lo + field.h * rng.integers(0, np.asarray(field.cell_index.shape) * field.brick, (1000, 3))
    return np.concatenate([inside, beyond, nodes])


def _queries(field, pts: np.ndarray) -> tuple[list, tuple]:
    """A field's values and gradients at ``pts``, and at seven of them shaped ``(7, 1, 3)``."""
    return [field.query(pts, gradient=g) for g in (False, True)], field.query(pts[:7].reshape(7, 1, 3), gradient=True)


def _close(a, b, atol: float) -> None:
    np.testing.assert_allclose(a, b, rtol=0, atol=atol)


def _size(field) -> float:
    """The edge of a field's box: the distance scale of its values."""
    return float(np.max(np.asarray(field.cell_index.shape) * field.h * field.brick))


def test_sdf_query_compiled_gives_the_numpy_values(fields, monkeypatch) -> None:
    for k, field in enumerate(fields):
        tol = REL * _size(field)
        pts = _probe_points(field, k)
        (compiled, compiled_small), (reference, reference_small) = _compiled_and_numpy(
            functools.partial(_queries, field, pts), monkeypatch)
        (v0, none0), (v1, g1) = compiled
        (r0, rnone), (r1, rg1) = reference
        assert none0 is None and rnone is None
        _close(v0, r0, tol)
        _close(v1, r1, tol)
        _close(g1, rg1, UNIT)
        # shapes follow the input's leading dimensions
        assert compiled_small[0].shape == (7, 1) and compiled_small[1].shape == (7, 1, 3)
        _close(compiled_small[0], reference_small[0], tol)
        _close(compiled_small[1], reference_small[1], UNIT)
        # the probe really covers both branches and the outside of the box
        ids = field.cell_index.reshape(-1)
        assert np.any(ids >= 0) and np.any(ids < 0)
        assert np.any(v0 > 20 * field.h) and np.any(np.abs(v0) < 2 * field.h)


def test_separating_twist_compiled_matches_the_python_sweeps(numpy_only) -> None:
    rng = np.random.default_rng(3)
    problems = []
    for _ in range(400):
        m = int(rng.integers(0, 14))
        problems.append((rng.normal(size=(m, 6)), rng.normal(size=m) * 0.01, int(rng.integers(1, 80))))
    reference = [separating_twist(a, b, iterations=it) for a, b, it in problems]
    kernels._compiled.clear()  # numpy_only's patch replaced the dict: compile again into it
    assert kernels.available()
    for (a, b, it), ref in zip(problems, reference, strict=True):
        xi = separating_twist(a, b, iterations=it)
        assert xi.shape == (6,)
        # the same sweeps; the dot products may round differently on a CPU without FMA
        np.testing.assert_allclose(xi, ref, rtol=0, atol=1e-12)
    # orthogonal rows: the least-norm twist is exact after one sweep
    np.testing.assert_array_equal(separating_twist(2.0 * np.eye(6), np.arange(6.0)), np.arange(6.0) / 2.0)
    assert np.count_nonzero([np.any(r != 0) for r in reference]) > 300  # not a test of zeros


def test_environment_turns_the_compiled_loops_off() -> None:
    code = ("from twinfit_core.freeflying import builtin_assembly, TightFitEngine;"
            "from twinfit_core.freeflying.geometry import kernels;"
            "import numpy as np;"
            "a = builtin_assembly(); e = TightFitEngine(a.static, a.moving, resolution=2e-4);"
            "print(kernels.available(), float(e.signed_distance(a.q_start[None])[0]), e.scale)")
    out = {}
    for mode in ("numpy", "numba"):
        env = dict(os.environ, TWINFIT_KERNELS=mode)
        run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr
        flag, value, scale = run.stdout.split()
        out[mode] = (flag, float(value), float(scale))
    assert out["numpy"][0] == "False" and out["numba"][0] == "True"
    assert out["numpy"][1] == pytest.approx(out["numba"][1], abs=REL * out["numba"][2])


def test_non_finite_points_stay_in_the_tables(fields) -> None:
    """NaN or infinite coordinates give a NaN or large value, never a read outside the field's
    tables (the compiled loop does not check bounds)."""
    field = fields[0]
    pts = np.array([[np.nan, 0.0, 0.0], [np.inf, 0.0, 0.0], [-np.inf, 1.0, 0.0], [0.0, 0.0, 0.0]])
    val, grad = field.query(pts, gradient=True)
    assert np.isnan(val[0]) and val[1] == np.inf and val[2] == np.inf
    assert np.isfinite(val[3]) and np.all(np.isfinite(grad[3]))


def _compiled_and_numpy(run: Callable[[], T], monkeypatch: pytest.MonkeyPatch) -> tuple[T, T]:
    """``run()`` with the compiled loops, then with the numpy code (the loops taken out meanwhile)."""
    assert kernels.available()
    compiled = run()
    monkeypatch.setattr(kernels, "_compiled", {"done": True})
    assert not kernels.available()
    reference = run()
    monkeypatch.undo()
    assert kernels.available()
    return compiled, reference


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    from twinfit_core import se3

    q = rng.normal(size=4)
    return se3.make(se3.quat_to_matrix(q / np.linalg.norm(q)), rng.normal(size=3))


def test_one_pose_steps_compiled_give_the_numpy_values(monkeypatch) -> None:
    """The search's one-pose moves (a scaled twist applied, the weighted pose distance and the twist
    between two poses, a step projected off contact rows, a tree node's keys) by the compiled
    loops and by numpy: equal to rounding (poses of unit size, so absolute tolerances), on
    twists from 1e-10 to 1 (tiny rotations take Rodrigues' series), near and far pose pairs, and
    one to eight rows (numpy's gemv sums two rows or more another way than one)."""
    from twinfit_core.freeflying.geometry.twists import (
        TwistFrame,
        apply_scaled_twist,
        pose_distance,
        twist_between,
    )
    from twinfit_core.freeflying.search.sliding import project_twist
    from twinfit_core.freeflying.search.tree import PoseTree

    rng = np.random.default_rng(11)
    frame = TwistFrame(center=rng.normal(size=3) * 0.3, rho=0.7)
    cases = []
    for n in range(4000):
        q = _random_pose(rng)
        xs = rng.normal(size=6) * 10.0 ** rng.uniform(-10, 0)
        near = apply_scaled_twist(q, rng.normal(size=6) * 10.0 ** rng.uniform(-8, 0), frame)
        rows = rng.normal(size=(int(rng.integers(1, 9)), 6))
        if n % 5 == 0:
            rows = np.concatenate([rows, rows[:1]])  # a repeated row: ties go the same way
        cases.append((q, xs, near if n % 2 else _random_pose(rng), rows, rng.normal(size=6)))

    def run() -> tuple[list[tuple[np.ndarray, np.float64, np.ndarray, np.ndarray]], PoseTree]:
        tree = PoseTree(cases[0][0], frame)
        for *_, q1, _, _ in cases[1:]:
            tree.add(q1, 0)
        return [(apply_scaled_twist(q, xs, frame), pose_distance(q, q1, frame), project_twist(d, rows),
                 twist_between(q, q1, frame)) for q, xs, q1, rows, d in cases], tree

    (compiled, tree), (reference, ref_tree) = _compiled_and_numpy(run, monkeypatch)
    for (a, d, p, w), (ra, rd, rp, rw) in zip(compiled, reference, strict=True):
        _close(a, ra, REL)
        assert d == pytest.approx(rd, rel=REL, abs=REL)
        _close(p, rp, REL * max(1.0, float(np.abs(rp).max())))
        _close(w, rw, REL * max(1.0, float(np.abs(rw).max())))
    # the tree's keys of the nearest-node search (centres, quaternions)
    assert tree.size == ref_tree.size
    _close(tree.centers[: tree.size], ref_tree.centers[: ref_tree.size], REL)
    _close(tree.quats[: tree.size], ref_tree.quats[: ref_tree.size], REL)
    assert sum(float(np.linalg.norm(p)) > 0 for _, _, p, _ in reference) > 1000  # not a test of zeros


def test_nearby_lookup_compiled_gives_the_numpy_values(monkeypatch) -> None:
    """``NearbyLookup``'s query on its kept samples by the compiled loop: the value, gradient and
    every sample's value of the numpy code to rounding, with the minimum on either part, and
    one-sample and empty sample sets; and at an anchor the same samples kept."""
    from twinfit_core.freeflying.geometry.nearby import NearbyLookup

    a = builtin_assembly()
    engine = TightFitEngine(a.static, a.moving, resolution=2e-4)
    lookup = NearbyLookup(engine, margin=1e-3, reach=5e-3)
    rng = np.random.default_rng(4)
    moving_all = engine.tree_moving.leaves[engine.tree_moving.real]
    static_all = engine.tree_static.leaves[engine.tree_static.real]
    cases = []
    for n in range(300):
        q = a.q_start.copy()
        q[:3, 3] += rng.normal(size=3) * 1e-3
        m = [1, 0, 40, 200][n % 4]
        s = [40, 200, 1, 0][(n // 4) % 4]
        cases.append((q, moving_all[rng.choice(len(moving_all), m)], static_all[rng.choice(len(static_all), s)]))

    def run() -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
        return [lookup._query(q, mv, st) for q, mv, st in cases]

    compiled, reference = _compiled_and_numpy(run, monkeypatch)
    tol = REL * engine.scale
    sides = set()
    for (v, g, vm, vs), (rv, rg, rvm, rvs) in zip(compiled, reference, strict=True):
        assert v == pytest.approx(rv, abs=tol)
        _close(g, rg, UNIT)
        _close(vm, rvm, tol)
        _close(vs, rvs, tol)
        if len(rvm) and len(rvs):
            sides.add(bool(np.min(rvm) <= np.min(rvs)))
    assert sides == {True, False}  # the minimum was on each part in some case

    # an anchor: the samples kept, the value and gradient
    anchors = [c[0] for c in cases[:60]]

    def anchor_run() -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
        out = []
        for q in anchors:
            v, g = lookup._set_anchor(q)
            out.append((v, g, lookup._moving.copy(), lookup._static.copy()))
        return out

    compiled_anchors, reference_anchors = _compiled_and_numpy(anchor_run, monkeypatch)
    for (v, g, km, ks), (rv, rg, rkm, rks) in zip(compiled_anchors, reference_anchors, strict=True):
        assert v == pytest.approx(rv, abs=tol)
        _close(g, rg, UNIT)
        np.testing.assert_array_equal(km, rkm)  # the same samples kept (a selection, not arithmetic)
        np.testing.assert_array_equal(ks, rks)
    assert sum(len(km) + len(ks) for _, _, km, ks in reference_anchors) > 60  # samples were kept


def test_a_search_starts_the_same_with_and_without_the_compiled_loops() -> None:
    """The sliding search on the built-in assembly (contacts from the start, so the gradient
    contact model, the nearby lookup and the projections all run) in two processes, one with
    ``TWINFIT_KERNELS=numpy``: both grow a real tree, and its first nodes are the same poses to
    rounding. Further on, a last-bit difference may tip one of the search's comparisons the other
    way and the trees part, so only a prefix is compared; a search is the same bit for bit only
    with the same code on the same machine (``test_planner_search``)."""
    code = ("import json; from twinfit_core.freeflying import builtin_assembly, TightFitEngine;"
            "from twinfit_core.freeflying.geometry import kernels;"
            "from twinfit_core.freeflying import auto as P; from twinfit_core.freeflying.search import rrt;"
            "trees = [];"
            "T = rrt.PoseTree\n"
            "class Rec(T):\n"
            "    def __init__(self, *a, **k):\n"
            "        super().__init__(*a, **k); trees.append(self)\n"
            "rrt.PoseTree = Rec\n"
            "a = builtin_assembly(); e = TightFitEngine(a.static, a.moving, resolution=2e-4)\n"
            "r = P.plan_free_flying(e, a.q_start, a.q_goal, P.PlannerConfig(seed=3, algorithm='sliding', "
            "max_iterations=40, postprocess=False))\n"
            "t = trees[-1]\n"
            "print(json.dumps({'compiled': kernels.available(), 'size': t.size, 'scale': e.scale, "
            "'poses': t.poses[:PREFIX].tolist()}))").replace("PREFIX", str(_PREFIX))
    out = {}
    for mode in ("numpy", "numba"):
        env = dict(os.environ, TWINFIT_KERNELS=mode)
        run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr
        out[mode] = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["numpy"]["compiled"] is False and out["numba"]["compiled"] is True
    assert min(out["numba"]["size"], out["numpy"]["size"]) > 100  # real trees
    _close(np.array(out["numba"]["poses"]), np.array(out["numpy"]["poses"]), UNIT * out["numba"]["scale"])


_PREFIX = 30  # tree nodes compared


def test_full_lookup_compiled_gives_the_numpy_values(monkeypatch) -> None:
    """``TightFitEngine.signed_distance`` (the three culling levels) by the compiled loop: numpy's
    values to rounding on poses from grazing to deep and far, in batches and one at a time, on
    the search's coarser samples and the dense ones."""
    from twinfit_core import se3
    from twinfit_core.freeflying.geometry.engine import search_engine

    a = builtin_assembly()
    engine = TightFitEngine(a.static, a.moving, resolution=2e-4)
    coarse = search_engine(engine, 512)
    rng = np.random.default_rng(8)
    poses = []
    for scale in (0.001, 0.01, 0.1, 1.0):
        xi = rng.normal(size=(60, 6)) * np.r_[[scale * engine.scale] * 3, [3 * scale] * 3]
        poses.append(np.asarray(a.q_start) @ se3.make(se3.exp_so3(xi[:, 3:]), xi[:, :3]))
    Q = np.concatenate(poses)

    def run() -> list[np.ndarray]:
        return [engine.signed_distance(Q), coarse.signed_distance(Q), engine.signed_distance_dense(Q),
                np.array([float(engine.signed_distance(q[None])[0]) for q in Q[:40]])]

    compiled, reference = _compiled_and_numpy(run, monkeypatch)
    for c, r in zip(compiled, reference, strict=True):
        _close(c, r, REL * engine.scale)
    assert np.any(reference[0] < 0) and np.any(reference[0] > 0)  # touching, deep and free poses
