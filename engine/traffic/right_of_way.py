"""The right of way: who may claim the next cells of its way, and which (DESIGN.md "Scale").

Negotiation settles conflicts between two robots' routes; it cannot make a stream of robots
leave a gap. A robot waiting to merge into a corridor whose every cell is held by a committed
route finds no route, and none of the stream can give way either: each one's follower holds a
route into its cell. On the crowded MovingAI warehouse such robots waited, stepped aside, looped
round a block of shelves and missed the gap again (docs/warehouse.md, "A right of way").

With ``right_of_way`` R, a robot with a goal that stands still (its committed route holds no
move) and has come no closer to its goal for R ticks claims the first free cells of its
unobstructed way, up to :data:`REACH` of them, up to the first cell a robot stands still on (a
cell a robot drives out of is claimed with the rest: claims stopped short of a crossing that the
cross traffic drove through, so that they came and went from tick to tick and the claimant,
after its wait, stepped aside past its turn again).
The coordinator names the claims in each Tick; in every robot's view a claimed cell is then an
obstacle to every route but the claimant's wherever no committed route holds it already
(:meth:`engine.reservations.TrajectoryView.set_claims`). Routes committed before the claim run
out within a horizon, those planned after stop short of the claim, and the claimant drives into
the gap it leaves. The longest stalled robot claims first (ties: the lower id); a cell is
claimed once.
"""

from __future__ import annotations

from karma_dmapf.engine.grid import STRIDE, Grid
from karma_dmapf.engine.search import distances_to_goal

#: The most cells one robot claims: a corridor's mouth, the corridor cell and the one after it.
REACH = 3


def claims(grid: Grid, poses: dict[int, tuple[int, int]], goals: dict[int, int], since: dict[int, int],
           moving: set[int], tick: int, after: int) -> dict[int, tuple[int, ...]]:
    """The claims of a tick: claimant -> cells. ``poses``: every robot's (cell, heading);
    ``goals``: the cell each busy robot drives to; ``since``: the last tick each came closer;
    ``moving``: the robots whose committed route still holds a move (every other one stands still).

    A claim may end on a crossing (where nobody may stop): it then holds the cross traffic back
    until the cell beyond frees. A claim passes the cells of robots that drive on: claims that
    stopped at every occupied cell lost the crossing of a turn whenever the cross traffic drove
    over it, and the claimant stepped aside past its turn. Under the shelf cap this rule leaves
    fewer robots stuck; without the cap it does harm (docs/warehouse.md, "A right of way", has
    the runs)."""
    if after <= 0:
        return {}
    occupied = {cell for a, (cell, _) in poses.items() if a not in moving}
    taken: set[int] = set()
    out: dict[int, tuple[int, ...]] = {}
    stalled = sorted((since[a], a) for a in goals if a not in moving and a in since and tick - since[a] >= after)
    for _, a in stalled:
        cells = _way(grid, *poses[a], goals[a], occupied | taken)
        if cells:
            out[a] = cells
            taken.update(cells)
    return out


def _way(grid: Grid, cell: int, heading: int, goal: int, blocked: set[int]) -> tuple[int, ...]:
    """The first cells the unobstructed route (first optimal in action order) drives into, up to
    :data:`REACH` of them and up to the first blocked one."""
    dist, succ = distances_to_goal(grid, goal), grid.succ
    s = cell * 4 + heading
    out: list[int] = []
    for _ in range(4 * REACH):  # every cell is at most three turns and a move from the last
        d = dist[s]
        if d <= 0 or len(out) == REACH:
            break
        s = next((n for n in (succ[s * STRIDE + a] for a in grid.actions) if dist[n] == d - 1), -1)
        if s < 0:
            break
        c = s >> 2
        if c != cell and (not out or c != out[-1]):
            if c in blocked:
                break
            out.append(c)
    return tuple(out)
