"""Committed trajectories, reservation tables and conflict detection (MODEL.md §8).

A :class:`TrajectoryView` is one agent's picture of the world: the latest committed
trajectory of every agent, and an incrementally maintained occupancy table over the planning
depth. Tables handed to A* are flat lists (see :mod:`engine.search`); they reproduce the
reference semantics exactly, including the rule that where two listed agents share a
(t, cell) the later one in the list (the higher id, in the world's list) is the one seen.
"""

from __future__ import annotations

from array import array
from contextlib import contextmanager
from functools import lru_cache

from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.traffic.claims import ClaimOverlay


def filled(value: int, k: int) -> array:
    """``k`` copies of ``value`` in the tables' storage: C ints, which the compiled search
    kernels (:mod:`engine.search.kernels`) read in place, and which Python indexes like a list."""
    return array("i", (value,)) * k


@lru_cache(maxsize=64)
def _free_run(k: int) -> array:
    """``filled(-1, k)``, made once: the source of a slice assignment, never written to."""
    return filled(-1, k)


class Trajectory:
    """A committed route: the pose at tick ``t0`` and the actions that follow it, with the states
    they visit. Treated as immutable (a plain slotted class: these are made on hot paths)."""

    __slots__ = ("agent", "version", "t0", "cell", "heading", "actions", "cells", "heads", "n")

    def __init__(self, agent: int, version: int, t0: int, cell: int, heading: int,
                 actions: tuple[int, ...], cells: tuple[int, ...], heads: tuple[int, ...]) -> None:
        self.agent = agent
        self.version = version
        self.t0 = t0
        self.cell = cell
        self.heading = heading
        self.actions = actions
        self.cells = cells
        self.heads = heads
        self.n = len(actions)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Trajectory) and (
            (self.agent, self.version, self.t0, self.cell, self.heading, self.actions)
            == (other.agent, other.version, other.t0, other.cell, other.heading, other.actions))

    def __repr__(self) -> str:
        return (f"Trajectory(agent={self.agent}, version={self.version}, t0={self.t0}, "
                f"cell={self.cell}, heading={self.heading}, actions={self.actions})")

    @staticmethod
    def build(grid: Grid, agent: int, version: int, t0: int, cell: int, heading: int,
              actions: tuple[int, ...] | list[int]) -> Trajectory:
        """Trajectory with its states replayed once (one state per action, plus the start)."""
        cells, heads = grid.replay(cell, heading, actions)
        return Trajectory(agent, version, t0, cell, heading, tuple(actions), cells, heads)

    def offset(self, tick: int) -> int:
        """Index of the state at ``tick``, held at the end."""
        k = tick - self.t0
        return 0 if k < 0 else (k if k < self.n else self.n)

    def remaining(self, tick: int) -> tuple[int, ...]:
        """Actions still to execute after ``tick``."""
        return self.actions[self.offset(tick):]

    def cells_from(self, tick: int) -> tuple[int, ...]:
        """Cells from ``tick`` on (relative time 0 .. remaining actions)."""
        return self.cells[self.offset(tick):]


