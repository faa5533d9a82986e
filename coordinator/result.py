"""The end of a run: the agents' final reports, checked against the books, and the run's result
(metrics, balances, negotiation cases, violations, starvation, faults and departures).
"""

from __future__ import annotations

from karma_dmapf.coordinator.audit import Auditor
from karma_dmapf.coordinator.faults import FaultHandler, calls_lie
from karma_dmapf.coordinator.state import CoordinatorState, RunBooks
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.metrics import run_metrics
from karma_dmapf.engine.results import RunResult
from karma_dmapf.engine.safety import starving
from karma_dmapf.engine.search import min_time
from karma_dmapf.engine.steps import StepOrder
from karma_dmapf.protocol import messages as m


class Outcome:
    """The final reports of one run and the result built from them and the books."""

    def __init__(self, config: SimConfig, grid: Grid, order: StepOrder, state: CoordinatorState, books: RunBooks,
                 fault_handler: FaultHandler, auditor: Auditor | None) -> None:
        self.config, self.grid, self.order, self.state, self.books = config, grid, order, state, books
        self.fault_handler, self.auditor = fault_handler, auditor
        self.ids = list(range(1, config.agents + 1))
        self.reports: dict[int, m.Report] = {}

    def check(self, msg: m.Report) -> tuple[str, str] | None:
        """What the books contradict in a final report (with the audit), else None."""
        if self.auditor is None:
            return None
        wrong = self.auditor.check_balance(msg.sender, msg.balance)
        if wrong is None:
            lie = calls_lie(msg.astar_calls, self.state.last_calls.get(msg.sender, 0))
            wrong = None if lie is None else ("report", lie[1])
        return wrong

    def _holders(self) -> list[tuple[int, int, int]]:
        """(agent, ticks it has held its task, the task's unobstructed time) of every open task
        handed out: what :func:`engine.safety.starving` judges."""
        state, out = self.state, []
        for task in state.tasks:
            if task.agent is None:
                continue
            trip = task.min_task if task.picked is not None else min(
                min_time(self.grid, task.pickup, h, task.delivery) for h in range(4))
            out.append((task.agent, state.tick - task.assigned, task.min_pickup + trip))
        return out

    def result(self, rejected: dict[str, int]) -> RunResult:
        """The run's result from the books (``rejected``: the messages turned away, per reason)."""
        state, books, faults, reports = self.state, self.books, self.fault_handler, self.reports
        calls = sum(r.astar_calls for r in reports.values()) + sum(
            state.last_calls.get(a, 0) for a in self.ids if a not in reports)
        holders = self._holders()
        return RunResult(
            config=self.config,
            metrics=run_metrics(books.completed, calls, v1_task_time=self.order.task_time_from_spawn),
            # (with the audit every reported balance is the ledger's: a Report that is not is a fault;
            # an agent that did not report has the ledger's balance, else its last State's)
            karma_balances=[reports[a].balance if a in reports else
                            self.auditor.ledger[a] if self.auditor is not None else
                            (state.states[a].balance if a in state.states else self.config.initial_karma)
                            for a in self.ids],
            negotiation_cases=dict(state.cases),
            violations=list(books.violations),
            starving=starving(self.grid, state.tick, holders),
            stuck=[{"agent": a, "since": since, "until": None if until < 0 else until}
                   for a, since, until in state.stuck],
            records=books.records,
            completed=books.completed,
            lost_tasks=len(books.lost),
            rejected=dict(rejected),
            faults=[{"agent": f.agent, "tick": f.tick, "reason": f.reason, "detail": f.detail} for f in faults.faults],
            interlocks=faults.interlocks,
            stopped=[list(s) for s in state.stopped],
            departures={"stopped agents": len(self.ids) - len(state.live) - len(faults.faults),
                        "faults": len(faults.faults), "interlocks": faults.interlocks, "stalls": faults.stalls,
                        "rejected messages": sum(rejected.values())},
        )
