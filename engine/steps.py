"""The step orders, as data: what happens in a tick after every robot has moved (MODEL.md §4, §5).

``v2`` is the authors' corrected order (the default); ``v1`` is the paper's original one, with
every other correction kept. The coordinator runs a step order's stages one after the other;
agents read its pickup rules; the metrics read where a task's time starts.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Literal, get_args

StepOrderName = Literal["v2", "v1"]


class Stage(Enum):
    """One part of a tick after the states are in."""

    CLOSE = "close"  # book the deliveries and release their robots
    TOP_UP = "top up"  # spawn tasks until the pool rule is met
    ASSIGN = "assign"  # the Hungarian assignment; waits for every AssignAck
    PLAN = "plan"  # planning turns one at a time; waits for every PlanDone


@dataclass(frozen=True, slots=True)
class StepOrder:
    """One step order."""

    name: str
    stages: tuple[Stage, ...]
    spare_pool: bool  # keep ceil(n/2) unassigned tasks (True) or n tasks in all (False)
    pickup_in_passing: bool  # a pickup counts when a route crosses the pickup cell, not only at its end
    pickup_on_assign: bool  # a robot assigned where it stands picks up at once (else at its next step)
    task_time_from_spawn: bool  # task time counts from the spawn (else from the assignment)
    summary: str = ""

    def pool_short(self, open_tasks: int, all_tasks: int, n_agents: int) -> bool:
        """Whether the task pool wants another task."""
        if self.spare_pool:
            return open_tasks < (n_agents + 1) // 2
        return all_tasks < n_agents


STEP_ORDERS: dict[str, StepOrder] = {o.name: o for o in (
    StepOrder("v2", (Stage.CLOSE, Stage.TOP_UP, Stage.ASSIGN, Stage.PLAN), spare_pool=True,
              pickup_in_passing=True, pickup_on_assign=True, task_time_from_spawn=False,
              summary="close, top up to ceil(n/2) spare tasks, assign, plan"),
    StepOrder("v1", (Stage.PLAN, Stage.TOP_UP, Stage.ASSIGN, Stage.CLOSE), spare_pool=False,
              pickup_in_passing=False, pickup_on_assign=False, task_time_from_spawn=True,
              summary="the paper's plan, top up to n tasks, assign, close; pickup only where a route ends; "
                      "task time from spawn"),
)}

if tuple(STEP_ORDERS) != get_args(StepOrderName):
    raise RuntimeError("StepOrderName and STEP_ORDERS must name the same orders in the same order")
