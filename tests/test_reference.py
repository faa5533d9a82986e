"""Exact reproduction: the reference mode matches every row of the authors' v2-final runs.

Data: reference/v2_benchmark_T100.jsonl (runs of the authors' corrected code, see
reference/README.md). A* calls, completed tasks, every metric to the last digit, the final
Karma balances and the negotiation-case counts must all be equal.
"""

from __future__ import annotations

import pytest

from karma_dmapf.sim.reference import config_of, describe, differences, load
from karma_dmapf.sim.run import simulate

ROWS = load()


@pytest.mark.parametrize("row", ROWS, ids=[describe(r).replace(" ", "_") for r in ROWS])
def test_reference_row_is_reproduced_digit_for_digit(row):
    result = simulate(config_of(row))
    assert differences(row, result.row()) == []
    assert result.violations == []


def test_the_file_holds_every_policy_and_both_loops():
    assert len(ROWS) == 55
    assert {r["loop"] for r in ROWS} == {"benchmark", "delay"}


ROWS_15 = load("v2_benchmark_15x15_T100.jsonl")


@pytest.mark.heavy
@pytest.mark.parametrize("row", ROWS_15, ids=[describe(r).replace(" ", "_") for r in ROWS_15])
def test_reference_row_on_15x15_is_reproduced_digit_for_digit(row):
    # for the benchmark run (pytest -m heavy): the largest scenario, 80 agents, every policy
    result = simulate(config_of(row))
    assert differences(row, result.row()) == []
    assert result.violations == []
