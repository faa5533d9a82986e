"""The incrementally kept view against tables built from scratch; conflict detection."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.reservations import Table, Trajectory, TrajectoryView
from karma_dmapf.engine.traffic.claims import CLAIM
from karma_dmapf.engine.types import Action


def scratch(view: TrajectoryView, agents) -> Table:
    table = Table.empty(view.grid.cells, view.depth)
    for a in agents:
        table.write_path(view.cells_now(a), a, only_free=False)
    return table


def pairwise_conflicts(view: TrajectoryView, me: int, cells) -> list[int]:
    out = []
    for k in view.ids:
        if k == me:
            continue
        other = view.cells_now(k)
        top = min(view.depth, max(len(cells) - 1, len(other) - 1))

        def at(p, t):
            return p[t] if t < len(p) else p[-1]
        for t in range(top + 1):
            if at(cells, t) == at(other, t):
                out.append(k)
                break
            if t and at(cells, t - 1) == at(other, t) and at(other, t - 1) == at(cells, t):
                out.append(k)
                break
    return out


def random_world(seed: int):
    """A random small square with an empty view of depth 12: (rng, grid, view, versions)."""
    rng = random.Random(seed)
    grid = Grid(rng.choice([4, 5, 7]))
    return rng, grid, TrajectoryView(grid, 12), {}


def random_update(rng: random.Random, view: TrajectoryView, versions: dict, waits: bool = False):
    """A random agent's next route (from where its last one has it), adopted by the view."""
    grid = view.grid
    aid = rng.randint(1, 6)
    versions[aid] = versions.get(aid, 0) + 1
    if aid in view.trajectories:
        cell, head = view.cell(aid), view.heading(aid)
    else:
        cell, head = rng.randrange(grid.cells), rng.randrange(4)
    actions = [Action.WAIT if waits else rng.choice(list(Action)) for _ in range(rng.randint(0, 10))]
    view.update(Trajectory.build(grid, aid, versions[aid], view.tick, cell, head, actions))
    return aid, actions


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**9))
def test_view_matches_tables_built_from_scratch(seed):
    rng, grid, view, versions = random_world(seed)
    for _ in range(40):
        op = rng.random()
        if op < 0.15:
            view.set_tick(view.tick + 1)
            continue
        random_update(rng, view, versions)
        ex = tuple(rng.sample(view.ids, k=min(len(view.ids), rng.randint(0, 2))))
        got = view.table_excluding(ex)
        want = scratch(view, [a for a in view.ids if a not in ex])
        assert got.occ == want.occ and got.masks == want.masks
        sub = rng.sample(view.ids, k=min(len(view.ids), 3))
        assert view.table_of(sub).occ == scratch(view, sub).occ
        # the lent tables: the same as the copies, and the view exactly as before afterwards
        before = (view.occ[:], view.masks.copy())
        probe_cells = Trajectory.build(grid, 0, 0, view.tick, rng.randrange(grid.cells), 0,
                                       [rng.choice(list(Action)) for _ in range(rng.randint(0, 14))]).cells
        copy = view.table_excluding(ex)
        if ex:
            copy.write_path(probe_cells, ex[0], only_free=True)
        with view.excluding(ex) as lent:
            assert (lent.occ, lent.masks) == (want.occ, want.masks)
            if ex:
                lent.write_path(probe_cells, ex[0], only_free=True)
            assert (lent.occ, lent.masks) == (copy.occ, copy.masks)
        assert (view.occ, view.masks) == before
        with view.of_agents(sub) as lent:
            assert (lent.occ, lent.masks) == (view.table_of(sub).occ, view.table_of(sub).masks)
        with view.of_agents([]) as lent:  # the scratch table comes back empty
            assert set(lent.occ) <= {-1} or view.ghosts
        assert (view.occ, view.masks) == before
        me = rng.choice(view.ids)
        probe = Trajectory.build(grid, me, 0, view.tick, view.cell(me), view.heading(me),
                                 [rng.choice(list(Action)) for _ in range(rng.randint(1, 8))]).cells
        assert view.conflicting_agents(me, probe) == pairwise_conflicts(view, me, probe)


def test_older_versions_are_ignored():
    grid = Grid(5)
    view = TrajectoryView(grid, 10)
    view.update(Trajectory.build(grid, 1, 2, 0, 6, 1, [Action.FORWARD]))
    view.update(Trajectory.build(grid, 1, 1, 0, 12, 1, []))
    assert view.trajectories[1].version == 2 and view.cell(1) == 6


def test_write_only_into_free_cells_keeps_other_ids():
    grid = Grid(4)
    table = Table.empty(grid.cells, 5)
    table.write_path((0, 1, 2), 7, only_free=False)
    table.write_path((0, 4, 8), 3, only_free=True)
    assert table.occ[0] == 7                      # (t=0, cell 0) stays agent 7's
    assert table.occ[1 * grid.cells + 4] == 3
    assert all(table.occ[t * grid.cells + 8] == 3 for t in range(2, 6))


