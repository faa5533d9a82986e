"""Run one simulation: a coordinator brain and n agent brains over the in-memory bus."""

from __future__ import annotations

import time

from karma_dmapf.agent.brain import AgentBrain
from karma_dmapf.coordinator.brain import CoordinatorBrain
from karma_dmapf.engine.config import Layout, SimConfig
from karma_dmapf.engine.grid import grid_for
from karma_dmapf.engine.reservations import TrajectoryView
from karma_dmapf.engine.results import RunResult
from karma_dmapf.engine.streams import make_streams
from karma_dmapf.protocol.messages import COORDINATOR
from karma_dmapf.sim.bus import Bus


def simulate(config: SimConfig, wire: bool = False, layout: Layout | None = None, sink=None,
             stops: dict[int, list[int | tuple[int, int]]] | None = None, audit: bool = False,
             agent=AgentBrain) -> RunResult:
    """Run a whole simulation in this process and return its result.

    ``sink`` (for example a :class:`viz.sink.RerunSink`) sees every message through its
    ``on_message`` and every tick's event record through its ``on_record``. ``stops`` injects
    faults: ``{tick: [agent, ...]}`` whose processes are gone as that tick begins (they never report
    it), as killed processes would be; an entry ``(agent, after)`` instead dies within the tick, once
    it has sent its message of sequence number ``after`` (a result's ``stopped`` entry of three).
    ``audit`` has the coordinator check every agent's word, as it does over processes; ``agent``
    makes the agent brains (a test may hand in a liar). ``wire`` sends every message through the
    codec and each receiver's admission gate, as between processes (:class:`sim.bus.Bus`).
    """
    t0 = time.perf_counter()
    # Over a synchronous bus every agent would hold an identical cache of the committed
    # trajectories, so they share one (each update is applied once; versions make the
    # repeats no-ops).
    view = TrajectoryView(grid_for(config), config.depth)
    # Keyed streams are derived anew by whoever draws; the reference mode's single generator
    # is consumed by every brain in turn, so they must all hold the same one.
    streams = make_streams(config.streams, config.seed)
    coordinator = CoordinatorBrain(config, streams=streams, layout=layout, audit=audit)
    agents = {a: agent(a, config, view=view, streams=streams) for a in coordinator.ids}
    coordinator.scheduled_stops = {t: [a for a in who if isinstance(a, int)] for t, who in (stops or {}).items()}
    bus = Bus(coordinator, agents, wire=wire, observer=sink.on_message if sink is not None else None)
    bus.silent_after = {a[0]: a[1] for who in (stops or {}).values() for a in who if not isinstance(a, int)}
    if sink is not None:
        coordinator.on_record = sink.on_record
    bus.run(coordinator.start())
    if sink is not None:
        sink.finish()
    if coordinator.result is None:
        raise RuntimeError(f"the run stopped in phase {coordinator.phase.value!r} at tick {coordinator.tick}")
    result = coordinator.result
    result.wall_seconds = time.perf_counter() - t0
    result.message_counts = dict(bus.counts)
    for brain in agents.values():  # what the agents turned away, beside what the coordinator did
        for key, n in brain.refusals.counts.items():
            result.rejected[f"agent {brain.id}: {key}"] = n
    # and what their gates did (wire only), under the names the processes' results give it
    for pid, gate in bus.gates.items():
        who = "coordinator" if pid == COORDINATOR else f"agent {pid}"
        for key, n in gate.refusals.counts.items():
            result.rejected[f"{who}: {key}"] = result.rejected.get(f"{who}: {key}", 0) + n
    result.departures["rejected messages"] = sum(result.rejected.values())
    return result
