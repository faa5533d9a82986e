"""Rerun recordings, read back with Rerun's own reader: what the sink logged is the run."""

from __future__ import annotations

import pytest

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from karma_dmapf.cli.options import config_to_args  # noqa: E402
from karma_dmapf.engine.config import SimConfig  # noqa: E402
from karma_dmapf.engine.grid import grid_of  # noqa: E402
from karma_dmapf.engine.maps import resolve  # noqa: E402
from karma_dmapf.sim.cli import main as sim_main  # noqa: E402
from karma_dmapf.sim.run import simulate  # noqa: E402
from karma_dmapf.viz.sink import RerunSink, open_recording  # noqa: E402


def rows(path, entity: str, column: str) -> dict[int, list]:
    """tick -> values of one component of one entity."""
    out: dict[int, list] = {}
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if column not in names:
            continue
        ticks = batch.column(names.index("tick")).to_pylist() if "tick" in names else [None] * batch.num_rows
        for t, v in zip(ticks, batch.column(names.index(column)).to_pylist()):
            out.setdefault(t, []).append(v)
    return out


def entities(path) -> set[str]:
    return {chunk.entity_path for chunk in RrdReader(str(path)).stream()}


def poses(path, size: int) -> dict[int, list[tuple[int, int]]]:
    out = {}
    for t, vals in rows(path, "/world/agents", "Boxes2D:centers").items():
        (pts,) = vals
        out[t] = [(round(x - 0.5), round(size - 0.5 - y)) for x, y in pts]
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "karma.rrd"
    cfg = SimConfig(policy="karma", grid=5, agents=10, ticks=60, seed=41)
    result = simulate(cfg, sink=RerunSink(open_recording("test", record=str(path))))
    return path, cfg, result


def test_the_recording_has_every_part_of_the_view(recorded):
    path, cfg, _ = recorded
    have = entities(path)
    for e in ("/world/floor", "/world/floor/cells", "/world/agents", "/world/agents/heading",
              "/world/agents/body", "/world/paths",
              "/world/tasks/pickups", "/world/tasks/deliveries", "/world/tasks/links", "/world/negotiations",
              "/world/violations", "/events/negotiations", "/metrics/tasks/completed",
              "/metrics/delay/std_cumulative_delay",
              "/karma/balance/1", "/karma/balance/10"):
        assert e in have, e


def test_one_pose_per_agent_per_tick_equal_to_the_simulator(recorded):
    path, cfg, result = recorded
    got = poses(path, cfg.size)
    assert sorted(got) == list(range(1, cfg.ticks + 1))
    for rec in result.records:
        assert got[rec.tick] == [(a.x, a.y) for a in rec.agents]


def test_negotiation_events_and_balances_match_the_run(recorded):
    path, cfg, result = recorded
    texts = rows(path, "/events/negotiations", "TextLog:text")
    logged = sum(len(v) for v in texts.values())
    assert logged == sum(len(rec.negotiations) for rec in result.records) > 0
    for aid in (1, 5, 10):
        series = rows(path, f"/karma/balance/{aid}", "Scalars:scalars")
        last = series[max(series)][0]
        assert last == [result.karma_balances[aid - 1]]


def test_karma_sim_record_option(tmp_path, capsys):
    out = tmp_path / "one.rrd"
    assert sim_main(["--grid", "5", "--agents", "4", "--ticks", "20", "--policy", "utilitarian", "--seeds", "3",
                     "--record", str(out), "--quiet", "--jobs", "1"]) == 0
    assert "/world/agents" in entities(out)
    folder = tmp_path / "many"
    assert sim_main(["--grid", "5", "--agents", "4", "--ticks", "20", "--policy", "karma,egoistic", "--seeds", "3",
                     "--record", str(folder), "--quiet", "--jobs", "1"]) == 0
    assert sorted(p.name for p in folder.iterdir()) == ["egoistic-seed3.rrd", "karma-seed3.rrd"]
    with pytest.raises(SystemExit) as exc:
        sim_main(["--grid", "5", "--agents", "4", "--ticks", "20", "--policy", "karma,egoistic",
                  "--record", str(tmp_path / "x.rrd")])
    assert exc.value.code == 2


