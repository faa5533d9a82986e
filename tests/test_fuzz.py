"""Mutated messages into every brain from the middle of a run, through the runtime's own
admission: nothing crashes, nothing hangs, every message is counted (benchmarks/fuzz.py runs
100 000 per brain)."""

from __future__ import annotations

import logging

import pytest

from karma_dmapf.coordinator.brain import Phase
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.sim.fuzz import fuzz, snapshot

N = 5000


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


@pytest.mark.parametrize("payment", ["peer", "society"])
def test_every_agent_brain_survives_mutated_messages(payment):
    snap = snapshot(SimConfig(policy="karma", grid=5, agents=6, ticks=60, seed=3, payment=payment), 20)
    for aid in snap.agents:
        st = fuzz(snap, aid, N, seed=aid)
        assert st.crashes == [] and st.hangs == [], (aid, st.crashes[:3], st.hangs[:3])
        assert st.accounted() and st.fed == N
        assert st.admitted > N // 5 and st.refused_by_brain > 0  # the mutations reached the brain's logic


@pytest.mark.parametrize("phase, kinds", [(Phase.STATES, ("State",)), (Phase.ACKS, ("AssignAck",)),
                                          (Phase.PLANNING, None)])
def test_the_coordinator_survives_mutated_messages(phase, kinds):
    snap = snapshot(SimConfig(policy="karma", grid=5, agents=6, ticks=60, seed=3, payment="society"), 20,
                    phase=phase, turns=1)
    st = fuzz(snap, 0, N, seed=7, kinds=kinds)
    assert st.crashes == [] and st.hangs == [], (st.crashes[:3], st.hangs[:3])
    assert st.accounted() and st.admitted > N // 5 and st.refused_by_brain > 0


def test_the_fuzzer_finds_what_the_checks_stop():
    # without the wire checks the same mutations do crash a brain: the test above can fail
    import karma_dmapf.protocol.gate as gate

    checks = gate.problem
    gate.problem = lambda *a, **k: None
    try:
        snap = snapshot(SimConfig(policy="karma", grid=5, agents=6, ticks=60, seed=3), 20)
        crashes = sum(len(fuzz(snap, aid, 3000, seed=aid).crashes) for aid in (1, 2, 3))
    finally:
        gate.problem = checks
    assert crashes > 0
