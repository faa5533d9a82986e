"""benchmarks/warehouse.py as a user runs it: a tiny matrix, its per-map defaults, its bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "warehouse.py"


def bench(*args: str) -> subprocess.CompletedProcess:
    """The benchmark script in a fresh interpreter."""
    return subprocess.run([sys.executable, str(BENCH), *args], capture_output=True, text=True, timeout=300)


def test_a_tiny_run_prints_its_row_with_the_maps_own_settings():
    proc = bench("--maps", "warehouse-10-20-10-2-1", "--agents", "6", "--ticks", "3", "--policies", "karma",
                 "--no-lifelong")
    assert proc.returncode == 0, proc.stderr
    head, _, row = proc.stdout.splitlines()[:3]
    # no flag given: the map's profile's settings, said in the header
    assert "settings from profile warehouse-10-20-10-2-1:" in head
    assert "right_of_way=50" in head and "shelf_cap=400" in head and "lanes=one-way" in head
    cells = row.split()
    assert cells[:3] == ["warehouse-10-20-10-2-1", "6", "karma"] and "failed" not in row
    # stuck, stuck at the end, violations; the robots that worked
    assert cells[6:8] == ["0", "0"] and cells[9] == "0" and 0 <= int(cells[11]) <= 6


def test_bad_settings_exit_2_with_one_line():
    for args in (("--shelf-cap", "-3"), ("--shelf-cap", "many"), ("--right-of-way", "x"), ("--maps", "nowhere")):
        proc = bench(*args, "--no-lifelong")
        assert proc.returncode == 2 and proc.stdout == "", args
        assert proc.stderr.strip().splitlines()[-1].startswith("warehouse.py: error:"), args
