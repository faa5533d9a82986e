"""Robots stopped for good, on the command line and in scenario files (issue 25, point 5): what a
killed process does to a run, run in the simulator, and listed back in the result as ``stopped``."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.sim.run import simulate
from karma_dmapf.sim.scenario import ScenarioError, load_scenario, parse_stops

CFG = SimConfig(policy="karma", grid=5, agents=10, ticks=60, seed=42)


def karma_sim(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "karma_dmapf.sim.cli", *args], capture_output=True, text=True,
                          timeout=120)


def test_karma_sim_stop_runs_the_simulators_stops_and_lists_them(tmp_path):
    out = tmp_path / "r.json"
    proc = karma_sim("--grid", "5", "--agents", "10", "--ticks", "60", "--seeds", "42", "--policy", "karma",
                     "--stop", "29:2,40:7", "--json", str(out), "--jobs", "1")
    assert proc.returncode == 0, proc.stderr
    (run,) = json.loads(out.read_text())["runs"]
    want = simulate(CFG, stops={29: [2], 40: [7]})
    assert run["stopped"] == [[2, 29], [7, 40]] == want.stopped
    assert run["Completed Tasks"] == want.metrics["Completed Tasks"] and run["violations"] == 0
    assert simulate(CFG).stopped == []


def test_stops_in_a_scenario_file():
    data, _, _ = load_scenario('grid = 5\nagents = 10\nticks = 60\nstops = [[29, 2]]\n')
    assert data.pop("stops") == {29: [2]}
    assert parse_stops("29:2, 30:3,30:4") == {29: [2], 30: [3, 4]}
    # a process that died within a tick, after its message numbered 118, as a result names it
    assert parse_stops("56:7:118,29:2") == {56: [(7, 118)], 29: [2]}
    assert parse_stops([[56, 7, 118]]) == {56: [(7, 118)]}


def test_a_stop_within_a_tick_silences_the_agent_after_its_message():
    # the simulator's agent 2 dies once it has sent its message numbered 60: it sends nothing more,
    # and the coordinator stops it where the tick needs it, naming that message in ``stopped``
    r = simulate(CFG, stops={1: [(2, 60)]}, audit=True)
    (entry,) = r.stopped
    assert entry[0] == 2 and entry[1] > 1 and r.violations == [] and r.faults == []
    if len(entry) == 3:
        assert entry[2] == 60
    # replaying the result's own entry gives the same run
    again = simulate(CFG, stops={entry[1]: [entry[0] if len(entry) == 2 else (entry[0], entry[2])]}, audit=True)
    assert again.metrics == r.metrics and again.records == r.records


@pytest.mark.parametrize("spec, msg", [
    ("x", "bad stop 'x'"), ("0:1", "each at least 1"), ("3:2,4:2", "agent 2 is stopped twice"),
    ("3:2:0", "each at least 1"), ("3:2:1:1", "bad stop '3:2:1:1'"),
    ("61:1", "after the run's last tick 60"), ("5:11", "the run has 10 agents"),
])
def test_a_bad_stop_is_one_line_and_exit_2(spec, msg):
    proc = karma_sim("--grid", "5", "--agents", "10", "--ticks", "60", "--stop", spec)
    assert proc.returncode == 2 and msg in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    with pytest.raises(ScenarioError, match=msg.replace("(", r"\(")):
        load_scenario(f'grid = 5\nagents = 10\nticks = 60\nstops = "{spec}"\n')
