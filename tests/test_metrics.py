"""Metrics on hand-built task records (MODEL.md §14)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from karma_dmapf.engine.metrics import gini, run_metrics, summarize
from karma_dmapf.engine.tasks import TaskRecord


def task(assigned, picked, completed, min_pickup, min_task, spawned=0):
    t = TaskRecord(0, 0, 1, spawned, agent=1, assigned=assigned, picked=picked, completed=completed)
    t.min_pickup, t.min_task = min_pickup, min_task
    return t


def test_metrics_of_two_agents():
    # agent 2 delivered first, so it comes first in every per-agent list
    completed = {
        2: [task(0, 3, 8, 3, 5)],                      # unobstructed: delay 0
        1: [task(1, 5, 12, 2, 4), task(12, 14, 20, 2, 3)],  # delays 11-6=5, 8-5=3
    }
    out = run_metrics(completed, 42)
    assert out["A* Calls"] == 42.0 and out["Completed Tasks"] == 3.0
    assert out["Total Task Time (incl. Reallocation) (all agents)"] == 8 + 11 + 8
    assert out["Avg Task Delay (all agents)"] == pytest.approx((0 + 5 + 3) / 3)
    assert out["Total Service Time (all agents)"] == 5 + 7 + 6
    assert out["Avg Service Time Increase (%) (all agents)"] == pytest.approx(
        np.mean([0.0, 75.0, 100.0]))
    assert out["Avg Service Time (per agent mean)"] == pytest.approx(np.mean([5.0, 6.5]))
    assert out["Avg Cumulative Delay (per agent)"] == 4.0
    assert out["Std Cumulative Delay (per agent)"] == 4.0
    assert out["Gini Cumulative Delay (per agent)"] == pytest.approx(0.5)


def test_no_completed_task_gives_nan_averages_not_an_error():
    out = run_metrics({}, 0)
    assert out["Completed Tasks"] == 0.0
    assert math.isnan(out["Avg Task Delay (all agents)"])
    assert out["Gini Cumulative Delay (per agent)"] == 0.0


def test_gini_and_summary():
    assert gini([1, 1, 1]) == 0.0
    assert gini([0, 0, 4]) == pytest.approx(2 / 3)
    assert math.isnan(gini([0, 0]))
    s = summarize([1, 2, 3, 4])
    assert s["mean"] == 2.5 and s["median"] == 2.5 and s["iqr"] == pytest.approx(1.5)
    assert s["std"] == pytest.approx(np.std([1, 2, 3, 4]))
