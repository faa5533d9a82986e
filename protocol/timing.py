"""How long one process waits for another: every bound of the runtimes in one place.

A process that is gone is known at once (its liveliness token vanishes: 1.4–5.6 ms after a
SIGKILL on one host); so these bounds are for processes that are alive but slow or hung, and
they are long: on a loaded machine a partner is slow, not dead, and waiting for it is what keeps
a run of processes equal to the simulator's.
"""

from __future__ import annotations

#: An agent's longest wait for a Bid from a partner whose process is alive.
BID_TIMEOUT = 60.0
#: How often an agent looks for the liveliness of a partner that has not bid yet, and how long it
#: must have been absent to be taken for gone, if the coordinator has not said so first (its Gone
#: normally decides; a partner reconnecting after a hub restart is briefly absent too).
PRESENCE_CHECK = 2.0
PARTNER_GONE_AFTER = 10.0
#: The coordinator's longest wait for an agent whose process is alive: its planning turn, or its
#: answer to a phase (a State, an acknowledgement, a route).
TURN_TIMEOUT = 120.0
#: The coordinator gives up on a run in which nothing at all happened for this long.
STEP_TIMEOUT = 300.0
#: At the end, the longest wait for the final Report of an agent whose process has left (its
#: Report may still be on its way).
REPORT_GRACE = 5.0
#: After a hub restart, how long the coordinator waits for the presence of an agent to come
#: back (each reconnects at its own pace) before it takes it for gone.
AWAY_GRACE = 10.0
#: An agent's longest wait for a hub that went out of reach (the coordinator's is its join timeout).
HUB_TIMEOUT = 60.0
#: A token that vanishes is judged this long after: a hub that dies may take every token with it
#: a moment before its link is seen closed (then the process is only away, not gone).
SUSPECT_GRACE = 0.25