@pytest.mark.processes
def test_karma_viz_from_processes_equals_karma_sim(tmp_path):
    import subprocess
    import sys

    from karma_dmapf.coordinator.demo import World, command, free_port, wait_for_port

    cfg = SimConfig(policy="utilitarian", grid=5, agents=8, ticks=50, seed=12)
    sim_rrd = tmp_path / "sim.rrd"
    simulate(cfg, sink=RerunSink(open_recording("sim", record=str(sim_rrd))))
    port = free_port()
    viz_rrd = tmp_path / "viz.rrd"
    w = World()
    net = ["--world", "v", "--connect", f"tcp/127.0.0.1:{port}"]
    try:
        wait_for_port(port, w.start(command("karma-hub") + ["--listen", f"tcp/127.0.0.1:{port}"]))
        viewer = w.start([str(__import__("pathlib").Path(sys.executable).parent / "karma-viz"), "--record",
                          str(viz_rrd), "--mode", "client"] + net)
        args = config_to_args(cfg)
        coord = w.start(command("karma-coordinator") + args + ["--agents", str(cfg.agents)] + net)
        for aid in range(1, cfg.agents + 1):
            w.start(command("karma-agent") + ["--id", str(aid), "--mode", "client"] + net)
        assert coord.wait(timeout=120) == 0
        assert viewer.wait(timeout=30) == 0
    except subprocess.TimeoutExpired:
        raise AssertionError("the world or its viewer did not finish") from None
    finally:
        w.stop()
    assert poses(viz_rrd, cfg.size) == poses(sim_rrd, cfg.size)


def test_a_map_is_drawn_once_and_every_robot_of_a_large_fleet_is_one_instance(tmp_path):
    path = tmp_path / "kiva.rrd"
    cfg = SimConfig(policy="token_passing", map="kiva", agents=300, ticks=5, seed=2)
    result = simulate(cfg, sink=RerunSink(open_recording("test", record=str(path))))
    have = entities(path)
    assert {"/world/floor", "/world/stations/pickups", "/world/stations/deliveries"} <= have
    # shelves, stations and the floor are static (logged once, no tick); robots are one entity
    # with one box per robot per tick, not one entity per robot
    static = rows(path, "/world/stations/pickups", "Boxes2D:centers")
    assert list(static) == [None] and len(static[None][0]) == 480
    assert not any(e.startswith("/world/agents/") and e[len("/world/agents/"):].isdigit() for e in have)
    got = poses(path, 33)
    assert len(got) == cfg.ticks and all(len(p) == 300 for p in got.values())
    last = {(a.x, a.y) for a in result.records[-1].agents}
    assert set(got[cfg.ticks]) == last


def test_one_way_lanes_are_drawn_once_as_arrows_along_them(tmp_path):
    path = tmp_path / "lanes.rrd"
    cfg = SimConfig(policy="karma", map="warehouse-10-20-10-2-1", agents=20, ticks=2, seed=2, lanes="one-way")
    simulate(cfg, sink=RerunSink(open_recording("test", record=str(path))))
    grid, two_way = grid_of(resolve(cfg.map), "rotate", "one-way"), grid_of(resolve(cfg.map))
    one_way = sum(1 for c in range(grid.cells) for d in range(4)
                  if grid.fwd[c * 4 + d] < 0 <= two_way.fwd[c * 4 + d])  # each forbidden move: one arrow back
    drawn = rows(path, "/world/lanes", "Arrows2D:vectors")
    assert list(drawn) == [None] and len(drawn[None][0]) == one_way > 2000
    plain = tmp_path / "plain.rrd"
    simulate(SimConfig(policy="karma", map=cfg.map, agents=20, ticks=2, seed=2, lanes="two-way"),
             sink=RerunSink(open_recording("test", record=str(plain))))
    assert "/world/lanes" not in entities(plain)


def test_the_claims_of_the_right_of_way_are_drawn_in_the_tick_they_hold(tmp_path):
    from dataclasses import replace

    from karma_dmapf.protocol import messages as m
    from tests.test_right_of_way import CFG

    path = tmp_path / "claims.rrd"
    sink = RerunSink(open_recording("test", record=str(path)))
    sent: dict[int, int] = {}
    seen = sink.on_message

    def spy(msg):
        if type(msg) is m.Tick:
            sent[msg.tick] = sum(len(c.cells) for c in msg.claims)
        seen(msg)

    sink.on_message = spy
    simulate(CFG, sink=sink)
    drawn = {t: len(v[0] or []) for t, v in rows(path, "/world/claims", "Points2D:positions").items()}
    assert sum(sent.values()) > 0
    assert drawn == {t: n for t, n in sent.items() if t <= CFG.ticks}
    plain = tmp_path / "plain.rrd"
    simulate(replace(CFG, right_of_way=0), sink=RerunSink(open_recording("test", record=str(plain))))
    assert "/world/claims" not in entities(plain)
