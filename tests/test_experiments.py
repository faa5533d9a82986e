"""Experiments end to end: data, figures and report; caching and resume; validation."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.experiments.cli import main
from karma_dmapf.experiments.spec import ExperimentError, load, parse
from karma_dmapf.sim.run import simulate

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data"


def test_tiny_efficiency_end_to_end_equals_direct_simulator_calls(tmp_path):
    assert main(["run", str(DATA / "tiny_efficiency.toml"), "--out", str(tmp_path), "--jobs", "1"]) == 0
    runs = [json.loads(line) for line in (tmp_path / "runs.jsonl").read_text().splitlines()]
    assert len(runs) == 2 * 2 * 2  # policies x agent counts x seeds
    for rec in runs:
        direct = simulate(SimConfig(**rec["config"]))
        assert rec["metrics"] == json.loads(json.dumps(direct.metrics))
    for name in ("efficiency.png", "efficiency.pdf"):
        assert (tmp_path / "figures" / name).stat().st_size > 1000
    report = (tmp_path / "report.md").read_text()
    assert "figures/efficiency.png" in report and "| agents |" in report
    karma4 = [r for r in runs if r["config"]["policy"] == "karma" and r["config"]["agents"] == 4]
    mean = sum(r["metrics"]["Completed Tasks"] for r in karma4) / 2
    assert f"{mean:.1f}" in report


def test_an_interrupted_sweep_resumes_where_it_stopped(tmp_path):
    args = ["run", str(DATA / "tiny_efficiency.toml"), "--out", str(tmp_path), "--jobs", "1"]
    assert main(args) == 0
    path = tmp_path / "runs.jsonl"
    lines = path.read_text().splitlines()
    # lose the last two runs, and leave a torn line as a killed process would
    path.write_text("\n".join(lines[:-2]) + "\n" + lines[-2][: len(lines[-2]) // 2])
    assert main(args) == 0
    keys = []
    for x in path.read_text().splitlines():
        try:
            keys.append(json.loads(x)["key"])
        except json.JSONDecodeError:
            pass  # the torn line stays behind, ignored
    assert sorted(keys) == sorted(json.loads(x)["key"] for x in lines)
    before = path.read_text()
    assert main(args) == 0  # nothing left to do: nothing is run again
    assert path.read_text() == before


@pytest.mark.parametrize("name, figure", [("tiny_distribution", "distribution"), ("tiny_tau", "tau"),
                                          ("tiny_fairness", "fairness"), ("tiny_throughput", "throughput")])
def test_every_kind_writes_its_figures_and_report(tmp_path, name, figure):
    assert main(["run", str(DATA / f"{name}.toml"), "--out", str(tmp_path), "--jobs", "1"]) == 0
    assert (tmp_path / "figures" / f"{figure}.png").exists() and (tmp_path / "figures" / f"{figure}.pdf").exists()
    text = (tmp_path / "report.md").read_text()
    assert "Safety violations: 0" in text
    if figure == "fairness":
        assert "÷ utilitarian" in text and "1.00 [1.00, 1.00]" in text  # utilitarian against itself
        assert (tmp_path / "figures" / "fairness_pareto.png").exists()
        # tuning and checking apart, each against utilitarian on its own seeds
        assert "## Tuning: seeds 41–42" in text and "## Checking, on seeds tuning never saw: seeds 1001–1002" in text
        assert "picks **" in text and ("seeds 1001–1002: spread" in text or "has not been run on the checking" in text)
    if figure == "throughput":  # both maps, the one beside the file read from there
        runs = [json.loads(line) for line in (tmp_path / "runs.jsonl").read_text().splitlines()]
        assert {r["label"] for r in runs} == {"kiva", "a map file beside the experiment, lifelong"}
        assert "## kiva (T = 20, tasks per tick)" in text and "goals per tick" in text
        assert all(r["throughput"] == r["metrics"]["Completed Tasks"] / 20 for r in runs)


def _row(world, policy, spread, delay, seeds="41–80", **cfg):
    return {"world": world, "policy": policy, "seeds": seeds, "config": {"tau": 0.15, **cfg},
            "ratio Std Cumulative Delay (per agent)": (spread, spread, spread),
            "ratio Avg Task Delay (all agents)": (delay, delay, delay)}


def test_tuning_picks_the_fairest_mechanism_within_the_delay_goal_on_every_world():
    from karma_dmapf.experiments.report import choose, mechanism

    rows = [_row("a", "utilitarian", 1, 1), _row("b", "utilitarian", 1, 1),
            _row("a", "karma", 0.4, 1.05, tau=0.3), _row("b", "karma", 0.5, 1.01, tau=0.3),  # too costly on a
            _row("a", "karma", 0.6, 1.01, tau=0.1), _row("b", "karma", 0.7, 1.0, tau=0.1),
            _row("a", "karma", 0.55, 1.0, tau=0.2), _row("b", "karma", 0.8, 1.0, tau=0.2),  # worse on b
            _row("a", "karma", 0.1, 1.0, tau=0.5, seeds="1001–1040")]  # checking seeds never choose
    assert choose(rows, "41–80") == mechanism(rows[4])
    costly = [r for r in rows if r["config"]["tau"] == 0.3]
    assert choose(costly, "41–80") == mechanism(costly[0])  # none within the goal: the cheapest


def test_the_shipped_analyses_are_valid():
    names = {p.stem for p in (ROOT / "analyses").glob("*.toml")}
    assert {"efficiency", "distribution", "tau", "fairness", "warehouse"} <= names
    eff = load(ROOT / "analyses" / "efficiency.toml")
    assert len(eff.runs) == 4 * 10 * 4 * 10
    tau = load(ROOT / "analyses" / "tau.toml")
    # policies without Karma are run once, not once per τ
    assert len(tau.runs) == 2 * 20 * (3 + 11)
    wh = load(ROOT / "analyses" / "warehouse.toml")
    assert wh.runs and all(r.config.make_way and r.config.strict_swaps for r in wh.runs)
    moving_ai = {(r.config.lanes, r.config.planning_horizon, r.config.shelf_cap, r.config.right_of_way)
                 for r in wh.runs if r.config.map == "warehouse-10-20-10-2-1"}
    assert moving_ai == {("one-way", 10, 400, 50)}


@pytest.mark.parametrize("data, message", [
    ({"name": "x", "kind": "nope", "scenario": [{"grid": 5}]}, "kind must be"),
    ({"name": "x y", "kind": "tau", "scenario": [{"grid": 5}]}, "name must be"),
    ({"name": "x", "kind": "tau"}, "at least one [[scenario]]"),
    ({"name": "x", "kind": "tau", "scenario": [{"grid": 5, "colour": 1}]}, "unknown setting"),
    ({"name": "x", "kind": "tau", "scenario": [{"grid": [5, "a"]}]}, "grid must be an integer"),
    ({"name": "x", "kind": "tau", "policies": ["zz"], "scenario": [{"grid": 5}]}, "unknown policy"),
    ({"name": "x", "kind": "tau", "scenario": [{"agents": []}]}, "empty"),
    ({"name": "x", "kind": "tau", "extra": 1, "scenario": [{"grid": 5}]}, "unknown key"),
])
def test_bad_experiment_definitions_are_rejected_clearly(data, message):
    with pytest.raises(ExperimentError, match=message.replace("[", r"\[").replace("]", r"\]")):
        parse(data)


def test_cli_errors_exit_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = ")
    for args in (["run", str(bad)], ["run", "/no/such.toml"], ["run", str(DATA / "tiny_tau.toml"), "--jobs", "0"]):
        proc = subprocess.run([sys.executable, "-m", "karma_dmapf.experiments.cli", *args], cwd=ROOT,
                              capture_output=True, text=True)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
