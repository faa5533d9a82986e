"""Faults: stopped agents, silent partners, hung planners — and never a collision."""

from __future__ import annotations

import json
import logging
import signal
import sys
import time
from pathlib import Path

import msgspec
import pytest

from karma_dmapf.cli.options import config_to_args
from karma_dmapf.coordinator.demo import World, command, free_port, wait_for_port
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.grid import grid_for
from karma_dmapf.protocol import messages as m
from karma_dmapf.sim.run import simulate


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


def kinds(records, kind):
    return [(r.tick if hasattr(r, "tick") else r["tick"], e) for r in records
            for e in (r.tasks if hasattr(r, "tasks") else r["tasks"])
            if (e.kind if hasattr(e, "kind") else e[0]) == kind]


@pytest.mark.parametrize("policy", ["token_passing", "egoistic", "utilitarian", "karma"])
@pytest.mark.parametrize("seed", [41, 42, 43, 44, 45])
def test_stopped_agents_block_their_cells_and_the_rest_goes_on(policy, seed):
    cfg = SimConfig(policy=policy, grid=5, agents=10, ticks=100, seed=seed)
    r = simulate(cfg, stops={30: [3], 60: [7]})
    assert r.violations == [] and r.starving == []
    after = [e for t, e in kinds(r.records, "delivered") if t > 60]
    assert after, "deliveries must go on after the faults"
    # only the stopped agents' tasks go back to the pool (others may lose a task whose cell a
    # stopped robot now blocks: "lost" or "cancelled")
    assert {e.agent for _, e in kinds(r.records, "returned")} <= {3, 7}
    assert all(a.agent not in (3, 7) for rec in r.records if rec.tick >= 60 for a in rec.agents)
    assert r.lost_tasks == len(kinds(r.records, "lost"))


def _held_before(records, tick: int, agent: int) -> dict[int, str]:
    """The tasks an agent held just before ``tick``: each "assigned" (driving to it) or "picked"."""
    held: dict[int, str] = {}
    for rec in records:
        if rec.tick >= tick:
            break
        for e in rec.tasks:
            if e.kind == "assigned" and e.agent == agent:
                held[e.task] = "assigned"
            elif e.kind == "picked" and e.task in held:
                held[e.task] = "picked"
            elif e.kind in ("delivered", "returned", "lost", "cancelled"):
                held.pop(e.task, None)
    return held


def test_a_stopped_agents_carried_task_is_lost_and_the_one_it_drove_to_goes_back():
    seen = set()
    for policy in ["token_passing", "karma"]:
        for seed in range(41, 46):
            r = simulate(SimConfig(policy=policy, grid=5, agents=10, ticks=100, seed=seed), stops={30: [3], 60: [7]})
            for tick, agent in ((30, 3), (60, 7)):
                for task, how in _held_before(r.records, tick, agent).items():
                    first = next((rec.tick, e.kind, e.agent) for rec in r.records if rec.tick >= tick
                                 for e in rec.tasks if e.task == task)
                    assert first == (tick, "lost" if how == "picked" else "returned", agent), (policy, seed, task)
                    seen.add(how)
            assert r.lost_tasks == len(kinds(r.records, "lost"))
    assert seen == {"assigned", "picked"}


class _Gones:
    """A sink that keeps every Gone, the stopped agent's last committed route before it, and
    where the others' States of that tick put them."""

    def __init__(self) -> None:
        self.routes, self.gones, self.now = {}, [], {}

    def on_message(self, msg) -> None:
        if isinstance(msg, m.Trajectory):
            self.routes[msg.agent] = msg
        elif isinstance(msg, m.State):
            self.now[msg.sender] = (msg.tick, (msg.x, msg.y))
        elif isinstance(msg, m.Gone):
            others = {p for a, (t, p) in self.now.items() if a != msg.agent and t == msg.tick}
            self.gones.append((msg, self.routes.get(msg.agent), others))

    def on_record(self, record) -> None:
        pass

    def finish(self) -> None:
        pass


def test_a_stopped_robot_blocks_its_cell_and_the_next_cell_of_its_route():
    moving = 0
    for seed in range(41, 46):
        cfg, sink = SimConfig(policy="karma", grid=5, agents=10, ticks=70, seed=seed), _Gones()
        grid = grid_for(cfg)
        simulate(cfg, sink=sink, stops={30: [3], 60: [7]})
        for (gone, route, others), tick in zip(sink.gones, (30, 60)):
            cells = [tuple(c) for c in gone.cells]
            visited, _ = grid.replay(grid.cell(route.x, route.y), route.heading, route.actions)
            path = [grid.xy(c) for c in visited]
            k = min(max(tick - 1 - route.t0, 0), len(path) - 1)  # where its route had it when last seen
            # it stopped before reporting the tick: where it was seen last and where its route took
            # it next are blocked, but a cell another robot has moved onto since (it did move)
            both = list(dict.fromkeys(path[k:k + 2]))
            assert cells == ([c for c in both if c not in others] or both[:1]), (seed, gone)
            moving += len(both) == 2 and both[1] in cells
    assert moving >= 3


