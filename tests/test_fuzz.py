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


def test_structural_mutations_are_refused_at_the_gate_and_never_crash():
    """Deep nesting, huge containers, lying length headers, long keys and invented senders: the
    gate turns every one away (none is a message of the run), counted, and no table grows."""
    import numpy as np

    from karma_dmapf.protocol.checks import Refusals, World
    from karma_dmapf.protocol.gate import Counters, Gate
    from karma_dmapf.sim.fuzz import WORLD, structural

    snap = snapshot(SimConfig(policy="karma", grid=5, agents=6, ticks=60, seed=3), 20)
    rng = np.random.default_rng(5)
    for receiver in (0, 1):
        gate = Gate(WORLD, receiver, Counters(), Refusals(f"fuzzed {receiver}"))
        gate.dims = World.of(snap.config)
        seeds = snap.seeds[receiver]
        for _ in range(150):
            key, data = structural(*seeds[int(rng.integers(len(seeds)))], rng)
            assert gate.admit(key, data, snap.run) is None, key[:60]
        assert gate.counters.rejected == 150
        assert all(k.split(" from ")[1].split(":")[0] in {"-1", *map(str, range(7))} for k in gate.refusals.counts)
        assert len(gate.dedup._seen) <= 7


def _may_write(name: str, key: str) -> bool:
    """What agent ``name`` publishes on: its broadcasts, to the coordinator, to another agent."""
    head = f"karma/livefuzz/{name}/"
    rest = key[len(head):] if key.startswith(head) else None
    return rest in ("all", "to/coordinator") or (rest is not None and rest.startswith("to/agent-")
                                                 and rest[9:].isdigit() and rest != f"to/{name}")


@pytest.mark.processes
def test_a_secured_world_outlives_its_insiders_mutated_messages(tmp_path):
    """Real messages captured in a running secured world, mutated (values and structure, keys and
    channels) and published into it with agent 1's certificate and the viewer's: no process dies,
    the coordinator writes its result, no robots collide; the hub lets nothing of the viewer's
    through and nothing of agent 1's on a key it does not write; the rest reaches the gates."""
    from karma_dmapf.sim.fuzz import live

    out = live(SimConfig(policy="karma", grid=5, agents=6, ticks=40, seed=3), 300, tmp_path, seed=3, rate=15)
    assert out.deaths() == [] and out.stopped == ["hub"], (out.exit_codes, out.stopped)
    assert out.result_written and out.violations == 0
    assert sum(out.sent.values()) == 300 and min(out.sent.values()) > 100, out.sent
    assert out.passed_hub.get("viewer", 0) == 0 and "viewer" not in out.passed_keys
    assert out.passed_hub["agent-1"] > 50
    assert [k for k in out.passed_keys["agent-1"] if not _may_write("agent-1", k)] == []
    assert out.rejected > 50  # what got through reached the coordinator's gate and brain, and was turned away
