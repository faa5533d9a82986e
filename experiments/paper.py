"""The paper's published values (reference/paper_v1, the original "v1" code), for comparison."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

from karma_dmapf.engine.policies import POLICIES

ROOT = Path(__file__).resolve().parent.parent / "reference" / "paper_v1"

#: v1 controller names of this project's policies (the registry's ``paper_name``). The paper's
#: "Karma" is the trip-reset variant with τ = 0.5 and initial balance 0; the corrected model's
#: Karma never resets.
V1_NAMES = {name: p.paper_name for name, p in POLICIES.items() if p.paper_name is not None}
#: Steps per run behind each efficiency file (MODEL.md §15: 5x5 at T = 400).
EFFICIENCY_TICKS = {5: 400, 10: 100, 15: 100}


@cache
def efficiency(grid: int, policy: str) -> dict[int, dict[str, float]]:
    """Mean of every metric per agent count, for one grid and policy ({} if not published)."""
    path = ROOT / "analysis_1" / f"summary_{V1_NAMES.get(policy)}_{grid}.json"
    if policy not in V1_NAMES or not path.exists():
        return {}
    data = json.loads(path.read_text())[str(grid)][V1_NAMES[policy]]
    return {int(n): {m: v[0] for m, v in metrics.items()} for n, metrics in data.items() if n != "raw_data"}


@cache
def times(kind: str, policy: str, grid: int, agents: int) -> tuple[float, ...]:
    """Published per-task times ('task' or 'service') of one scenario (empty if none)."""
    path = ROOT / "analysis_2" / f"all_{kind}_times_{V1_NAMES.get(policy)}_{grid}_{agents}.txt"
    if policy not in V1_NAMES or not path.exists():
        return ()
    return tuple(float(x) for x in path.read_text().split())


@cache
def tau_sweep(grid: int, agents: int, policy: str) -> dict[float, float]:
    """Published mean service-time increase (%) per τ ({} if not published)."""
    path = ROOT / "analysis_3" / f"summary_grid{grid}_agents{agents}_T100.json"
    if not path.exists():
        return {}
    rows = json.loads(path.read_text())["summary"]
    return {r["karma_influence"]: r["mean"] for r in rows
            if r["controller"] == V1_NAMES.get(policy) and r["metric"] == "Avg Service Time Increase (%) (all agents)"}
