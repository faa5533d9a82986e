"""The coordinator's journal: a coordinator that dies anywhere in a tick is replaced by one that
resumes from the journal, and the run ends exactly as if nothing had happened."""

from __future__ import annotations

from collections import Counter

import msgspec
import pytest

from karma_dmapf.agent.brain import AgentBrain
from karma_dmapf.coordinator.brain import CoordinatorBrain, Phase
from karma_dmapf.coordinator.journal import Entry, Header, Incarnation, JournalError, JournalWriter, load
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.grid import grid_for
from karma_dmapf.engine.reservations import TrajectoryView
from karma_dmapf.engine.streams import make_streams
from karma_dmapf.protocol import messages as m
from karma_dmapf.sim.bus import Bus
from karma_dmapf.sim.run import simulate


class CrashingBus(Bus):
    """The simulator's bus, but the coordinator dies after handling ``n`` messages of tick ``t``
    for each (t, n) (t = "ending": once n final reports are in): what it had sent and not yet
    delivered is lost, what is sent to it while it is away too, and a new one takes over from
    the journal (the agents keep their state). A resumed coordinator finds the agents the old one
    had stopped missing, as the runtime does when they do not come back."""

    def __init__(self, cfg: SimConfig, crashes, journal: list[Entry], stops, audit: bool = False) -> None:
        view = TrajectoryView(grid_for(cfg), cfg.depth)
        streams = make_streams(cfg.streams, cfg.seed)
        coord = CoordinatorBrain(cfg, streams=streams, audit=audit)
        self.audit = audit
        coord.recovery.journaling = True
        coord.scheduled_stops = {t: list(a) for t, a in (stops or {}).items()}
        super().__init__(coord, {a: AgentBrain(a, cfg, view=view, streams=streams) for a in coord.ids})
        self.cfg, self.pending, self.journal, self.epoch = cfg, list(crashes), journal, 0
        self.handled: Counter = Counter()  # messages the coordinator handled, per tick

    def coordinator_said(self, tick, out) -> None:
        self.handled[tick] += 1
        # journaled before anything it made possible goes out
        self.journal.extend(self.coordinator.recovery.take_entries(out))

    def _crash_now(self, t, n) -> bool:
        coord = self.coordinator
        if t == "ending":  # n of the final reports are in
            return coord.phase is Phase.ENDING and len(coord.reports) >= n
        return coord.tick == t and self.handled[t] >= n

    def before_delivery(self) -> None:
        if self.pending and not self.coordinator.done and (not self.queue or self._crash_now(*self.pending[0])):
            self.pending.pop(0)
            self._restart()

    def _restart(self) -> None:
        self.epoch += 1
        old = self.coordinator  # (a process gone is missing for its successor, as the runtime finds it)
        self.stopped.update(a for a in self.agents if a not in old.live or a in old.state.dying)
        for item in list(self.queue):
            if item[0] == m.COORDINATOR or item[1][0] == m.COORDINATOR:
                self.queue.remove(item)
        # the new incarnation: the entries decoded back, as a restarted process reads them
        entries = [msgspec.json.decode(msgspec.json.encode(e), type=Entry) for e in self.journal]
        coord = self.coordinator = CoordinatorBrain.resume(self.cfg, "", entries, self.epoch, audit=self.audit)
        coord.recovery.journaling = True
        self.handled.clear()
        # as the runtime asks the agents' queryables for the routes committed meanwhile
        coord.adopt_routes([b.latest_trajectory() for a, b in sorted(self.agents.items()) if a not in self.stopped])
        out = coord.resume_tick()
        gone = [env for a in sorted(self.stopped & coord.live) for env in coord.agent_lost(a)]
        self.post(m.COORDINATOR, coord.freeze_before(gone + out))


def run_with_crashes(cfg: SimConfig, crashes: list[tuple[int, int]], journal: list[Entry] | None = None,
                     stops: dict[int, list[int]] | None = None, audit: bool = False):
    """One run over a :class:`CrashingBus`; its result."""
    bus = CrashingBus(cfg, crashes, [] if journal is None else journal, stops, audit)
    bus.run(bus.coordinator.start())
    coord = bus.coordinator
    assert coord.result is not None, f"stuck in phase {coord.phase} at tick {coord.tick}"
    return coord.result


@pytest.mark.parametrize("policy", ["token_passing", "egoistic", "karma"])
@pytest.mark.parametrize("crashes", [[(30, 0)], [(30, 5)], [(30, 12)], [(12, 25), (13, 3), (60, 40)],
                                     [(100, 7)], [(0, 3)], [("ending", 4)]])
def test_a_coordinator_resumed_from_its_journal_changes_nothing(policy, crashes):
    cfg = SimConfig(policy=policy, grid=5, agents=10, ticks=100, seed=41)
    want = simulate(cfg)
    got = run_with_crashes(cfg, crashes)
    assert got.metrics == want.metrics
    assert got.karma_balances == want.karma_balances
    assert got.negotiation_cases == want.negotiation_cases
    assert got.records == want.records
    assert got.violations == [] and got.starving == []


@pytest.mark.parametrize("policy", ["egoistic", "karma"])
@pytest.mark.parametrize("crashes", [[(30, 0)], [(30, 12)], [(12, 25), (13, 3), (60, 40)], [("ending", 4)]])
def test_an_audited_coordinator_resumes_without_faulting_anyone(policy, crashes):
    # the negotiations of the tick it runs again were heard by its predecessor only: it takes that
    # tick's turns as they say, and its ledger starts anew from the balances reported next
    cfg = SimConfig(policy=policy, grid=5, agents=10, ticks=100, seed=41, payment="society")
    want = simulate(cfg)
    got = run_with_crashes(cfg, crashes, audit=True)
    # (a turn under way when its coordinator died may end while the successor runs the tick again
    # from its start: that PlanDone is turned away, and the replay of the Turn answers it later)
    assert got.faults == [] and got.interlocks == 0
    assert all(k.startswith("PlanDone: not") for k in got.rejected)
    assert got.metrics == want.metrics and got.records == want.records and got.karma_balances == want.karma_balances


