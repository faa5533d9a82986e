"""The space-time searches of MODEL.md §7 and the unobstructed distances, one module a job:

* :mod:`.exact`: the reference mode's A*, the reference code's open list bit for bit.
* :mod:`.fast`: the default mode's A*, optimal with far fewer expansions; in Python, or on floors
  where they repay in the compiled kernels (:mod:`.compiled` decides, :mod:`.kernels` and
  :mod:`.bitset_kernels` are the numba ports, :mod:`.warm` loads them up front).
* :mod:`.bitsets`: the layered search a long search hands over to, and the proof of hopelessness.
* :mod:`.distances`: per-goal distance tables and the uncounted minimum times.
* :mod:`.limits`, :mod:`.tables`: the search budgets and the per-floor lookups they share.

Both A* searches take a reservation table (:class:`~engine.reservations.Table`) and return an
optimal route (a list of action codes) or None.
"""

from karma_dmapf.engine.search.bitsets import hopeless, layered
from karma_dmapf.engine.search.compiled import use_compiled
from karma_dmapf.engine.search.distances import distances_to_goal, min_time
from karma_dmapf.engine.search.exact import search_exact
from karma_dmapf.engine.search.fast import search_fast
from karma_dmapf.engine.search.limits import MAX_ITERATIONS
from karma_dmapf.engine.search.warm import warm_kernels

__all__ = ["MAX_ITERATIONS", "distances_to_goal", "hopeless", "layered", "min_time", "search_exact", "search_fast",
           "use_compiled", "warm_kernels"]
