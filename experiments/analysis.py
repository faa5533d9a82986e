"""Aggregates of an experiment's run records: the numbers behind every table and figure."""

from __future__ import annotations

import warnings
from collections import defaultdict

import numpy as np

from karma_dmapf.engine.policies import POLICIES

POLICY_ORDER = tuple(POLICIES)
FAIR_METRICS = ("Std Cumulative Delay (per agent)", "Gini Cumulative Delay (per agent)")


def stat(values) -> dict[str, float]:
    """Mean, population std, median, quartiles and count of a list (NaN-safe)."""
    a = np.array([v for v in values if v == v], dtype=float)
    if len(a) == 0:
        return {"mean": float("nan"), "std": float("nan"), "median": float("nan"),
                "q1": float("nan"), "q3": float("nan"), "n": 0}
    return {"mean": float(a.mean()), "std": float(a.std()), "median": float(np.median(a)),
            "q1": float(np.percentile(a, 25)), "q3": float(np.percentile(a, 75)), "n": int(len(a))}


def by(records: list[dict], *keys) -> dict[tuple, list[dict]]:
    """Group records by config fields (or 'label'), in first-seen order."""
    out: dict[tuple, list[dict]] = defaultdict(list)
    for r in records:
        out[tuple(r["label"] if k == "label" else r["config"][k] for k in keys)].append(r)
    return dict(out)


def ordered(policies) -> list[str]:
    """Policies in the paper's order."""
    return sorted(set(policies), key=lambda p: POLICY_ORDER.index(p) if p in POLICY_ORDER else 99)


def _ratio(x, y, axis=-1):
    return np.mean(x, axis=axis) / np.mean(y, axis=axis)


def ratio_ci(num: list[float], den: list[float], paired: bool, seed: int = 0, rounds: int = 2000):
    """mean(num) / mean(den) with a 95 % bootstrap interval over seeds (scipy's BCa, resampled in
    pairs when the runs share seeds, i.e. the same worlds; percentile where BCa is undefined)."""
    from scipy import stats  # only here: importing scipy.stats is slow

    a, b = np.array(num, dtype=float), np.array(den, dtype=float)
    if len(a) == 0 or len(b) == 0 or b.mean() == 0:
        return float("nan"), float("nan"), float("nan")
    est = float(a.mean() / b.mean())
    if len(a) < 2 or len(b) < 2:
        return est, float("nan"), float("nan")
    paired = paired and len(a) == len(b)
    lo = hi = float("nan")
    for method in ("BCa", "percentile"):
        with warnings.catch_warnings(), np.errstate(divide="ignore", invalid="ignore"):
            warnings.simplefilter("ignore")  # degenerate samples (a ratio of 1 to itself) say so
            res = stats.bootstrap((a, b), _ratio, paired=paired, vectorized=True, n_resamples=rounds,
                                  method=method, rng=np.random.default_rng(seed))
        lo, hi = (float(x) for x in res.confidence_interval)
        if np.isfinite(lo) and np.isfinite(hi):
            break
    if not (np.isfinite(lo) and np.isfinite(hi)) and np.all(a == a[0]) and np.all(b == b[0]):
        lo = hi = est  # no spread at all: the interval is the estimate
    return est, lo, hi


def seed_span(seeds) -> str:
    """Seeds as ranges: 41–80, 1001–1040."""
    seeds = sorted(set(seeds))
    parts, start = [], None
    for k, s in enumerate(seeds):
        if start is None:
            start = s
        if k == len(seeds) - 1 or seeds[k + 1] != s + 1:
            parts.append(f"{start}" if start == s else f"{start}–{s}")
            start = None
    return ", ".join(parts)


def trip_share(runs: list[dict]) -> float:
    """The spread the number of trips alone would make, over the real one: the std of trips ×
    the run's mean delay per trip, over the std of cumulative delay (mean over runs)."""
    shares = []
    for r in runs:
        pa = r.get("per_agent") or {}
        trips, cum = pa.get("trips"), pa.get("delay")
        if not trips or not cum or np.std(cum) == 0:
            continue
        per_trip = sum(cum) / max(1, sum(trips))
        shares.append(float(np.std(np.array(trips) * per_trip) / np.std(cum)))
    return float(np.mean(shares)) if shares else float("nan")


def world(config: dict) -> str:
    """A run's world for tables and figures: the floor and the robots, e.g. 10x10/30, kiva/100."""
    floor = config["map"] if config.get("map") else f"{config['grid']}x{config['grid']}"
    if "\n" in floor:  # a map file's text
        floor = "map"
    return f"{floor}/{config['agents']}"


def by_world(records: list[dict]) -> dict[str, list[dict]]:
    """Records grouped by :func:`world`, in first-seen order."""
    out: dict[str, list[dict]] = defaultdict(list)
    for r in records:
        out[world(r["config"])].append(r)
    return dict(out)


def correlation(runs: list[dict], what: str) -> float:
    """Mean over runs of the correlation across robots between cumulative delay and ``what`` of
    :func:`experiments.runner.per_agent` (NaN where a run has no spread in either)."""
    out = []
    for r in runs:
        pa = r.get("per_agent")
        if not pa or len(pa["delay"]) < 3:
            continue
        x, y = np.array(pa["delay"], dtype=float), np.array(pa[what], dtype=float)
        if x.std() > 0 and y.std() > 0:
            out.append(float(np.corrcoef(x, y)[0, 1]))
    return float(np.mean(out)) if out else float("nan")


def fairness_table(records: list[dict]) -> list[dict]:
    """Per world (floor, robots) and series (label, policy): fairness and its ratio to
    utilitarian on the same seeds (tuning and checking seed sets are compared apart)."""
    rows = []
    for name, recs in by_world(records).items():
        grid, agents = recs[0]["config"]["grid"], recs[0]["config"]["agents"]
        series = by(recs, "label", "policy")
        seeds_of = {k: frozenset(r["config"]["seed"] for r in v) for k, v in series.items()}
        bases = {seeds_of[k]: v for k, v in series.items() if k[1] == "utilitarian"}
        first_base = next(iter(bases.values()), None)
        for (label, policy), runs in series.items():
            base = bases.get(seeds_of[(label, policy)], first_base)
            row = {"world": name, "grid": grid, "agents": agents, "label": label, "policy": policy, "runs": len(runs),
                   "seeds": seed_span(seeds_of[(label, policy)]), "trip_share": trip_share(runs),
                   "with_yields": correlation(runs, "yields"), "with_idle": correlation(runs, "idle"),
                   "config": runs[0]["config"]}
            for m in FAIR_METRICS + ("Avg Task Delay (all agents)", "Completed Tasks"):
                row[m] = stat([r["metrics"][m] for r in runs])
            if base is not None:
                paired = sorted(r["config"]["seed"] for r in runs) == sorted(r["config"]["seed"] for r in base)
                key = lambda r: r["config"]["seed"]  # noqa: E731
                ra, rb = sorted(runs, key=key), sorted(base, key=key)
                for m in FAIR_METRICS + ("Avg Task Delay (all agents)",):
                    row["ratio " + m] = ratio_ci([r["metrics"][m] for r in ra], [r["metrics"][m] for r in rb], paired)
            rows.append(row)
    return rows
