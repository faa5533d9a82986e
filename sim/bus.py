"""An in-memory, first-in-first-out message bus between the brains of one run.

Delivery order is deterministic: a broadcast goes to the agents in id order, then to the
coordinator; a broadcast is not echoed to its sender. With ``wire=True`` every message makes a
round trip through the protocol codec, so a run also proves the wire format.
"""

from __future__ import annotations

from collections import Counter, deque

from agent.brain import ALL, AgentBrain
from coordinator.brain import CoordinatorBrain
from protocol import messages as m
from protocol.codec import decode, encode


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
        self.live = coordinator.live  # a stopped agent gets nothing more
        self.bytes = 0

    def run(self, first: list) -> None:
        """Deliver ``first`` and everything it causes."""
        queue = deque((m.COORDINATOR, env) for env in first)
        agents, coord, order = self.agents, self.coordinator, self.order
        while queue:
            sender, (dest, msg) = queue.popleft()
            if sender != m.COORDINATOR and sender not in self.live:
                continue  # what a stopped agent had sent but not yet handed over is lost
            self.counts[type(msg).__name__] += 1
            if self.observer is not None:
                self.observer(msg)
            if self.wire:
                data = encode(msg)
                self.bytes += len(data)
                msg = decode(data)
            if dest == ALL:
                for aid in order:
                    if aid != sender and aid in self.live:
                        for env in agents[aid].handle(msg):
                            queue.append((aid, env))
                if sender != m.COORDINATOR:
                    for env in coord.handle(msg):
                        queue.append((m.COORDINATOR, env))
            elif dest == m.COORDINATOR:
                for env in coord.handle(msg):
                    queue.append((m.COORDINATOR, env))
            else:
                brain = agents.get(dest) if dest in self.live else None
                if brain is not None:
                    for env in brain.handle(msg):
                        queue.append((dest, env))
