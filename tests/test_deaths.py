"""One robot's death stays one robot's death (issue 25, point 5): real processes through a hub,
a random agent killed with SIGKILL at a random moment, give the simulator's run with that agent
stopped where the coordinator says it took it out (the result's ``stopped``), event record for
event record; and no honest agent is faulted for another's death."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "deaths.py"

pytestmark = pytest.mark.processes


@pytest.mark.parametrize("seed", [11, 12])
def test_a_random_agent_killed_at_a_random_moment_gives_the_simulators_run(seed, tmp_path):
    proc = subprocess.run([sys.executable, str(BENCH), "--triples", "2", "--seed", str(seed), "--ticks", "50",
                           "--keep", str(tmp_path)], capture_output=True, text=True, timeout=400)
    rows = proc.stdout.splitlines()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert rows[-1].startswith("2 of 2 runs equal the simulator"), proc.stdout
    # every kill was taken out where the result says: one agent each, and nobody else
    assert all(len(r.split()[4].split(",")) == 1 for r in rows[1:-1]), proc.stdout


def test_bad_options_are_one_line_and_exit_2():
    proc = subprocess.run([sys.executable, str(BENCH), "--case", "1:99:5"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and "--case '1:99:5'" in proc.stderr, proc.stderr
