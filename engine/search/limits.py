"""How long a search runs before it gives up or hands over to the layered search.

The searches read these at every call (``limits.LAYERED_AFTER``), so that a test can move a
hand-over to the first pops and check that it changes no answer.
"""

#: Pops after which a search gives up (MODEL.md §7's max_iterations).
MAX_ITERATIONS = 100_000
#: Pops after which a search first asks whether it can succeed at all (:func:`~.bitsets.hopeless`).
PROOF_AFTER = 48
#: Pops after which a search settles the question exactly, layer by layer (:func:`~.bitsets.layered`).
LAYERED_AFTER = 64
