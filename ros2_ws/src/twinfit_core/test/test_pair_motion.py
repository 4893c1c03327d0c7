"""Pair motion: the batched minimax against a linear program, exact relative poses, the start's own
twists reproduce the start path, and a real improvement over GPW-IK on the built-in assembly."""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy.optimize import linprog
from twinfit_core import se3
from twinfit_core.pathwise import PathwiseConfig, solve
from twinfit_core.pathwise.metrics import makespan_rad
from twinfit_core.pathwise.pair_motion import (
    improve_pair_motion,
    minimax_twists,
    path_of_twists,
    path_twists,
)
from twinfit_core.pathwise.region import default_region, sample_placement
from twinfit_core.pathwise.samplers import part_poses


def _linf_optimum(A: np.ndarray, b: np.ndarray) -> float:
    """min_x max_i |A x + b|_i by a linear program (x, t)."""
    R, n = A.shape
    ones = np.ones((R, 1))
    res = linprog(np.r_[np.zeros(n), 1.0], A_ub=np.block([[A, -ones], [-A, -ones]]), b_ub=np.r_[-b, b],
                  bounds=[(None, None)] * n + [(0, None)], method="highs")
    assert res.success
    return float(res.x[-1])


@pytest.mark.parametrize("seed", range(3))
def test_minimax_twists_is_within_the_p_norm_bound_of_the_linear_program(seed: int) -> None:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(20, 12, 6)) * rng.uniform(0.1, 10.0, size=(20, 12, 1))
    b = rng.normal(size=(20, 12))
    xi = minimax_twists(A, b)
    got = np.abs(np.einsum("lri,li->lr", A, xi) + b).max(axis=1)
    best = np.array([_linf_optimum(A[k], b[k]) for k in range(20)])
    # a p-norm minimizer's max is within R^(1/p) of the L-inf optimum (R = 12 rows, p = 64)
    assert np.all(got >= best - 1e-9)
    assert np.all(got <= best * 12.0 ** (1.0 / 64.0) + 1e-9)


@pytest.fixture(scope="module")
def builtin(builtin_problem: tuple) -> tuple:
    problem, world = builtin_problem
    config = PathwiseConfig(objective="makespan")
    region = default_region(problem)
    for i in range(12):
        placement = sample_placement(problem, "gpw", region, 0, i)
        gpw = solve("gpw", problem, placement, config, world)
        if gpw.success:
            return problem, world, gpw
    pytest.skip("no GPW-IK placement among the first trials")


def test_the_start_paths_own_twists_give_the_start_path(builtin: tuple) -> None:
    problem, _, gpw = builtin
    grasps = (problem.left_grasp, problem.right_grasp)
    xi = path_twists(problem.cell, gpw.joint_path, problem.left_grasp)
    again = path_of_twists(problem.cell, problem.relative_path, grasps, gpw.joint_path[0], xi)
    assert again is not None
    assert np.abs(again - np.unwrap(gpw.joint_path, axis=0) + (np.unwrap(gpw.joint_path, axis=0)[0] - again[0])).max() < 1e-6


def test_improved_pair_motion_keeps_the_relative_path_and_beats_gpw(builtin: tuple) -> None:
    problem, world, gpw = builtin
    grasps = (problem.left_grasp, problem.right_grasp)
    seen: list[np.ndarray] = []

    def acceptable(path: np.ndarray) -> bool:
        seen.append(path)
        return True

    path, rounds = improve_pair_motion(problem.cell, problem.relative_path, grasps, gpw.joint_path, acceptable,
                                       rounds=4, deadline=time.perf_counter() + 600.0)
    assert path is not None and rounds >= 1 and len(seen) == 1
    assert makespan_rad(path) < makespan_rad(gpw.joint_path)
    rel = se3.inverse(part_poses(problem.cell, "left", path[:, :6], problem.left_grasp)) @ part_poses(
        problem.cell, "right", path[:, 6:], problem.right_grasp)
    assert np.abs(rel - problem.relative_path).max() < 1e-9
    assert np.abs(path[0] - gpw.joint_path[0]).max() < 1e-12  # the placement's own start


def test_nothing_acceptable_gives_nothing(builtin: tuple) -> None:
    problem, _, gpw = builtin
    grasps = (problem.left_grasp, problem.right_grasp)
    path, _ = improve_pair_motion(problem.cell, problem.relative_path, grasps, gpw.joint_path, lambda p: False,
                                  rounds=2, deadline=time.perf_counter() + 600.0)
    assert path is None
    expired, rounds = improve_pair_motion(problem.cell, problem.relative_path, grasps, gpw.joint_path,
                                          lambda p: True, rounds=2, deadline=time.perf_counter() - 1.0)
    assert expired is None and rounds == 0
