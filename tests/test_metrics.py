"""Metrics on synthetic trajectories with hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from crar_common.metrics import aggregate, episode_metrics, format_row, mean_curvature, path_length


def test_straight_line_has_zero_curvature_and_known_length():
    path = np.column_stack([np.linspace(0, 10, 51), np.linspace(0, 0, 51)])
    assert mean_curvature(path) == pytest.approx(0.0, abs=1e-12)
    assert path_length(path) == pytest.approx(10.0)


@pytest.mark.parametrize("r", [0.5, 2.5, 10.0])
def test_circle_has_curvature_one_over_r(r):
    # any three points on a circle of radius r have Menger curvature exactly 1/r
    th = np.linspace(0, 1.5 * math.pi, 100)
    path = np.column_stack([r * np.cos(th), r * np.sin(th)])
    assert mean_curvature(path) == pytest.approx(1.0 / r, rel=1e-9)


def test_standing_still_points_are_skipped():
    # repeated points (the robot stopped) leave curvature undefined, not infinite
    path = np.array([[0, 0], [1, 0], [1, 0], [2, 0], [3, 0]], dtype=float)
    assert mean_curvature(path) == pytest.approx(0.0)


def test_aggregate_by_hand():
    dt = 0.1
    ok1 = episode_metrics(0, "success", np.column_stack([np.arange(101) * 0.2, np.zeros(101)]), np.array([1.0, 0.5]), dt)
    crash = episode_metrics(1, "collision", np.array([[0, 0], [1, 0]]), np.array([0.0]), dt)
    ok2 = episode_metrics(2, "success", np.column_stack([np.arange(201) * 0.15, np.zeros(201)]), np.array([2.0, 1.5]), dt)
    tout = episode_metrics(3, "timeout", np.zeros((11, 2)), np.array([3.0]), dt)
    # ok1: 100 steps = 10 s, 20 m, min clearance 0.5; ok2: 200 steps = 20 s, 30 m, min 1.5
    agg = aggregate([ok1, crash, ok2, tout])
    assert agg["SR"] == 0.5 and agg["CR"] == 0.25 and agg["TR"] == 0.25
    assert agg["rho_T"] == pytest.approx(15.0)
    assert agg["rho_L"] == pytest.approx(25.0)
    assert agg["rho_D"] == pytest.approx(1.0)
    assert agg["rho_C"] == pytest.approx(0.0)
    row = format_row("orca", "test1", agg)
    assert "0.50" in row.splitlines()[1] and "15.00" in row


def test_bad_outcome_rejected():
    with pytest.raises(ValueError):
        episode_metrics(0, "crashed", np.zeros((2, 2)), np.zeros(1), 0.1)
    with pytest.raises(ValueError):
        aggregate([])
