"""The reference runs of the authors' corrected code, and how to compare a run with one.

Data: ``reference/v2_benchmark_T100.jsonl`` and ``reference/v2_benchmark_15x15_T100.jsonl``
(copied from the project's shared reference set: runs of the authors' v2-final code).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.metrics import METRIC_KEYS
from karma_dmapf.engine.policies import POLICIES

ROOT = Path(__file__).resolve().parent.parent / "reference"
FILES = ("v2_benchmark_T100.jsonl", "v2_benchmark_15x15_T100.jsonl")
_POLICY_OF = {p.reference_name: name for name, p in POLICIES.items()}


def load(name: str = FILES[0]) -> list[dict]:
    """Rows of one reference file."""
    with open(ROOT / name, encoding="utf-8") as fh:
        return [json.loads(line) for line in fh if line.strip()]


def config_of(row: dict) -> SimConfig:
    """The simulator configuration that reproduces a reference row (reference streams)."""
    return SimConfig(policy=_POLICY_OF[row["controller"]], grid=row["grid"], agents=row["agents"],
                     ticks=row["T"], seed=row["seed"], tau=row["tau"],
                     initial_karma=row["initial_karma"], loop=row["loop"], streams="reference")


def differences(row: dict, produced: dict) -> list[str]:
    """Every field where a produced run row differs from the reference row (empty: identical)."""
    out = []
    for key in METRIC_KEYS:
        a, b = row[key], produced[key]
        same = (math.isnan(a) and math.isnan(b)) if isinstance(a, float) and math.isnan(a) else a == b
        if not same:
            out.append(f"{key}: reference {a!r}, produced {b!r}")
    if row["astar_calls"] != produced["astar_calls"]:
        out.append(f"astar_calls: reference {row['astar_calls']}, produced {produced['astar_calls']}")
    if list(row["karma_balances"]) != list(produced["karma_balances"]):
        out.append(f"karma_balances: reference {row['karma_balances']}, produced {produced['karma_balances']}")
    if dict(row["negotiation_cases"]) != dict(produced["negotiation_cases"]):
        out.append(f"negotiation_cases: reference {row['negotiation_cases']}, "
                   f"produced {produced['negotiation_cases']}")
    return out


def describe(row: dict) -> str:
    """Short name of a reference row."""
    grid = f"{row['grid']}x{row['grid']}/{row['agents']}"
    return f"{row['controller']} {grid} {row['loop']} T={row['T']} seed {row['seed']}"
