"""Run metrics and their summary over seeds (MODEL.md §14), digit for digit.

Order matters for the last digits: task lists are the completed-task map in the order agents
first delivered, each agent's tasks in delivery order; numpy's pairwise sums do the rest.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable

import numpy as np

from karma_dmapf.engine.tasks import TaskRecord

METRIC_KEYS = (
    "A* Calls",
    "Completed Tasks",
    "Total Task Time (incl. Reallocation) (all agents)",
    "Avg Task Time (incl. Reallocation) (all agents)",
    "Std Task Time (incl. Reallocation) (all agents)",
    "Avg Task Delay (all agents)",
    "Std Task Delay (all agents)",
    "Total Service Time (all agents)",
    "Avg Service Time (all agents)",
    "Std Service Time (all agents)",
    "Avg Service Time Increase (%) (all agents)",
    "Avg Service Time (per agent mean)",
    "Avg Service Increase (%) (per agent mean)",
    "Avg Cumulative Delay (per agent)",
    "Std Cumulative Delay (per agent)",
    "Gini Cumulative Delay (per agent)",
)


def gini(values: Iterable[float]) -> float:
    """Mean absolute difference over all ordered pairs, over twice the mean (NaN at mean 0)."""
    arr = np.array(list(values), dtype=float)
    if len(arr) == 0:
        return 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        mad = np.abs(np.subtract.outer(arr, arr)).mean()
        return float(0.5 * mad / np.mean(arr))


def _increase(service: int, task: TaskRecord) -> float:
    return (service - task.min_task) / task.min_task * 100


def _mean(x) -> float:
    if len(x) == 0:
        return float("nan")
    return float(np.mean(x))


def _std(x) -> float:
    if len(x) == 0:
        return float("nan")
    return float(np.std(x))


def run_metrics(completed: dict[int, list[TaskRecord]], astar_calls: int,
                v1_task_time: bool = False) -> dict[str, float]:
    """The reference's metric dictionary for one run."""
    tasks = [t for lst in completed.values() for t in lst]
    task_times = [t.task_time(v1_task_time) for t in tasks]
    service = [t.service_time() for t in tasks]
    delays = [t.delay() for t in tasks]
    # a lifelong goal has no carry leg (min_task 0): it has no service-time increase
    increases = [_increase(s, t) for s, t in zip(service, tasks) if t.min_task]
    agent_service, agent_incr, agent_delay = [], [], []
    for lst in completed.values():
        s = [t.service_time() for t in lst]
        agent_service.append(float(np.mean(s)))
        agent_incr.append(_mean([_increase(st, t) for st, t in zip(s, lst) if t.min_task]))
        agent_delay.append(float(sum(t.delay() for t in lst)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {
            "A* Calls": float(astar_calls),
            "Completed Tasks": float(len(tasks)),
            "Total Task Time (incl. Reallocation) (all agents)": float(np.sum(task_times)),
            "Avg Task Time (incl. Reallocation) (all agents)": _mean(task_times),
            "Std Task Time (incl. Reallocation) (all agents)": _std(task_times),
            "Avg Task Delay (all agents)": _mean(delays),
            "Std Task Delay (all agents)": _std(delays),
            "Total Service Time (all agents)": float(np.sum(service)),
            "Avg Service Time (all agents)": _mean(service),
            "Std Service Time (all agents)": _std(service),
            "Avg Service Time Increase (%) (all agents)": _mean(increases),
            "Avg Service Time (per agent mean)": float(np.mean(agent_service)) if agent_service else 0.0,
            "Avg Service Increase (%) (per agent mean)": float(np.mean(agent_incr)) if agent_incr else 0.0,
            "Avg Cumulative Delay (per agent)": _mean(agent_delay),
            "Std Cumulative Delay (per agent)": _std(agent_delay),
            "Gini Cumulative Delay (per agent)": gini(agent_delay),
        }


def summarize(values: Iterable[float]) -> dict[str, float]:
    """Mean, population std, median, Gini and IQR (numpy's linear percentiles) over runs."""
    arr = np.array(list(values), dtype=float)
    if len(arr) == 0:
        return {"mean": 0.0, "std": 0.0, "median": 0.0, "gini": 0.0, "iqr": 0.0, "n": 0}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {
            "mean": float(arr.mean()),
            "std": float(arr.std(ddof=0)),
            "median": float(np.median(arr)),
            "gini": gini(arr),
            "iqr": float(np.percentile(arr, 75) - np.percentile(arr, 25)),
            "n": int(len(arr)),
        }