class Table:
    """A reservation table: ``occ[t * G² + cell]`` = id or -1 (an ``array('i')``), and per layer
    a bitmask of the occupied cells (bit ``cell``), which lets A* prove a search hopeless in a
    few big-int ops."""

    __slots__ = ("occ", "masks", "n_cells", "depth", "log", "bans")

    def __init__(self, occ: array, masks: list[int], n_cells: int) -> None:
        self.occ = occ
        self.masks = masks
        self.n_cells = n_cells
        self.depth = len(masks) - 1
        #: the paths written into a borrowed table (see :meth:`TrajectoryView.excluding`), to undo
        self.log: list[tuple] | None = None
        #: forward moves forbidden beyond the swap rule (:meth:`forbid_swaps`), each coded
        #: ``(t * n_cells + cell) * 4 + direction``; None for none (every table but a few)
        self.bans: set[int] | None = None

    @staticmethod
    def empty(n_cells: int, depth: int) -> Table:
        """A table with nobody in it."""
        return Table(filled(-1, (depth + 1) * n_cells), [0] * (depth + 1), n_cells)

    def write_path(self, cells, aid: int, only_free: bool) -> None:
        """Write a path's cells (t = 0..) and hold its last cell through the depth."""
        if self.log is not None:
            self.log.append((cells, aid))
        occ, masks, n, depth = self.occ, self.masks, self.n_cells, self.depth
        last = len(cells) - 1
        if only_free:
            for t, c in enumerate(cells):
                if t > depth:
                    return
                i = t * n + c
                if occ[i] == -1:
                    occ[i] = aid
                    masks[t] |= 1 << c
            if last < depth:
                c = cells[-1]
                bit = 1 << c
                start = (last + 1) * n + c
                seg = occ[start::n]
                if -1 in seg:
                    occ[start::n] = array("i", [aid if v == -1 else v for v in seg])
                    for k, v in enumerate(seg):
                        if v == -1:
                            masks[last + 1 + k] |= bit
        else:
            for t in range(min(last, depth + 1)):
                c = cells[t]
                occ[t * n + c] = aid
                masks[t] |= 1 << c
            if last <= depth:
                c = cells[-1]
                occ[last * n + c::n] = filled(aid, depth + 1 - last)
                bit = 1 << c
                for t in range(last, depth + 1):
                    masks[t] |= bit


    def forbid_swaps(self, grid: Grid, cells) -> None:
        """Forbid every swap with a path written into free cells only (call it after writing).

        The swap rule (MODEL.md §7) sees a swap with a path only where both of its states hold
        the same id; where the path shares a (t, cell) with a third robot, that state shows the
        third robot's id and the swap slips through. A robot bidding an alternative that avoids
        the planner's path could then bid one that swaps with it, which conflict detection (exact
        about overlaps) rejects, round after round, until the negotiation's cap (the reference
        code's behaviour; on large crowded maps most negotiation rounds). Those moves are banned
        here explicitly."""
        occ, n, fwd = self.occ, self.n_cells, grid.fwd
        for t in range(1, min(len(cells) - 1, self.depth) + 1):
            p0, p1 = cells[t - 1], cells[t]
            if p0 == p1 or occ[(t - 1) * n + p0] == occ[t * n + p1]:
                continue  # no move, or one the swap rule already sees
            d = next((d for d in range(4) if fwd[p1 * 4 + d] == p0), -1)
            if d < 0:
                continue  # the move back runs against a one-way lane: no search takes it
            if self.bans is None:
                self.bans = set()
            self.bans.add(((t - 1) * n + p1) * 4 + d)


def _clear_path(occ: array, masks: list[int], n: int, depth: int, cells, aid: int) -> None:
    """Take a path that shares no (t, cell) with anyone out of a table (the fast common case)."""
    last = len(cells) - 1
    for t in range(last):
        c = cells[t]
        i = t * n + c
        if occ[i] == aid:
            occ[i] = -1
            masks[t] &= ~(1 << c)
    c = cells[-1]
    occ[last * n + c::n] = _free_run(depth + 1 - last)
    keep = ~(1 << c)
    for t in range(last, depth + 1):
        masks[t] &= keep


def _put_back(occ: array, n: int, depth: int, cells, aid: int) -> None:
    """Write back into the occupancy a path :func:`_clear_path` took out. Its caller restores
    the masks whole: redoing them (a ten-thousand-bit int per layer on the MovingAI warehouse)
    cost more than the copy (docs/benchmarks.md, "Where the time goes"), and the restore threw
    them away."""
    last = len(cells) - 1
    for t in range(last):
        occ[t * n + cells[t]] = aid
    occ[last * n + cells[-1]::n] = filled(aid, depth + 1 - last)


def _unwrite(occ: array, n: int, depth: int, cells, aid: int) -> None:
    """Undo :meth:`Table.write_path` of an agent that was not in the table before: wherever the
    path (and its held last cell) shows ``aid``, the cell is free again."""
    last = len(cells) - 1
    for t in range(min(last, depth + 1)):
        i = t * n + cells[t]
        if occ[i] == aid:
            occ[i] = -1
    if last <= depth:
        start = last * n + cells[-1]
        seg = occ[start::n]
        if aid in seg:
            occ[start::n] = array("i", [-1 if v == aid else v for v in seg])