def _start_world(tmp_path: Path, cfg: SimConfig, world: str, coord_extra=(), agent_extra=None):
    port = free_port()
    w = World()
    args = config_to_args(cfg)
    js, ev = tmp_path / "run.json", tmp_path / "run.jsonl"
    coord = w.start(command("karma-coordinator") + args + ["--agents", str(cfg.agents), "--world", world,
                                                         "--listen", f"tcp/127.0.0.1:{port}", "--json", str(js),
                                                         "--events", str(ev), *coord_extra])
    wait_for_port(port, coord)
    agents = {}
    for aid in range(1, cfg.agents + 1):
        extra = (agent_extra or {}).get(aid, [])
        # an agent with a fault runs the test-only faulty runtime, every other one the real command
        faulty = any(x in extra for x in ("--mute", "--hang-at", "--slow"))
        program = [sys.executable, "-m", "tests.faulty_agent"] if faulty else command("karma-agent")
        agents[aid] = w.start(program + ["--id", str(aid), "--world", world, "--connect",
                                         f"tcp/127.0.0.1:{port}", "--orphan-timeout", "5", *extra])
    return w, coord, agents, js, ev


def _result(js: Path, ev: Path):
    run = json.loads(js.read_text())["runs"][0]
    records = [json.loads(line)["record"] for line in ev.read_text().splitlines()]
    return run, records


@pytest.mark.processes
def test_an_agent_killed_with_sigkill_around_tick_30(tmp_path):
    cfg = SimConfig(policy="karma", grid=5, agents=10, ticks=100, seed=41)
    # a paced run: a kill lands mostly between ticks, where the coordinator sees it before anyone moves
    w, coord, agents, js, ev = _start_world(tmp_path, cfg, "kill", coord_extra=["--rate", "25"])
    victim = None
    try:
        deadline = time.monotonic() + 60
        while victim is None and time.monotonic() < deadline:
            lines = ev.read_text().splitlines() if ev.exists() else []
            if len(lines) >= 30:
                rec = json.loads(lines[-1])["record"]
                busy = [a for a in rec["agents"] if a[4] != 0 and a[7] > 0]  # status, remaining actions
                if busy:
                    victim = busy[0][0]
                    agents[victim].send_signal(signal.SIGKILL)
                    killed_at = rec["tick"]
            time.sleep(0.005)
        assert victim is not None
        assert coord.wait(timeout=120) == 0
    finally:
        w.stop()
    run, records = _result(js, ev)
    assert run["violations"] == 0
    later = [r for r in records if r["tick"] > killed_at + 3]
    assert later and all(a[0] != victim for r in later for a in r["agents"])
    assert any(e[0] == "delivered" for r in later for e in r["tasks"]), "completions go on after the kill"
    assert any(e[0] in ("returned", "lost", "cancelled") and e[2] == victim for r in records for e in r["tasks"]) \
        or all(e[2] != victim for r in records for e in r["tasks"] if e[0] == "assigned" and r["tick"] > 25)


@pytest.mark.processes
def test_an_agent_that_never_answers_is_an_obstacle_for_the_decision(tmp_path):
    cfg = SimConfig(policy="utilitarian", grid=5, agents=8, ticks=60, seed=7)
    w, coord, agents, js, ev = _start_world(tmp_path, cfg, "mute",
                                            agent_extra={i: ["--bid-timeout", "0.3"] for i in range(1, 9)} |
                                            {4: ["--mute", "--bid-timeout", "0.3"]})
    try:
        assert coord.wait(timeout=180) == 0
    finally:
        w.stop()
    run, records = _result(js, ev)
    assert run["violations"] == 0 and run["Completed Tasks"] > 0
    asked = [n for r in records for n in r["negotiations"] if n[1] == 4]
    assert asked and not any(n[5] for n in asked)  # never an alternative from the silent agent
    assert any(n[5] for r in records for n in r["negotiations"] if n[1] != 4)


