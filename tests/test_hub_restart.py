"""The hub may restart (issue 25, point 6): processes reconnect to a hub killed with SIGKILL and
started again on its port, publish again what it may have lost, and the run equals the simulator's;
a hub that stays away past the join timeout ends the run, and the result says so."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

from deaths import run_with_kill  # noqa: E402

from karma_dmapf.engine.config import SimConfig  # noqa: E402

BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "deaths.py"

pytestmark = pytest.mark.processes


@pytest.mark.parametrize("secure", [False, True], ids=["open", "secured"])
def test_a_hub_killed_and_restarted_mid_run_changes_nothing(secure, tmp_path):
    proc = subprocess.run([sys.executable, str(BENCH), "--hub-restart", "1", "--triples", "2", "--seed", "21",
                           "--ticks", "50", "--keep", str(tmp_path)] + (["--secure"] if secure else []),
                          capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.splitlines()[-1].startswith("2 of 2 runs equal the simulator"), proc.stdout
    # the hub really went: every process saw it go and come back
    coordinator = (tmp_path / "death0.coordinator.log").read_text()
    assert "the hub is out of reach" in coordinator and "the hub is back" in coordinator


def test_a_hub_that_stays_away_ends_the_run_and_the_result_says_so(tmp_path):
    cfg = SimConfig(policy="karma", grid=5, agents=6, ticks=200, seed=3)
    run, records, problem = run_with_kill(cfg, 0, 20, 0.0, tmp_path, "away", timeout=120, hub_down=None,
                                          coordinator_args=("--join-timeout", "3"))
    assert problem == "the coordinator exited with 1"
    assert run is not None and 20 <= len(records) < 200
    (why,) = [k for k, n in run["departures"].items() if k.startswith("hub away for good") and n]
    assert run["violations"] == 0 and int(why.rsplit(" ", 1)[1]) in (len(records), len(records) + 1)
    log = (tmp_path / "away.coordinator.log").read_text()
    assert "the hub stayed out of reach for 3 s" in log and "the result so far is written" in log
