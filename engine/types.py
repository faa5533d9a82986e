"""The one vocabulary of the project: headings, actions, statuses, the infeasible cost.

Cells are integers ``x * G + y`` so that sorting by cell is sorting by x then y, the order
MODEL.md prescribes for every enumeration of candidate cells. How an action moves a robot is
:meth:`engine.grid.Grid.move` (it needs the floor).
"""

from __future__ import annotations

import sys
from enum import IntEnum

#: "Infeasible" cost to change. Only ever compared, never paid (MODEL.md §10.2).
INF = sys.maxsize

#: Direction vector (dx, dy) per heading index: N = 0 (+y), E = 1 (+x), S = 2 (-y), W = 3 (-x).
DIRS: tuple[tuple[int, int], ...] = ((0, 1), (1, 0), (0, -1), (-1, 0))


class Action(IntEnum):
    """One time step of a robot. Every action costs exactly one step."""

    WAIT = 0  # "T"
    LEFT = 1  # "A": anticlockwise, heading - 1
    RIGHT = 2  # "C": clockwise, heading + 1
    FORWARD = 3  # "N"/"E"/"S"/"W": one cell along the current heading
    # 4-connected robots (MovingAI, POGEMA): one cell in a direction, no turning, the heading
    # unchanged (such a robot has no orientation; its heading stays what it spawned with).
    MOVE_N = 4
    MOVE_E = 5
    MOVE_S = 6
    MOVE_W = 7


#: The action models: the paper's rotate/forward/wait robots, and 4-connected moves without
#: rotation. Each lists its actions in the order every enumeration uses (a wait first).
ACTION_MODELS: dict[str, tuple[Action, ...]] = {
    "rotate": (Action.WAIT, Action.LEFT, Action.RIGHT, Action.FORWARD),
    "4-connected": (Action.WAIT, Action.MOVE_N, Action.MOVE_E, Action.MOVE_S, Action.MOVE_W),
}
#: The action codes each model lets into a route (what the protocol and the grid accept).
ACTION_CODES: dict[str, frozenset[int]] = {m: frozenset(int(a) for a in acts) for m, acts in ACTION_MODELS.items()}


class Status(IntEnum):
    """Agent status of MODEL.md §2 (DROPOFF is never used and so does not exist here)."""

    IDLE = 0
    PICKUP = 1
    CARRY = 2


def turned(heading: int, action: int) -> int:
    """The heading after an action (only LEFT and RIGHT turn)."""
    if action == Action.LEFT:
        return (heading - 1) % 4
    if action == Action.RIGHT:
        return (heading + 1) % 4
    return heading
