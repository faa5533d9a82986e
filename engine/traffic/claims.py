"""The right of way's claims as an overlay on a reservation table.

The coordinator names a tick's claims (:mod:`engine.traffic.right_of_way`); in every robot's view
a claimed cell is then an obstacle to every route but the claimant's wherever no committed route
holds it already. The overlay keeps the claims and writes them into the free entries of a table:
:class:`engine.reservations.TrajectoryView` consults it where its table changes (a route written,
taken out or lent without some agents) and knows nothing else of claims. Claims give way to every
committed route (a route written over one takes the entry) and take back what a route gives up.
"""

from __future__ import annotations

from array import array

#: Claims stand in the tables under the claimant's id plus this: above every agent id, so that
#: every check for a free entry sees them, and told apart from agents wherever a conflict is
#: looked for.
CLAIM = 1 << 24


class ClaimOverlay:
    """This tick's claims (claimant -> cells) over a table of ``cells`` cells and ``depth + 1`` layers."""

    __slots__ = ("cells", "depth", "claims", "at", "runs", "source")

    def __init__(self, cells: int, depth: int) -> None:
        self.cells = cells
        self.depth = depth
        self.claims: dict[int, tuple[int, ...]] = {}
        self.at: dict[int, int] = {}  # cell -> claim id, for every claimed cell
        self.runs: dict[int, array] = {}  # claimant -> its id through the depth (written whole)
        self.source: object = None  # what the claims were read from (the reader's to use)

    def set(self, claims: dict[int, tuple[int, ...]], occ: array, masks: list[int]) -> bool:
        """Replace the claims, in ``occ`` and ``masks`` too; whether anything changed."""
        if claims == self.claims:
            return False  # every agent of the simulator's shared view sets the same claims
        self.lift(occ, masks, tuple(self.claims))
        self.claims = dict(claims)
        self.at = {c: CLAIM + a for a, cells in self.claims.items() for c in cells}
        self.runs = {a: array("i", (CLAIM + a,)) * (self.depth + 1) for a in self.claims}
        self.fill(self.indices(), occ, masks)
        return True

    def indices(self):
        """Every entry of every claimed cell."""
        n = self.cells
        return (c + t * n for c in self.at for t in range(self.depth + 1))

    def fill(self, indices, occ: array, masks: list[int], skip: tuple[int, ...] = ()) -> None:
        """Write the claims (but those of ``skip``) into the free entries among ``indices``."""
        at = self.at
        if not at:
            return
        n = self.cells
        for i in indices:
            cid = at.get(i % n)
            if cid is not None and occ[i] == -1 and cid - CLAIM not in skip:
                occ[i] = cid
                masks[i // n] |= 1 << (i % n)

    def give_way(self, indices, occ: array) -> None:
        """Free the claimed entries a path is about to take (it writes them next)."""
        if self.at:
            for i in indices:
                if occ[i] >= CLAIM:
                    occ[i] = -1

    def drop(self, aid: int, occ: array, masks: list[int]) -> None:
        """Take one claimant's claim out for the rest of the tick (it drives: its route holds what it needs)."""
        self.lift(occ, masks, (aid,))
        for c in self.claims.pop(aid):
            del self.at[c]
        del self.runs[aid]

    def lift(self, occ: array, masks: list[int], excluded: tuple[int, ...]) -> list[int]:
        """Take the claims of ``excluded`` agents out of a table (a claimant's own claim is no
        obstacle to it); the entries freed, for :meth:`restore`."""
        freed: list[int] = []
        if not self.claims:
            return freed
        n = self.cells
        for aid in excluded:
            for c in self.claims.get(aid, ()):
                bit = ~(1 << c)
                for t in range(self.depth + 1):
                    if occ[t * n + c] == CLAIM + aid:
                        occ[t * n + c] = -1
                        masks[t] &= bit
                        freed.append(t * n + c)
        return freed

    def restore(self, freed: list[int], occ: array) -> None:
        """Put back the entries :meth:`lift` freed."""
        n, at = self.cells, self.at
        for i in freed:
            occ[i] = at[i % n]

    def write_whole(self, occ: array, masks: list[int], me: int | None) -> None:
        """Write every claim but ``me``'s through the whole depth of a table of only some agents
        (written whole, before them: a tick's claims are many)."""
        if not self.claims:
            return
        n, bits = self.cells, 0
        for aid, cells in self.claims.items():
            if aid != me:
                run = self.runs[aid]
                for c in cells:
                    occ[c::n] = run
                    bits |= 1 << c
        for t in range(len(masks)):
            masks[t] |= bits

    def erase_whole(self, occ: array, me: int | None, free: array) -> None:
        """Undo :meth:`write_whole` (``free``: ``depth + 1`` entries of -1)."""
        n = self.cells
        for aid, cells in self.claims.items():
            if aid != me:
                for c in cells:
                    occ[c::n] = free

    def agents_only(self, found) -> list[int]:
        """The agents among ids found in a table (claims are no agents), ascending."""
        if self.claims:
            return sorted(a for a in found if a < CLAIM)
        return sorted(found)
