"""The warehouse's traffic rules, beside the paper's core (none of them is the paper's).

- :mod:`.lanes`: one-way corridors (which moves between neighbouring cells a floor allows);
- :mod:`.right_of_way`: who claims the next cells of its way, and :mod:`.claims`, the claims as
  an overlay the reservation table consults;
- :mod:`.shelf_cap`: the shelf area and the cap on robots in it;
- :mod:`.rules`: :class:`~.rules.Traffic`, the rules of one run built from its config, which the
  planner and the coordinator receive; make way's behaviours are named there.

Why each rule exists and what it was measured to do: ``docs/warehouse.md``.
"""
