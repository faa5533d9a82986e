"""Many runs at once: configurations over seeds and policies, on all cores, with progress."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from typing import Any

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.metrics import METRIC_KEYS, summarize
from karma_dmapf.engine.results import RunResult
from karma_dmapf.engine.search import warm_kernels
from karma_dmapf.sim.run import simulate


def expand(base: SimConfig, policies: Iterable[str], seeds: Iterable[int]) -> list[SimConfig]:
    """One configuration per (policy, seed), policies outer."""
    return [replace(base, policy=p, seed=s) for p in policies for s in seeds]


#: what makes a run's sink (see :func:`sim.run.simulate`) from its configuration and its view;
#: the program passes it in, so that this module needs no viewer (nothing below a program imports viz)
SinkFactory = Callable[[SimConfig, Any], Any]


def _run_one(args: tuple) -> RunResult:
    config, keep_records, view, make_sink, stops = args
    sink = None if view is None else make_sink(config, view)
    result = simulate(config, sink=sink, stops=stops)
    if not keep_records:
        result.records = []
    result.completed = {}  # per-task records stay in the worker: only metrics travel back
    return result


def progress_bar(total: int, enabled: bool | None = None, label: str = "runs"):
    """A progress bar with rate and ETA on stderr (tqdm; by default only when stderr is a terminal)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=label, unit="run", file=sys.stderr, dynamic_ncols=True, smoothing=0.1,
                disable=not (sys.stderr.isatty() if enabled is None else enabled))


def run_many(configs: list[SimConfig], jobs: int | None = None, keep_records: bool = False,
             progress: bool | None = None,
             on_result: Callable[[RunResult], None] | None = None,
             views: list | None = None, make_sink: SinkFactory | None = None,
             stops: dict[int, list[int]] | None = None) -> list[RunResult]:
    """Run configurations, in parallel over ``jobs`` processes; results in input order.

    ``views`` gives per run None (no sink) or what ``make_sink(config, view)`` turns into that
    run's sink (``karma-sim`` passes Rerun targets: ("record", path), ("spawn", None), ...). Over
    several processes ``make_sink`` must be picklable: a module-level function. ``stops``: robots
    stopped for good in every run (``{tick: [agent, ...]}``, see :func:`sim.run.simulate`).
    """
    jobs = jobs or os.cpu_count() or 1
    views = views or [None] * len(configs)
    if make_sink is None and any(v is not None for v in views):
        raise ValueError("views need a make_sink to turn them into sinks")
    bar = progress_bar(len(configs), progress)
    results: list[RunResult | None] = [None] * len(configs)
    if jobs <= 1 or len(configs) <= 1:
        for k, cfg in enumerate(configs):
            results[k] = _run_one((cfg, keep_records, views[k], make_sink, stops))
            if on_result:
                on_result(results[k])
            bar.update()
        bar.close()
        return results  # type: ignore[return-value]
    with ProcessPoolExecutor(max_workers=min(jobs, len(configs)), initializer=warm_kernels) as pool:
        futures = {pool.submit(_run_one, (cfg, keep_records, views[k], make_sink, stops)): k
                   for k, cfg in enumerate(configs)}
        for fut in as_completed(futures):
            k = futures[fut]
            results[k] = fut.result()
            if on_result:
                on_result(results[k])
            bar.update()
    bar.close()
    return results  # type: ignore[return-value]


def summary_by_policy(results: list[RunResult]) -> dict[str, dict[str, dict[str, float]]]:
    """Per policy, per metric: mean, std, median, Gini and IQR over its runs."""
    by: dict[str, list[RunResult]] = {}
    for r in results:
        by.setdefault(r.config.policy, []).append(r)
    out = {}
    for policy, runs in by.items():
        keys = list(METRIC_KEYS) + ["throughput", "violations", "starving agents", "stuck robots", "stuck at end",
                                    "wall seconds"]
        values = {k: [r.metrics[k] for r in runs] for k in METRIC_KEYS}
        values["throughput"] = [r.throughput for r in runs]
        values["violations"] = [len(r.violations) for r in runs]
        values["starving agents"] = [len(r.starving) for r in runs]
        values["stuck robots"] = [r.stuck_robots for r in runs]
        values["stuck at end"] = [r.stuck_at_end for r in runs]
        values["wall seconds"] = [r.wall_seconds for r in runs]
        out[policy] = {k: summarize(values[k]) for k in keys}
    return out
