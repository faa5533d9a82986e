"""karma-sim: results, files, and one-line errors with exit code 2 for bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.sim.cli import main
from karma_dmapf.sim.run import simulate

ROOT = Path(__file__).resolve().parent.parent


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "karma_dmapf.sim.cli", *args], cwd=ROOT, capture_output=True,
                          text=True)


def test_json_output_equals_direct_simulator_calls(tmp_path):
    out = tmp_path / "r.json"
    events = tmp_path / "e.jsonl"
    rc = main(["--grid", "5", "--agents", "10", "--ticks", "40", "--policy", "karma,egoistic",
               "--seeds", "41-42", "--jobs", "1", "--json", str(out), "--events", str(events), "--quiet"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert [(r["config"]["policy"], r["config"]["seed"]) for r in doc["runs"]] == [
        ("karma", 41), ("karma", 42), ("egoistic", 41), ("egoistic", 42)]
    direct = simulate(SimConfig(policy="egoistic", grid=5, agents=10, ticks=40, seed=42)).row()
    got = doc["runs"][3]
    assert {k: got[k] for k in direct} == json.loads(json.dumps(direct))
    assert doc["summary"]["karma"]["Completed Tasks"]["n"] == 2
    lines = events.read_text().splitlines()
    assert len(lines) == 4 * 40
    first = json.loads(lines[0])
    assert first["policy"] == "karma" and first["record"]["tick"] == 1


def test_table_is_printed(capsys):
    assert main(["--grid", "5", "--agents", "4", "--ticks", "20", "--policy", "all", "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    for p in ("token_passing", "egoistic", "utilitarian", "karma", "trip_karma"):
        assert p in out


def test_scenario_file(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('policies = ["utilitarian"]\nseeds = [3]\ngrid = 5\nagents = 6\nticks = 30\n')
    out = tmp_path / "r.json"
    assert main(["--scenario", str(f), "--json", str(out), "--quiet", "--jobs", "1"]) == 0
    run = json.loads(out.read_text())["runs"][0]
    assert run["config"]["agents"] == 6 and run["config"]["policy"] == "utilitarian"


@pytest.mark.parametrize("args, message", [
    (["--grid", "x"], "invalid int value"),
    (["--policy", "foo"], "unknown policy"),
    (["--seeds", "9-3"], "bad seed list"),
    (["--agents", "0"], "agents must be at least 1"),
    (["--agents", "100", "--grid", "5"], "do not fit"),
    (["--tau", "nan"], "finite"),
    (["--ticks", "-1"], "must not be negative"),
    (["--jobs", "0"], "--jobs"),
    (["--scenario", "/no/such/file.toml"], "cannot read"),
    (["--json", "/no/such/dir/out.json"], "cannot write"),
    (["--bogus"], "unrecognized"),
])
def test_bad_arguments_get_one_line_and_exit_2(args, message):
    proc = cli(*args)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and message in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("text, message", [
    ("grid = ", "not valid TOML"),
    ('grid = "a"', "grid must be an integer"),
    ("colour = 3", "unknown key"),
    ('policies = ["nope"]', "unknown policy"),
    ("seeds = [true]", "seeds must"),
    ("alpha = 3", "alpha"),
])
def test_bad_scenario_files(tmp_path, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    proc = cli("--scenario", str(f))
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr


def test_checking_an_output_path_never_creates_it(tmp_path, monkeypatch):
    """The check that a result can be written leaves nothing at the path, not even for a moment
    (a watcher of a journal saw it appear, vanish and come back)."""
    import os

    from karma_dmapf.cli import files
    from karma_dmapf.cli.files import InputFileError, check_writable

    made, real_os_open, real_open = [], os.open, open
    monkeypatch.setattr(files.os, "open", lambda p, *a, **k: made.append(os.fspath(p)) or real_os_open(p, *a, **k))
    monkeypatch.setattr(files, "open", lambda p, *a, **k: made.append(os.fspath(p)) or real_open(p, *a, **k),
                        raising=False)
    target = tmp_path / "journal.jsonl"
    check_writable(target, "the journal")
    assert str(target) not in made and list(tmp_path.iterdir()) == []
    target.write_text("kept\n")
    check_writable(target, "the journal")
    assert target.read_text() == "kept\n"
    with pytest.raises(InputFileError, match="cannot write the journal /no/such/dir/j.jsonl"):
        check_writable("/no/such/dir/j.jsonl", "the journal")