@pytest.mark.processes
def test_a_slow_partner_is_waited_for_and_the_run_equals_the_simulator(tmp_path):
    # issue 25, point 8: alive but slow (3 s over each Offer, longer than the old 2 s bid timeout)
    # is a loaded machine, not a dead partner: with the default timeouts nothing departs
    cfg = SimConfig(policy="karma", grid=5, agents=6, ticks=40, seed=42)
    w, coord, agents, js, ev = _start_world(tmp_path, cfg, "slow", agent_extra={3: ["--slow", "3"]})
    try:
        assert coord.wait(timeout=400) == 0
    finally:
        w.stop()
    run, records = _result(js, ev)
    want = simulate(cfg, audit=True)
    assert run["Completed Tasks"] == want.metrics["Completed Tasks"] and run["A* Calls"] == want.metrics["A* Calls"]
    assert records == [json.loads(msgspec.json.encode(r)) for r in want.records]
    assert not any(run["departures"].values()), run["departures"]
    assert run["wire"]["agents"].get("slow partners", 0) >= 1  # it was waited for, at least once
    # the A* searches are each agent's word, and the result says so (issue 25, point 4)
    assert sum(run["self_reported"][str(a)]["A* calls"] for a in range(1, 7)) == run["A* Calls"]


@pytest.mark.processes
def test_a_planner_that_never_finishes_is_stopped_and_the_run_goes_on(tmp_path):
    cfg = SimConfig(policy="karma", grid=5, agents=8, ticks=60, seed=8)
    w, coord, agents, js, ev = _start_world(tmp_path, cfg, "hang", coord_extra=["--turn-timeout", "1"],
                                            agent_extra={5: ["--hang-at", "20"]})
    try:
        assert coord.wait(timeout=180) == 0
    finally:
        w.stop()
    run, records = _result(js, ev)
    assert run["violations"] == 0
    assert any(a[0] == 5 for a in records[10]["agents"])
    assert not any(a[0] == 5 for a in records[-1]["agents"])
    assert any(e[0] == "delivered" for r in records[-20:] for e in r["tasks"])


@pytest.mark.processes
@pytest.mark.parametrize("policy", ["egoistic", "karma"])
def test_the_coordinator_killed_and_restarted_resumes_from_its_journal(tmp_path, policy):
    from tests.test_processes import assert_same

    cfg = SimConfig(policy=policy, grid=5, agents=10, ticks=100, seed=41)
    port = free_port()
    w = World()
    hub_at = f"tcp/127.0.0.1:{port}"
    net = ["--world", "phoenix", "--connect", hub_at]
    journal, js, ev = tmp_path / "journal.jsonl", tmp_path / "run.json", tmp_path / "run.jsonl"
    # one command for both incarnations, as a restart policy would run it: the first starts the
    # run (no journal yet), the second takes it over
    coord_cmd = (command("karma-coordinator") + net + config_to_args(cfg) +
                 ["--agents", str(cfg.agents), "--json", str(js), "--events", str(ev),
                  "--journal", str(journal), "--resume"])
    try:
        wait_for_port(port, w.start(command("karma-hub") + ["--listen", hub_at]))
        first = w.start(coord_cmd)
        for aid in range(1, cfg.agents + 1):
            w.start(command("karma-agent") + ["--id", str(aid), "--mode", "client", "--orphan-timeout", "60"] + net)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and first.poll() is None:
            if journal.exists() and journal.read_bytes().count(b'"type":"entry"') >= 30:
                first.send_signal(signal.SIGKILL)
                break
            time.sleep(0.002)
        assert first.wait(timeout=10) == -signal.SIGKILL, "the coordinator was to be killed mid-run"
        killed_after = journal.read_bytes().count(b'"type":"entry"')
        assert killed_after < cfg.ticks
        second = w.start(coord_cmd)
        assert second.wait(timeout=120) == 0
    finally:
        w.stop()
    run, records = _result(js, ev)
    # nothing delivered is lost, nobody collided: the run is the one the simulator runs
    assert_same(run, records, cfg)
    lines = journal.read_bytes().splitlines()
    assert b'"type":"incarnation"' in lines[killed_after + 1]
    assert len(lines) == 1 + cfg.ticks + 1 + 1 and lines[-1] == b'{"type":"sealed"}'


def _coordinator_error(argv, capsys) -> str:
    from karma_dmapf.coordinator.cli import main
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    return err


def test_journal_options_are_checked_before_anything_starts(tmp_path, capsys):
    from karma_dmapf.coordinator.journal import Header, JournalWriter
    journal = tmp_path / "j.jsonl"
    assert "--resume needs the --journal" in _coordinator_error(["--resume"], capsys)
    w = JournalWriter(str(journal))
    w.write(Header("r1", "alpha", SimConfig().to_dict()))
    w.close()
    assert "unfinished run" in _coordinator_error(["--journal", str(journal)], capsys)
    assert "belongs to world 'alpha'" in _coordinator_error(
        ["--journal", str(journal), "--resume", "--world", "beta"], capsys)
    journal.write_bytes(b"precious data\n")
    assert "line 1" in _coordinator_error(["--journal", str(journal), "--resume"], capsys)
    assert journal.read_bytes() == b"precious data\n", "a file that is not a journal is never overwritten"
