"""What an agent says of itself and nobody can check (issue 25, point 4): its count of A* searches is
bounded per tick, a lie beyond is its fault, and the result says whose word the figure is."""

from __future__ import annotations

import logging

import msgspec
import pytest

from karma_dmapf.agent.brain import AgentBrain
from karma_dmapf.coordinator.faults import MAX_CALLS_PER_TICK
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.protocol import messages as m
from karma_dmapf.sim.run import simulate

CFG = SimConfig(policy="karma", grid=5, agents=8, ticks=40, seed=42)


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


def inflating(by: int, liar: int = 3, at: int = 20):
    """Agents of which ``liar`` adds ``by`` A* calls to its count from tick ``at`` on (States, Report)."""
    class Inflating(AgentBrain):
        def handle(self, msg):
            out = super().handle(msg)
            if self.id == liar and msg.tick >= at:
                out = [(d, msgspec.structs.replace(s, astar_calls=s.astar_calls + by))
                       if type(s) in (m.State, m.Report) else (d, s) for d, s in out]
            return out
    return Inflating


def test_a_million_a_star_calls_in_one_tick_is_a_fault_and_never_counted():
    r = simulate(CFG, audit=True, agent=inflating(10**6))
    assert [(f["agent"], f["tick"], f["reason"]) for f in r.faults] == [(3, 20, "calls")]
    assert "in one tick" in r.faults[0]["detail"]
    assert r.metrics["A* Calls"] < 10**5  # what it said is not taken: it is stopped where it was


def test_a_count_within_the_bound_is_its_word():
    honest = simulate(CFG, audit=True)
    r = simulate(CFG, audit=True, agent=inflating(MAX_CALLS_PER_TICK // 2))
    # bounded, not checkable: taken as said (the result of processes names it as the agent's word)
    assert r.faults == [] and r.metrics["A* Calls"] == honest.metrics["A* Calls"] + MAX_CALLS_PER_TICK // 2
