"""The traffic rules of one run, as one object built from its config."""

from __future__ import annotations

from dataclasses import dataclass

from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.maps import Map
from karma_dmapf.engine.traffic import right_of_way, shelf_cap
from karma_dmapf.engine.traffic.lanes import LaneRule


@dataclass(frozen=True, slots=True)
class Traffic:
    """The rules beside the paper's that a run drives by (each off by default: the paper's world).
    The planner reads make way's behaviours and the swap rule, the coordinator the right of way
    and the shelf cap; the lanes are built into the grid (:func:`engine.grid.grid_of`)."""

    lanes: LaneRule = "two-way"
    make_way: bool = False
    strict_swaps: bool = False
    right_of_way: int = 0
    shelf_cap: int = 0

    @classmethod
    def of(cls, config) -> Traffic:
        """The traffic rules of a :class:`engine.config.SimConfig`."""
        return cls(config.lanes, config.make_way, config.strict_swaps, config.right_of_way, config.shelf_cap)

    # ------------------------------------------------ make way: four behaviours, one setting
    @property
    def parking_reaches(self) -> tuple[int, ...]:
        """The parking ranges an idle robot tries in turn: the paper's ±2, with make way wider rings after it."""
        return (2, 4, 8) if self.make_way else (2,)

    @property
    def tries_partway(self) -> bool:
        """Whether a robot that finds no route to a far goal tries a cell part-way along before it steps aside."""
        return self.make_way

    @property
    def waits_in_lane(self) -> bool:
        """Whether a robot without a route on a one-way lane waits where it is while nobody needs its cell."""
        return self.make_way and self.lanes == "one-way"

    @property
    def idle_yields(self) -> bool:
        """Whether an idle robot with somewhere to park always makes way (token passing asks too):
        :attr:`engine.turn.Rules.rule`."""
        return self.make_way

    # ------------------------------------------------ the coordinator's rules
    def claims(self, grid: Grid, poses: dict[int, tuple[int, int]], goals: dict[int, int], since: dict[int, int],
               moving: set[int], tick: int) -> dict[int, tuple[int, ...]]:
        """The right of way of a tick (none without one): :func:`.right_of_way.claims`."""
        return right_of_way.claims(grid, poses, goals, since, moving, tick, self.right_of_way)

    def shelf_area(self, floor: Map) -> frozenset[int]:
        """The shelf area the cap meters (empty without a cap)."""
        return shelf_cap.shelf_area(floor) if self.shelf_cap else frozenset()

    def may_work(self, floor: Map, idle: list[tuple[int, int]], busy: list[tuple[int, int]]) -> set[int]:
        """The idle robots that may get work under the shelf cap: :func:`.shelf_cap.may_work`."""
        return shelf_cap.may_work(floor, self.shelf_cap, idle, busy)
