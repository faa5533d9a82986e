"""Run an experiment over all cores, caching every finished run so a sweep can resume."""

from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from karma_dmapf.engine.search import warm_kernels
from karma_dmapf.engine.steps import STEP_ORDERS
from karma_dmapf.experiments.spec import Experiment, Run
from karma_dmapf.sim.batch import progress_bar
from karma_dmapf.sim.run import simulate

RUNS_FILE = "runs.jsonl"
#: The shape of a run record; a cached record of another shape lacks what the analyses read, so
#: it is run again.
RECORD_VERSION = 2


def fairness_over_time(completed: dict[int, list], ticks: int, every: int = 10) -> list[tuple[int, float]]:
    """Across-agent std of cumulative delay at t = every, 2·every, …, T (agents with a delivery)."""
    out = []
    for t in list(range(every, ticks + 1, every)) or [ticks]:
        sums = [sum(task.delay() for task in lst if task.completed <= t) for lst in completed.values()
                if any(task.completed <= t for task in lst)]
        out.append((t, float(np.std(sums)) if sums else float("nan")))
    return out


def per_agent(result) -> dict[str, list]:
    """What each robot with a delivery went through (the robots of the fairness metrics, in their
    order): its trips, its cumulative delay, the times it gave way while busy, its idle ticks."""
    yields: dict[int, int] = {}
    idle: dict[int, int] = {}
    for rec in result.records:
        for n in rec.negotiations:
            if n.other_yields and not n.idle:
                yields[n.other] = yields.get(n.other, 0) + 1
            elif not n.other_yields and n.alternative:
                yields[n.planner] = yields.get(n.planner, 0) + 1
        for a in rec.agents:
            if a.status == 0:
                idle[a.agent] = idle.get(a.agent, 0) + 1
    ids = list(result.completed)
    return {"ids": ids, "trips": [len(result.completed[a]) for a in ids],
            "delay": [float(sum(t.delay() for t in result.completed[a])) for a in ids],
            "yields": [yields.get(a, 0) for a in ids], "idle": [idle.get(a, 0) for a in ids]}


def run_record(run: Run) -> dict:
    """Simulate one run and keep what the analyses need (metrics, per-task times, fairness)."""
    result = simulate(run.config)
    tasks = [t for lst in result.completed.values() for t in lst]
    return {
        "version": RECORD_VERSION,
        "key": run.key,
        "label": run.label,
        "config": run.config.to_dict(),
        "metrics": result.metrics,
        "karma_balances": result.karma_balances,
        "negotiation_cases": result.negotiation_cases,
        "violations": len(result.violations),
        "starving": len(result.starving),
        "throughput": result.throughput,
        "stuck": result.stuck_robots,
        "stuck_at_end": result.stuck_at_end,
        "wall_seconds": result.wall_seconds,
        # the same task time as the run's metrics (v1: from spawn, as the paper's code measured)
        "task_times": [t.task_time(STEP_ORDERS[run.config.step_order].task_time_from_spawn) for t in tasks],
        "service_times": [t.service_time() for t in tasks],
        "cumulative_delays": [float(sum(t.delay() for t in lst)) for lst in result.completed.values()],
        "per_agent": per_agent(result),
        "fairness_over_time": fairness_over_time(result.completed, run.config.ticks),
    }


def load_cache(out: Path) -> dict[tuple[str, str], dict]:
    """Finished runs already on disk, by (label, key); a torn last line is ignored."""
    path = out / RUNS_FILE
    done: dict[tuple[str, str], dict] = {}
    if not path.exists():
        return done
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            try:
                rec = json.loads(line)
                if rec.get("version") == RECORD_VERSION:
                    done[(rec["label"], rec["key"])] = rec
            except (json.JSONDecodeError, KeyError, TypeError):
                continue  # an interrupted write: that run is simply done again
    return done


def run_experiment(exp: Experiment, out: Path, jobs: int | None = None, progress: bool | None = None,
                   fresh: bool = False) -> list[dict]:
    """Every run of the experiment, from the cache where finished, in definition order."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / RUNS_FILE
    if fresh and path.exists():
        path.unlink()
    done = load_cache(out)
    if path.exists() and path.stat().st_size:
        with open(path, "rb") as fh:
            fh.seek(-1, 2)
            torn = fh.read(1) != b"\n"
        if torn:  # a run killed mid-write: start the next record on a line of its own
            with open(path, "a", encoding="utf-8") as fh:
                fh.write("\n")
    todo = [r for r in exp.runs if (r.label, r.key) not in done]
    bar = progress_bar(len(todo), progress, label=f"{exp.name} ({len(exp.runs) - len(todo)} cached)")
    jobs = jobs or os.cpu_count() or 1
    with open(path, "a", encoding="utf-8") as fh:
        def keep(rec: dict) -> None:
            done[(rec["label"], rec["key"])] = rec
            fh.write(json.dumps(rec) + "\n")
            fh.flush()  # an interrupted sweep loses at most the runs still under way
            bar.update()

        if jobs <= 1 or len(todo) <= 1:
            for r in todo:
                keep(run_record(r))
        else:
            # the slow runs first, so the last minutes are not spent waiting for one of them
            order = sorted(todo, key=lambda r: -(r.config.agents * r.config.ticks
                                                 * (3 if r.config.policy == "egoistic" else 1)))
            with ProcessPoolExecutor(max_workers=min(jobs, len(todo)), initializer=warm_kernels) as pool:
                futures = [pool.submit(run_record, r) for r in order]
                for fut in as_completed(futures):
                    keep(fut.result())
    bar.close()
    return [done[(r.label, r.key)] for r in exp.runs]