class TrajectoryView:
    """Latest committed trajectory of every agent, and the occupancy they imply from ``tick`` on."""

    def __init__(self, grid: Grid, depth: int) -> None:
        self.grid = grid
        self.depth = depth  # H: table layers t = 0..H
        self.tick = 0
        self.trajectories: dict[int, Trajectory] = {}
        self.ids: list[int] = []
        size = (depth + 1) * grid.cells
        self.occ = filled(-1, size)
        self.masks = [0] * (depth + 1)
        # (index) -> every id that stands there, only where two or more do.
        self.overlap: dict[int, list[int]] = {}
        self.stamp = 0  # changes whenever the table changes (a cache key)
        # versions(): the fleet vector handed out last and the ids whose entry changed since
        self._versions: list[int] = []
        self._versions_stale: set[int] = set()
        # Agents that stopped for good (a crash, a lost link): cells they block forever.
        self.ghosts: dict[int, tuple[int, ...]] = {}
        # The right of way of this tick (set_claims): every entry of a claimed cell that no
        # committed route holds shows the claim. The overlay is consulted where the table changes.
        self.overlay = ClaimOverlay(grid.cells, depth)
        self.claims_from: object = None  # what the claims were read from (the reader's to use)
        self._scratch: Table | None = None  # an empty table to lend (:meth:`of_agents`)

    # ----------------------------------------------------------------- maintenance
    def set_tick(self, tick: int) -> None:
        """Advance the time origin; every trajectory has executed the actions in between."""
        if tick == self.tick:
            return
        n = self.grid.cells
        if tick == self.tick + 1 and not self.overlap:
            # Layer H stays the held final cells (routes are shorter than H): drop layer 0.
            self.occ = self.occ[n:] + self.occ[-n:]
            self.masks = self.masks[1:] + self.masks[-1:]
            self.tick = tick
        else:
            self.tick = tick
            self._rebuild()
        self.stamp += 1

    def _rebuild(self) -> None:
        n, depth = self.grid.cells, self.depth
        self.occ = filled(-1, (depth + 1) * n)
        self.masks = [0] * (depth + 1)
        self.overlap = {}
        for aid in self.ids:
            self._add(aid, self.trajectories[aid].cells_from(self.tick))
        for aid, cells in self.ghosts.items():
            for c in cells:
                self._add(aid, (c,))
        self.overlay.fill(self.overlay.indices(), self.occ, self.masks)

    @property
    def claims(self) -> dict[int, tuple[int, ...]]:
        """This tick's right of way: claimant -> cells (read only)."""
        return self.overlay.claims

    def set_claims(self, claims: dict[int, tuple[int, ...]]) -> None:
        """This tick's right of way (:mod:`engine.traffic.right_of_way`): no route but the claimant's
        may enter a claimed cell where no committed route holds it already (:mod:`engine.traffic.claims`)."""
        if self.overlay.set(claims, self.occ, self.masks):
            self.stamp += 1

    def _yield_claims(self, cells) -> None:
        """Free the claimed entries a path is about to take (it writes them next)."""
        if self.overlay.at:
            self.overlay.give_way(self._indices(cells), self.occ)

    def make_ghost(self, aid: int, cells) -> None:
        """An agent that stopped: it leaves the list of agents and its cells stay blocked."""
        if aid in self.ghosts:
            return
        self.remove_agent(aid)
        self.ghosts[aid] = tuple(cells)
        for c in cells:
            self._yield_claims((c,))
            self._add(aid, (c,))
        self.stamp += 1

    def update(self, traj: Trajectory) -> None:
        """Adopt an agent's newer trajectory (older or equal versions are ignored)."""
        old = self.trajectories.get(traj.agent)
        if (old is not None and traj.version <= old.version) or traj.agent in self.ghosts:
            return
        if len(traj.actions) > self.depth:
            raise ValueError(f"trajectory of agent {traj.agent} is longer than the table depth {self.depth}")
        if traj.agent in self.overlay.claims and any(traj.actions):
            self.overlay.drop(traj.agent, self.occ, self.masks)  # the claimant is on its way
        if old is not None:
            self._remove(old.agent, old.cells_from(self.tick))
        else:
            self.ids.append(traj.agent)
            self.ids.sort()
        self._versions_stale.add(traj.agent)
        self.trajectories[traj.agent] = traj
        cells = traj.cells_from(self.tick)
        self._yield_claims(cells)
        self._add(traj.agent, cells)
        self.stamp += 1

    def remove_agent(self, aid: int) -> None:
        """Forget an agent entirely (it left the world)."""
        old = self.trajectories.pop(aid, None)
        if old is None:
            return
        self._remove(aid, old.cells_from(self.tick))
        self.ids.remove(aid)
        self._versions_stale.add(aid)
        self.stamp += 1

    def _indices(self, cells) -> list[int]:
        n, depth = self.grid.cells, self.depth
        last = len(cells) - 1
        idx = [t * n + cells[t] for t in range(min(last, depth + 1))]
        idx.extend(range(last * n + cells[-1], (depth + 1) * n, n))
        return idx

    def _add(self, aid: int, cells) -> None:
        occ, masks, n, depth = self.occ, self.masks, self.grid.cells, self.depth
        last = len(cells) - 1
        if last <= depth:
            # the common case, nobody else on these cells: a few list writes and one slice
            head = [t * n + cells[t] for t in range(last)]
            start = last * n + cells[-1]
            if all(occ[i] == -1 for i in head) and max(occ[start::n]) == -1:
                for t, i in enumerate(head):
                    occ[i] = aid
                    masks[t] |= 1 << cells[t]
                occ[start::n] = filled(aid, depth + 1 - last)
                bit = 1 << cells[-1]
                for t in range(last, depth + 1):
                    masks[t] |= bit
                return
        idx = self._indices(cells)
        for i in idx:
            masks[i // n] |= 1 << (i % n)
        for i in idx:
            cur = occ[i]
            if cur == -1:
                occ[i] = aid
            else:
                lst = self.overlap.setdefault(i, [cur])
                lst.append(aid)
                occ[i] = max(lst)

    def _remove(self, aid: int, cells) -> None:
        """Take a path out of the table; the claims take back the entries it gives up."""
        if not self.overlap and len(cells) - 1 <= self.depth:
            _clear_path(self.occ, self.masks, self.grid.cells, self.depth, cells, aid)
        else:
            self._erase(self.occ, self.masks, aid, cells, (aid,), keep_overlap=False)
        if self.overlay.at:
            self.overlay.fill(self._indices(cells), self.occ, self.masks)

    def _erase(self, occ: array, masks: list[int], aid: int, cells, excluded: tuple[int, ...],
               keep_overlap: bool) -> None:
        """Take ``aid`` out of a table; where others stand too, the last remaining one is seen."""
        n, overlap = self.grid.cells, self.overlap
        for i in self._indices(cells):
            lst = overlap.get(i)
            if lst is None:
                if occ[i] == aid:
                    occ[i] = -1
                    masks[i // n] &= ~(1 << (i % n))
                continue
            rest = [a for a in lst if a not in excluded]
            occ[i] = max(rest) if rest else -1
            if not rest:
                masks[i // n] &= ~(1 << (i % n))
            if not keep_overlap:
                if len(rest) <= 1:
                    del overlap[i]
                else:
                    overlap[i] = rest

    # ----------------------------------------------------------------- queries
    def versions(self, agents: int) -> list[int]:
        """The fleet vector of this view's trajectory versions for agents 1..``agents`` (0: no
        trajectory), built once per change of the view: every Turn and Offer carries one (read only)."""
        listed, stale, trajs = self._versions, self._versions_stale, self.trajectories
        if len(listed) != agents:
            listed = [0] * agents
            for a in self.ids:
                if a <= agents:
                    listed[a - 1] = trajs[a].version
        elif stale:
            listed = listed.copy()  # messages already sent hold the old list
            for a in stale:
                if a <= agents:
                    known = trajs.get(a)
                    listed[a - 1] = 0 if known is None else known.version
        else:
            return listed
        stale.clear()
        self._versions = listed
        return listed

    def pose(self, aid: int) -> tuple[int, int]:
        """Current (cell, heading) of an agent."""
        tr = self.trajectories[aid]
        k = tr.offset(self.tick)
        return tr.cells[k], tr.heads[k]

    def cell(self, aid: int) -> int:
        """Current cell of an agent."""
        tr = self.trajectories[aid]
        return tr.cells[tr.offset(self.tick)]

    def heading(self, aid: int) -> int:
        """Current heading of an agent."""
        tr = self.trajectories[aid]
        return tr.heads[tr.offset(self.tick)]

    def remaining(self, aid: int) -> tuple[int, ...]:
        """Actions an agent still has to execute."""
        return self.trajectories[aid].remaining(self.tick)

    def cells_now(self, aid: int) -> tuple[int, ...]:
        """An agent's cells from now on (relative time 0..)."""
        return self.trajectories[aid].cells_from(self.tick)

    def owns_all_cells(self, aid: int) -> bool:
        """Whether the table shows ``aid`` at every (t, cell) of its path (no one overlaps it)."""
        occ = self.occ
        return all(occ[i] == aid for i in self._indices(self.cells_now(aid)))

    def table_excluding(self, excluded: tuple[int, ...]) -> Table:
        """Reservation of every agent in the world except ``excluded`` (a fresh table)."""
        occ = self.occ[:]
        masks = self.masks.copy()
        overlap = self.overlap
        n, depth = self.grid.cells, self.depth
        for aid in excluded:
            if aid not in self.trajectories:
                continue
            cells = self.cells_now(aid)
            if not overlap and len(cells) - 1 <= depth:
                _clear_path(occ, masks, n, depth, cells, aid)
                continue
            self._erase(occ, masks, aid, cells, excluded, keep_overlap=True)
        overlay = self.overlay
        overlay.lift(occ, masks, excluded)
        if overlay.at:
            for aid in excluded:
                if aid in self.trajectories:
                    overlay.fill(self._indices(self.cells_now(aid)), occ, masks, excluded)
        return Table(occ, masks, n)

    @contextmanager
    def excluding(self, excluded: tuple[int, ...]):
        """:meth:`table_excluding`, lent rather than copied: the excluded agents are taken out
        of this view's own table for the duration of the block and put back after it, with
        whatever the block wrote into it (paths of excluded agents only) undone. Where agents
        overlap (never in an honest world) it hands out a copy instead."""
        n, depth = self.grid.cells, self.depth
        gone = [(aid, self.cells_now(aid)) for aid in excluded if aid in self.trajectories]
        if self.overlap or any(len(cells) - 1 > depth for _, cells in gone):
            yield self.table_excluding(excluded)
            return
        occ, masks = self.occ, self.masks
        saved = masks.copy()
        for aid, cells in gone:
            _clear_path(occ, masks, n, depth, cells, aid)
        overlay = self.overlay
        unclaimed = overlay.lift(occ, masks, excluded)
        if overlay.at:  # the entries the excluded held are free: claimed, where claimed
            for _, cells in gone:
                overlay.fill(self._indices(cells), occ, masks, skip=excluded)
        table = Table(occ, masks, n)
        table.log = []
        try:
            yield table
        finally:
            for cells, aid in reversed(table.log):
                if aid not in excluded:
                    raise RuntimeError(f"agent {aid} was written into a table lent without it")
                _unwrite(occ, n, depth, cells, aid)
            for aid, cells in gone:
                _put_back(occ, n, depth, cells, aid)
            overlay.restore(unclaimed, occ)
            masks[:] = saved

    @contextmanager
    def of_agents(self, agents: list[int], me: int | None = None):
        """:meth:`table_of`, in a scratch table this view keeps (cleared after the block)."""
        table = self._scratch or Table.empty(self.grid.cells, self.depth)  # in use already: a fresh one
        self._scratch = None
        table.log = []
        try:
            yield self._write_agents(table, agents, me)
        finally:
            # every (t, cell) written shows the last path that wrote it, which clears it
            n, depth, occ = self.grid.cells, self.depth, table.occ
            for cells, aid in table.log:
                _unwrite(occ, n, depth, cells, aid)
            self.overlay.erase_whole(occ, me, _free_run(depth + 1))
            table.masks[:] = [0] * len(table.masks)
            table.log = table.bans = None
            self._scratch = table

    def table_of(self, agents: list[int], me: int | None = None) -> Table:
        """Reservation of just the listed agents, written in list order (later ones win), over
        the stopped robots and the claims of the right of way (but ``me``'s own)."""
        return self._write_agents(Table.empty(self.grid.cells, self.depth), agents, me)

    def _write_agents(self, table: Table, agents: list[int], me: int | None) -> Table:
        for aid, cells in self.ghosts.items():  # a stopped robot is an obstacle for every plan
            for c in cells:
                table.write_path((c,), aid, only_free=False)
        self.overlay.write_whole(table.occ, table.masks, me)  # and so is a claim, but to its claimant
        for aid in agents:
            table.write_path(self.cells_now(aid), aid, only_free=False)
        return table

    def conflicting_agents(self, me: int, cells) -> list[int]:
        """Ids of the agents whose committed paths meet ``cells`` (vertex or swap), ascending."""
        n, depth = self.grid.cells, self.depth
        occ, overlap = self.occ, self.overlap
        found: set[int] = set()
        last = len(cells) - 1

        def ids_at(i: int) -> list[int]:
            lst = overlap.get(i)
            if lst is not None:
                return lst
            a = occ[i]
            return [a] if a != -1 else []

        for t in range(min(last, depth) + 1):
            i = t * n + cells[t]
            a = occ[i]
            if a != -1:
                if overlap and i in overlap:
                    found.update(overlap[i])
                else:
                    found.add(a)
        if last < depth:
            # the path rests on its last cell: everyone who is ever there from then on
            start = (last + 1) * n + cells[last]
            found.update(occ[start::n])
            found.discard(-1)
            if overlap:
                for i in range(start, (depth + 1) * n, n):
                    if i in overlap:
                        found.update(overlap[i])
        for t in range(1, min(last, depth) + 1):
            a_cell, b_cell = cells[t - 1], cells[t]
            if a_cell == b_cell:
                continue
            before = ids_at((t - 1) * n + b_cell)
            if before:
                after = ids_at(t * n + a_cell)
                for k in before:
                    if k in after:
                        found.add(k)
        found.discard(me)
        found.difference_update(self.ghosts)
        return self.overlay.agents_only(found)