def test_a_lent_table_leaves_the_view_exactly_as_it_was():
    grid = Grid(7)
    view = TrajectoryView(grid, 10)
    F, L = int(Action.FORWARD), int(Action.LEFT)
    view.update(Trajectory.build(grid, 1, 1, 0, grid.cell(1, 1), 0, [F, F, F]))
    view.update(Trajectory.build(grid, 2, 1, 0, grid.cell(4, 1), 0, [F, L, F]))
    view.update(Trajectory.build(grid, 3, 1, 0, grid.cell(2, 5), 1, []))
    assert not view.overlap  # the in-place case
    before = (view.occ[:], view.masks.copy())
    avoid = Trajectory.build(grid, 1, 0, 0, grid.cell(2, 2), 3, [F, L, F, F]).cells
    want = view.table_excluding((1, 2))
    want.write_path(avoid, 1, only_free=True)
    with view.excluding((1, 2)) as lent:
        assert lent.occ is view.occ  # lent, not copied
        lent.write_path(avoid, 1, only_free=True)
        assert (lent.occ, lent.masks) == (want.occ, want.masks)
    assert (view.occ, view.masks) == before
    try:
        with view.excluding((1,)) as lent:
            lent.write_path(avoid, 1, only_free=True)
            raise KeyError("a search that fails half way")
    except KeyError:
        pass
    assert (view.occ, view.masks) == before  # put back even then


def test_the_version_vector_follows_every_change_and_never_alters_one_handed_out():
    grid = Grid(8)
    view = TrajectoryView(grid, 10)
    rng = random.Random(1)
    version: dict[int, int] = {}
    handed: list[tuple[list, list]] = []
    for _ in range(2000):
        a, op = rng.randrange(1, 12), rng.random()
        if op < 0.7:
            version[a] = version.get(a, 0) + rng.choice([0, 1, 1, 2])
            view.update(Trajectory.build(grid, a, version[a], 0, rng.choice(grid.spawn_cells), 0, ()))
        elif op < 0.8:
            view.remove_agent(a)
        elif op < 0.85:
            view.make_ghost(a, (rng.choice(grid.spawn_cells),))
        n = 11 if op < 0.95 else rng.choice([10, 11])  # a fleet of 11, or a vector of another size
        listed = view.versions(n)
        assert listed == [view.trajectories[x].version if x in view.trajectories else 0 for x in range(1, n + 1)]
        handed.append((listed, list(listed)))
    assert all(got == kept for got, kept in handed)  # a message holding an earlier list keeps it


def with_claims(table: Table, view: TrajectoryView, skip=()) -> Table:
    """A table with the view's claims (but ``skip``'s) written into its free entries."""
    n = view.grid.cells
    for a, cells in view.claims.items():
        if a in skip:
            continue
        for c in cells:
            for t in range(view.depth + 1):
                if table.occ[t * n + c] == -1:
                    table.occ[t * n + c] = CLAIM + a
                    table.masks[t] |= 1 << c
    return table


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**9))
def test_claims_hold_every_free_entry_of_their_cells_and_give_way_to_routes(seed):
    """The right of way in the view: wherever no committed route holds a claimed cell, the claim
    does, whatever routes come and go; a claimant's own tables leave its claim out; no claim is
    ever a conflict."""
    rng, grid, view, versions = random_world(seed)
    for _ in range(40):
        op = rng.random()
        if op < 0.1:
            view.set_tick(view.tick + 1)
            continue
        if op < 0.25:
            cells = rng.sample(range(grid.cells), k=rng.randint(0, 6))
            claimants = rng.sample(range(1, 7), k=rng.randint(0, 3))
            view.set_claims({a: tuple(cells[k::len(claimants)]) for k, a in enumerate(claimants)
                             if cells[k::len(claimants)]})
        else:
            aid, actions = random_update(rng, view, versions, waits=rng.random() < 0.3)
            if any(actions):
                assert aid not in view.claims  # a claimant that drives gives its claim up
        assert (view.occ, view.masks) == (lambda t: (t.occ, t.masks))(with_claims(scratch(view, view.ids), view))
        ex = tuple(rng.sample(view.ids, k=min(len(view.ids), rng.randint(0, 2))))
        want = with_claims(scratch(view, [a for a in view.ids if a not in ex]), view, skip=ex)
        got = view.table_excluding(ex)
        assert (got.occ, got.masks) == (want.occ, want.masks)
        before = (view.occ[:], view.masks.copy())
        with view.excluding(ex) as lent:
            assert (lent.occ, lent.masks) == (want.occ, want.masks)
        assert (view.occ, view.masks) == before
        if not view.ids:
            continue
        sub = rng.sample(view.ids, k=min(len(view.ids), 3))
        me = rng.choice(view.ids)
        with view.of_agents(sub, me) as lent:
            mine = with_claims(scratch(view, []), view, skip=(me,))
            for a in sub:
                mine.write_path(view.cells_now(a), a, only_free=False)
            assert (lent.occ, lent.masks) == (mine.occ, mine.masks)
        probe = Trajectory.build(grid, me, 0, view.tick, view.cell(me), view.heading(me),
                                 [rng.choice(list(Action)) for _ in range(rng.randint(1, 8))]).cells
        assert view.conflicting_agents(me, probe) == pairwise_conflicts(view, me, probe)