@pytest.mark.parametrize("crashes", [[(20, 0)], [(20, 9)], [(35, 14)]])
def test_resuming_in_the_v1_step_order_changes_nothing(crashes):
    cfg = SimConfig(policy="utilitarian", grid=5, agents=10, ticks=60, seed=44, step_order="v1")
    want, got = simulate(cfg), run_with_crashes(cfg, crashes)
    assert got.metrics == want.metrics and got.records == want.records


@pytest.mark.parametrize("crashes", [[(40, 9)], [(30, 0)], [(30, 6)], [(29, 200)]])
def test_a_run_with_a_stopped_agent_resumes_unchanged(crashes):
    # the stop lands at the start of tick 30; the coordinator dies long after it, or in the
    # same breath (its Gone went out with the Tick after the journal was written), or just
    # before it (the stop was never journaled: the successor finds the agent missing)
    cfg = SimConfig(policy="karma", grid=5, agents=10, ticks=80, seed=42)
    want = simulate(cfg, stops={30: [4]})
    got = run_with_crashes(cfg, crashes, stops={30: [4]})
    assert got.records == want.records and got.metrics == want.metrics
    assert got.violations == []
    delivered = [e for r in got.records for e in r.tasks if e.kind == "delivered"]
    assert len(delivered) == got.metrics["Completed Tasks"]


def _write(path, *items):
    w = JournalWriter(str(path))
    for item in items:
        w.write(item)
    w.close()


def test_journal_round_trip_and_a_torn_last_line(tmp_path):
    cfg = SimConfig(policy="karma", grid=5, agents=4, ticks=5, seed=1)
    coord = CoordinatorBrain(cfg)
    coord.recovery.journaling = True
    path = tmp_path / "j.jsonl"
    w = JournalWriter(str(path))
    w.write(Header("r1", "w", cfg.to_dict()))
    w.write(Incarnation(1))
    w.close()
    got = load(str(path))
    assert got.header.run == "r1" and got.epoch == 2 and got.entries == []
    intact = path.read_bytes()
    with open(path, "ab") as fh:
        fh.write(b'{"type":"entry","record":{"tick":1,"order":[],"agents":[]')  # a crash in the middle of a write
    got = load(str(path))
    assert got.entries == [] and got.good_bytes == len(intact)
    JournalWriter.take_over(str(path), got).close()
    # the torn tail is gone: the new incarnation's line follows the intact part directly
    assert path.read_bytes() == intact + b'{"type":"incarnation","epoch":2}\n'
    assert load(str(path)).epoch == 3


def test_a_last_line_without_its_newline_is_torn_even_if_it_parses(tmp_path):
    path = tmp_path / "j.jsonl"
    JournalWriter.begin(str(path), Header("r1", "w", {})).close()
    intact = path.read_bytes()
    with open(path, "ab") as fh:
        fh.write(b'{"type":"incarnation","epoch":7}')  # complete JSON, but the write may have been cut
    got = load(str(path))
    assert got.epoch == 1 and got.good_bytes == len(intact)
    with open(path, "ab") as fh:
        fh.write(b"\n")
    assert load(str(path)).epoch == 8


@pytest.mark.parametrize("content, error", [
    (b"", "no journal header"),
    (b'{"type":"incarnation","epoch":1}\n', "does not start with its header"),
    (b'{"type":"header","run":"r","world":"w","config":{}}\nnot json\n{"type":"incarnation","epoch":1}\n',
     "line 2"),
    (b'{"type":"header","run":"r","world":"w","config":{},"version":99}\n', "journal version 99"),
])
def test_damaged_journals_are_refused_with_a_reason(tmp_path, content, error):
    path = tmp_path / "j.jsonl"
    path.write_bytes(content)
    with pytest.raises(JournalError, match=error):
        load(str(path))


def test_a_missing_journal_is_a_clear_error(tmp_path):
    with pytest.raises(JournalError, match="cannot read the journal"):
        load(str(tmp_path / "nope.jsonl"))


def test_a_checkpoint_that_does_not_fit_its_run_is_refused():
    cfg = SimConfig(policy="karma", grid=5, agents=6, ticks=20, seed=3)
    journal: list[Entry] = []
    run_with_crashes(cfg, [], journal)
    assert len(journal) == cfg.ticks
    last = journal[-1]
    foreign = msgspec.structs.replace(last, checkpoint=msgspec.structs.replace(last.checkpoint, live=[1, 2, 99]))
    with pytest.raises(ValueError, match="does not fit"):
        CoordinatorBrain.resume(cfg, "", journal[:-1] + [foreign], 1)
    shorter = SimConfig(policy="karma", grid=5, agents=6, ticks=5, seed=3)
    with pytest.raises(ValueError, match="does not fit"):
        CoordinatorBrain.resume(shorter, "", journal, 1)


def test_a_sealed_journal_says_its_run_is_over(tmp_path):
    from karma_dmapf.coordinator.journal import Sealed

    path = tmp_path / "j.jsonl"
    JournalWriter.begin(str(path), Header("r1", "w", {})).close()
    assert load(str(path)).sealed is False  # a run that never finished: resumable
    w = JournalWriter.begin(str(path), Header("r1", "w", {}))
    w.write(Sealed())
    w.close()
    assert load(str(path)).sealed is True
