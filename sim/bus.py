"""An in-memory, first-in-first-out message bus between the brains of one run.

Delivery order is deterministic: a broadcast goes to the agents in id order, then to the
coordinator; a broadcast is not echoed to its sender. With ``wire=True`` every message is
encoded, published on the key its sender's runtime would use, and admitted by each receiver's own
:class:`protocol.gate.Gate` (decoded, of the run, from the sender its key names, not a repeat,
fitting the run), exactly as over Zenoh: a run also proves the wire format and the admission, and
what a gate turns away never reaches a brain. Two hooks serve
the crash tests, which replace the coordinator mid-run: :meth:`Bus.before_delivery` (called
before each delivery when a subclass defines it) and :meth:`Bus.coordinator_said` (what the
coordinator answered, before it is queued).
"""

from __future__ import annotations

from bisect import bisect_right
from collections import Counter, deque

from karma_dmapf.agent.brain import AgentBrain
from karma_dmapf.coordinator.brain import CoordinatorBrain
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.protocol import keys
from karma_dmapf.protocol.checks import Refusals, World
from karma_dmapf.protocol.codec import encode
from karma_dmapf.protocol.gate import Counters, Gate
from karma_dmapf.protocol.messages import ALL, COORDINATOR, Envelope, Message, Start, Trajectory

#: the world a simulated run's keys are built in (a process takes its own from ``--world``)
WORLD = "sim"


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
        #: agents whose process dies once it has sent its message of this sequence number (a death
        #: in the middle of a tick, as the coordinator of processes reports it: see simulate's stops)
        self.silent_after: dict[int, int] = {}
        # Agents of one simulation share one trajectory view (sim/run.py): once the first of them
        # has taken a route in, it is a no-op for every other, which then only needs the
        # message if it holds messages back until it is ready. Skipping the rest saves a call
        # per agent and route (a quadratic cost in the fleet); it changes nothing they do.
        views = {id(a.view) for a in agents.values()}
        self.shared_view = next(iter(agents.values())).view if len(views) == 1 else None
        #: with ``wire``, each receiver's admission, as its runtime's link holds it
        self.gates: dict[int, Gate] = {}
        #: the run each agent's gate admits: none until its Start names it, as in the agent runtime
        self.runs: dict[int, str | None] = {}
        if wire:
            for pid in [COORDINATOR, *self.order]:
                self.gates[pid] = Gate(WORLD, pid, Counters(), Refusals(keys.identity(pid)))
                self.runs[pid] = None
            self.gates[COORDINATOR].dims = World.of(coordinator.config)  # the coordinator knows its run

    def admit(self, pid: int, key: str, data: bytes) -> Message | None:
        """What process ``pid``'s gate lets through of ``data`` published on ``key`` (None: turned
        away, and counted there), with the run id its runtime would hold."""
        gate = self.gates[pid]
        if pid == COORDINATOR:
            return gate.admit(key, data, self.coordinator.run)
        msg = gate.admit(key, data, self.runs[pid])
        if type(msg) is Start and self.runs[pid] is None:
            # as the agent runtime joins: from now on only this run, and messages must fit its world
            self.runs[pid] = msg.run
            gate.dims = World.of(SimConfig.from_dict(msg.config))
        return msg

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
        seen, seen_n, seen_d = None, -1, 0
        waiting = {a for a in order if agents[a].waiting.held}  # agents holding messages back
        gated, gates, admit = self.wire, self.gates, self.admit
        key, data = "", b""  # under wire: what the message in hand was published as
        silent, dies = self.silent_after, None  # the agent whose last message was the one in hand

        def deliver(aid: int, msg) -> None:
            if gated:  # the receiver gets what its own gate decodes and lets through
                msg = admit(aid, key, data)
                if msg is None:
                    return
            brain = agents[aid]
            for env in brain.handle(msg):
                queue.append((aid, env))
            if brain.waiting.held:
                waiting.add(aid)
            else:
                waiting.discard(aid)

        while True:
            if dies is not None:  # its last message is out: the process is gone, and the coordinator sees it go
                stopped.add(dies)
                self.post(COORDINATOR, self.coordinator.agent_lost(dies))
                dies = None
            if hooked:
                self.before_delivery()
            if not queue:
                self.post(COORDINATOR, self.coordinator.idle())  # a world with nobody left runs on
                if not queue:
                    return
            sender, (dest, msg) = queue.popleft()
            live, dying = self.coordinator.live, self.coordinator.state.dying
            if live is not seen or len(live) != seen_n or len(dying) != seen_d:  # a stop (or a new coordinator)
                seen, seen_n, seen_d = live, len(live), len(dying)
                stopped.update(a for a in agents if a not in live or a in dying)
            if sender != COORDINATOR and sender in stopped:
                continue  # what a stopped agent had sent but not yet handed over is lost
            if silent and silent.get(sender) == msg.seq:
                dies = sender
            counts[type(msg).__name__] += 1
            if self.observer is not None:
                self.observer(msg)
            if gated:
                data = encode(msg)
                self.bytes += len(data)
                key = keys.outbox(WORLD, sender, dest)
                own = gates.get(sender)
                if own is not None:  # as a link puts it: counted, and remembered (its echo is no forgery)
                    own.counters.sent += 1
                    own.counters.bytes_sent += len(data)
                    own.sent(data)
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
                                if gated:  # over Zenoh every agent's gate still sees the route
                                    resume = set(rest)
                                    for other in order[bisect_right(order, aid):]:
                                        if other != sender and other not in stopped and other not in resume:
                                            admit(other, key, data)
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
                if gated:
                    msg = admit(COORDINATOR, key, data)
                    if msg is None:
                        continue
                tick = self.coordinator.tick
                out = self.coordinator.handle(msg)
                if tapped:
                    self.coordinator_said(tick, out)
                for env in out:
                    queue.append((COORDINATOR, env))
