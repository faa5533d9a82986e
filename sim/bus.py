"""An in-memory, first-in-first-out message bus between the brains of one run.

Delivery order is deterministic: a broadcast goes to the agents in id order, then to the
coordinator; a broadcast is not echoed to its sender. With ``wire=True`` every message makes a
round trip through the protocol codec, so a run also proves the wire format. Two hooks serve
the crash tests, which replace the coordinator mid-run: :meth:`Bus.before_delivery` (called
before each delivery when a subclass defines it) and :meth:`Bus.coordinator_said` (what the
coordinator answered, before it is queued).
"""

from __future__ import annotations

from collections import Counter, deque

from karma_dmapf.agent.brain import AgentBrain
from karma_dmapf.coordinator.brain import CoordinatorBrain
from karma_dmapf.protocol.codec import decode, encode
from karma_dmapf.protocol.messages import ALL, COORDINATOR, Envelope, Trajectory


class Bus:
    """Moves envelopes between one coordinator and its agents until nothing is left to move."""

    def __init__(self, coordinator: CoordinatorBrain, agents: dict[int, AgentBrain],
                 wire: bool = False, observer=None) -> None:
        self.coordinator = coordinator
        self.agents = agents
        self.order = sorted(agents)
        self.wire = wire
        self.counts: Counter[str] = Counter()
        self.observer = observer  # sees every message once, as a subscriber to all keys would
        self.bytes = 0
        self.queue: deque[tuple[int, Envelope]] = deque()
        #: agents that stopped: they get nothing more, and what they had not handed over is lost
        self.stopped: set[int] = set()
        # Agents of one simulation share one trajectory view (sim/run.py): once the first of them
        # has taken a route in, it is a no-op for every other, which then only needs the
        # message if it holds messages back until it is ready. Skipping the rest saves a call
        # per agent and route (a quadratic cost in the fleet); it changes nothing they do.
        views = {id(a.view) for a in agents.values()}
        self.shared_view = next(iter(agents.values())).view if len(views) == 1 else None

    def post(self, sender: int, envelopes: list[Envelope]) -> None:
        """Queue what a brain sent."""
        append = self.queue.append
        for env in envelopes:
            append((sender, env))

    def before_delivery(self) -> None:
        """Called before each delivery and once the queue is empty, if a subclass defines it."""

    def coordinator_said(self, tick: int, out: list[Envelope]) -> None:
        """Called with every answer of the coordinator before it is queued (``tick``: the tick in
        which it handled the message), if a subclass defines it."""

    def run(self, first: list[Envelope]) -> None:
        """Deliver ``first`` and everything it causes."""
        queue, agents, order, stopped, counts = self.queue, self.agents, self.order, self.stopped, self.counts
        hooked = type(self).before_delivery is not Bus.before_delivery
        tapped = type(self).coordinator_said is not Bus.coordinator_said
        # an auditing coordinator overhears what agents say to each other, as over Zenoh
        overhears = self.coordinator.auditor is not None
        self.post(COORDINATOR, first)
        seen, seen_n = None, -1
        waiting = {a for a in order if agents[a]._waiting}  # agents holding messages back

        def deliver(aid: int, msg) -> None:
            brain = agents[aid]
            for env in brain.handle(msg):
                queue.append((aid, env))
            if brain._waiting:
                waiting.add(aid)
            else:
                waiting.discard(aid)

        while True:
            if hooked:
                self.before_delivery()
            if not queue:
                self.post(COORDINATOR, self.coordinator.idle())  # a world with nobody left runs on
                if not queue:
                    return
            sender, (dest, msg) = queue.popleft()
            live = self.coordinator.live
            if live is not seen or len(live) != seen_n:  # a stop (or a new coordinator)
                seen, seen_n = live, len(live)
                stopped.update(a for a in agents if a not in live)
            if sender != COORDINATOR and sender in stopped:
                continue  # what a stopped agent had sent but not yet handed over is lost
            counts[type(msg).__name__] += 1
            if self.observer is not None:
                self.observer(msg)
            if self.wire:
                data = encode(msg)
                self.bytes += len(data)
                msg = decode(data)
            if dest == ALL:
                # once the shared view has this route the others need it only to resume (with
                # 1 000 robots every route looped over all of them)
                rest = ()
                for aid in order:
                    if aid != sender and aid not in stopped:
                        deliver(aid, msg)
                        if type(msg) is Trajectory and self.shared_view is not None:
                            known = self.shared_view.trajectories.get(msg.agent)
                            if known is not None and known.version >= msg.version:
                                rest = sorted(a for a in waiting if a > aid)  # in id order, as the rest
                                break
                for aid in rest:
                    if aid != sender and aid not in stopped:
                        deliver(aid, msg)
            elif dest != COORDINATOR:
                if dest not in stopped and dest in agents:
                    deliver(dest, msg)
                if not (overhears and sender != COORDINATOR):
                    continue
            if dest == COORDINATOR or sender != COORDINATOR:  # (overheard, the agents' own messages)
                tick = self.coordinator.tick
                out = self.coordinator.handle(msg)
                if tapped:
                    self.coordinator_said(tick, out)
                for env in out:
                    queue.append((COORDINATOR, env))
