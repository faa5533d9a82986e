"""Same configuration, same run: twice, across processes, under other hash seeds, over the wire."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.sim.conformance import differences
from karma_dmapf.sim.run import simulate

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("policy", ["token_passing", "egoistic", "utilitarian", "karma", "trip_karma"])
@pytest.mark.parametrize("streams", ["keyed", "reference"])
def test_two_runs_are_identical(policy, streams):
    cfg = SimConfig(policy=policy, grid=5, agents=10, ticks=60, seed=7, streams=streams)
    assert differences(simulate(cfg), simulate(cfg)) == []


def test_the_wire_codec_changes_nothing():
    cfg = SimConfig(policy="karma", grid=5, agents=10, ticks=60, seed=3)
    assert differences(simulate(cfg), simulate(cfg, wire=True)) == []


def _in_subprocess(hashseed: str) -> dict:
    code = ("import json; from karma_dmapf.engine.config import SimConfig; "
            "from karma_dmapf.sim.run import simulate; "
            "r = simulate(SimConfig(policy='utilitarian', grid=5, agents=10, ticks=60, seed=11)); "
            "print(json.dumps(r.row()))")
    env = dict(os.environ, PYTHONHASHSEED=hashseed)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout)


def test_identical_across_processes_and_hash_seeds():
    rows = [_in_subprocess(h) for h in ("0", "1", "12345")]
    assert rows[0] == rows[1] == rows[2]
    here = simulate(SimConfig(policy="utilitarian", grid=5, agents=10, ticks=60, seed=11)).row()
    assert json.loads(json.dumps(here)) == rows[0]


def test_different_seeds_give_different_runs():
    a = simulate(SimConfig(policy="karma", grid=5, agents=10, ticks=60, seed=1))
    b = simulate(SimConfig(policy="karma", grid=5, agents=10, ticks=60, seed=2))
    assert differences(a, b) != []
