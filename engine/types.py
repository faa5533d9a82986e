"""The one vocabulary of the project: cells, poses, headings, actions, statuses, ids.

Cells are integers ``x * G + y`` so that sorting by cell is sorting by x then y, the order
MODEL.md prescribes for every enumeration of candidate cells.
"""

from __future__ import annotations

import sys
from enum import IntEnum
from typing import NamedTuple, NewType

AgentId = NewType("AgentId", int)
TaskId = NewType("TaskId", int)

#: "Infeasible" cost to change. Only ever compared, never paid (MODEL.md §10.2).
INF = sys.maxsize


class Heading(IntEnum):
    """Compass headings in the index order of MODEL.md §1."""

    N = 0  # +y
    E = 1  # +x
    S = 2  # -y
    W = 3  # -x


#: Direction vector (dx, dy) per heading index.
DIRS: tuple[tuple[int, int], ...] = ((0, 1), (1, 0), (0, -1), (-1, 0))


class Action(IntEnum):
    """One time step of a robot. Every action costs exactly one step."""

    WAIT = 0  # "T"
    LEFT = 1  # "A": anticlockwise, heading - 1
    RIGHT = 2  # "C": clockwise, heading + 1
    FORWARD = 3  # "N"/"E"/"S"/"W": one cell along the current heading


class Status(IntEnum):
    """Agent status of MODEL.md §2 (DROPOFF is never used and so does not exist here)."""

    IDLE = 0
    PICKUP = 1
    CARRY = 2


class Pose(NamedTuple):
    """Where a robot stands and where it faces."""

    x: int
    y: int
    heading: int


def apply_action(pose: Pose, action: int, size: int) -> Pose:
    """Apply one action to a pose; a forward move off the grid leaves the pose unchanged."""
    x, y, h = pose
    if action == Action.FORWARD:
        dx, dy = DIRS[h]
        nx, ny = x + dx, y + dy
        if 0 <= nx < size and 0 <= ny < size:
            return Pose(nx, ny, h)
        return pose
    if action == Action.LEFT:
        return Pose(x, y, (h - 1) % 4)
    if action == Action.RIGHT:
        return Pose(x, y, (h + 1) % 4)
    return pose


def route_letters(start_heading: int, route: list[int]) -> str:
    """Render a route in the paper's letters (T, A, C, N/E/S/W) for logs and debugging."""
    out = []
    h = start_heading
    for a in route:
        if a == Action.WAIT:
            out.append("T")
        elif a == Action.LEFT:
            h = (h - 1) % 4
            out.append("A")
        elif a == Action.RIGHT:
            h = (h + 1) % 4
            out.append("C")
        else:
            out.append("NESW"[h])
    return "".join(out)
