"""``simulate(wire=True)`` admits every message through each receiver's own gate, as processes do:
what a gate turns away is counted and never reaches a brain; without ``wire`` nothing is checked."""

from __future__ import annotations

import pytest

import karma_dmapf.sim.run as sim_run
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.protocol import messages as m
from karma_dmapf.sim.bus import Bus
from karma_dmapf.sim.conformance import differences

CFG = SimConfig(policy="karma", grid=5, agents=6, ticks=30, seed=11)


class _Spy(Bus):
    """The simulator's bus, kept for the test to look at once the run is over."""

    made: list[Bus] = []

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        _Spy.made.append(self)


class _Injector(_Spy):
    """Behind the first State to the coordinator, a repeat of it and the same State published on
    another agent's key (that agent speaking in the first one's name)."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.injected: tuple[int, int] | None = None  # (the State's sender, the forger)

    def before_delivery(self) -> None:
        if self.injected is None and self.queue:
            sender, (dest, msg) = self.queue[0]
            if dest == m.COORDINATOR and type(msg) is m.State:
                forger = next(a for a in self.order if a != sender)
                self.queue.insert(1, (sender, (dest, msg)))
                self.queue.insert(2, (forger, (dest, msg)))
                self.injected = (sender, forger)


def _run(bus: type[Bus], monkeypatch, wire: bool):
    _Spy.made.clear()
    monkeypatch.setattr(sim_run, "Bus", bus)
    result = sim_run.simulate(CFG, wire=wire)
    (made,) = _Spy.made
    return result, made


def test_a_wire_run_admits_every_message_at_every_receiver(monkeypatch):
    result, bus = _run(_Spy, monkeypatch, wire=True)
    assert set(bus.gates) == {m.COORDINATOR, *bus.order}
    for pid, gate in bus.gates.items():
        c = gate.counters
        assert c.received > 0 and c.sent > 0, pid  # nothing bypassed the gate of any process
        assert sum(c.by_type.values()) == c.received, (pid, c)  # and everything was admitted
        assert c.rejected == c.duplicates == c.foreign == c.echoes == 0 and not gate.refusals.counts
    assert bus.gates[m.COORDINATOR].counters.by_type["State"] == CFG.agents * CFG.ticks
    assert all(gate.counters.by_type["Start"] == 1 for pid, gate in bus.gates.items() if pid != m.COORDINATOR)
    assert result.rejected == {} and result.departures["rejected messages"] == 0


def test_a_wire_run_refuses_and_counts_a_repeat_and_a_forgery(monkeypatch):
    clean, _ = _run(_Spy, monkeypatch, wire=True)
    result, bus = _run(_Injector, monkeypatch, wire=True)
    sender, forger = bus.injected
    gate = bus.gates[m.COORDINATOR]
    assert gate.counters.duplicates == 1
    assert gate.counters.rejected == 1 and dict(gate.refusals.counts) == {f"State from {sender}: key": 1}
    assert result.rejected == {f"coordinator: State from {sender}: key": 1}
    assert result.departures["rejected messages"] == 1
    assert differences(clean, result) == []  # neither reached the coordinator's brain


@pytest.mark.parametrize("bus", [_Spy, _Injector])
def test_without_wire_nothing_is_checked(monkeypatch, bus):
    result, made = _run(bus, monkeypatch, wire=False)
    assert made.gates == {} and made.bytes == 0
    assert not any(k.startswith("coordinator: ") for k in result.rejected)
