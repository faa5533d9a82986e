"""Markdown reports: tables, figures, and the side-by-side comparison with the paper."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.policies import POLICIES
from karma_dmapf.experiments import paper
from karma_dmapf.experiments.analysis import by, fairness_table, ordered, stat
from karma_dmapf.experiments.spec import Experiment

GAPS_EFFICIENCY = """\
Why the corrected model's numbers differ from the paper's (each correction named by its commit in
the authors' repository):

- **Step order and task pool** (c8b4b1a): the paper's code planned before assigning and kept only
  n tasks in total, so a newly assigned robot idled a step and a delivering one waited another;
  the corrected loop closes deliveries, tops up ⌈n/2⌉ *spare* tasks, assigns, then plans. More
  tasks are completed per step, by every policy. `step_order = "v1"` in a scenario runs the
  paper's order with everything else corrected; on 5×5/10 it lands within about 2 % of the
  paper's completed tasks and A\\* calls (`benchmarks/step_order.py`).
- **Pickups on the way** (5a1c486) count now; the paper's robots had to come back (the v1
  step order keeps that rule too).
- **A\\*** (48ef676): the paper's heuristic was inadmissible after the goal, so resting paths were
  longer than needed.
- **Negotiation fixes** (fca0c81, a146a27, c540e92, 211262b): Δ was computed on a corrupted
  reservation table, the planner blocked its own cell in the other's table, unplanned agents bid
  their whole route, and cyclic deadlocks were never broken. All four changed who yields, and how
  many A\\* calls a negotiation costs.
- **Id biases** (219dc58, e201748, 2437770): planners, conflicts and assignment ties used to go in
  id order; now they are shuffled.
- **Karma** (5f6c043): the paper's Karma reset the balance at every pickup, started at 0 with
  τ = 0.5, paid raw Δ (negative, or the placeholder 1000) and let balances go negative. The
  corrected Karma never resets, starts at 20, uses τ = 0.15, pays max(0, Δ) capped by the payer's
  balance. The paper column "Karma" is therefore the original trip Karma.
- **Data caveats**: the published 10×10 values (and EGOISTIC_15) are not integers although
  counts are; they are not raw simulator output, so compare them with care.
"""

GAPS_DISTRIBUTION = """\
Differences to the paper's box plots:

- **Task time** is measured from *assignment* to delivery here, from *spawn* to delivery in the
  paper's code (which included the wait before assignment), so the paper's task times are longer.
- The paper ran this analysis with a planning horizon of 400 (H = 420); every fix listed for the
  efficiency benchmark applies here too.
- The paper's trip-Karma times lie on lattices of step 0.59–0.77 instead of 1: they were
  compressed towards their mean by 23–42 %, so its published Karma spreads (IQR, whiskers) are
  narrower than any simulator produces; the claim that Karma has the tightest spread rests on that.
"""

GAPS_TAU = """\
Differences to the paper's τ sweep (Fig. 4):

- The paper's Karma is the trip-reset variant with initial balance 0 and the uncapped, possibly
  negative payment; in it τ · k mixes a balance that moves by raw Δ (including the placeholder
  1000), so large τ swamped the costs. The corrected Karma (no reset, initial 20, capped payment)
  moves balances in small steps, and the authors' re-tuning found the best τ at 0.1–0.15.
- Utilitarian is Karma at τ = 0 bit for bit in the corrected model (the same infeasible-first rule).
"""

GAPS_FAIRNESS = """\
The paper has no fairness measure; its authors' later re-evaluation (T = 300, 20 seeds) reported
for paper Karma the across-agent std of cumulative delay at **0.89× utilitarian on 10×10/30**
(+4.4 % mean task delay) and **0.97× on 5×5/10** (+7.5 %), egoistic at 0.81× on 15×15/80 but 1.20×
on 5×5/10, and that the large gains measured before the fixes were mostly Karma compensating for
id biases (219dc58, e201748, 2437770) and deadlocks (a146a27, 211262b). With 5 seeds at T = 100
the seed-to-seed noise is as large as the gaps between policies: use T = 300 and ≥ 20 seeds.
"""


def _f(x: float, d: int = 2) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{d}f}"


def _ms(s: dict, d: int = 1) -> str:
    return "–" if s["n"] == 0 else (f"{s['mean']:.{d}f} ({s['std']:.{d}f})" if s["n"] > 1 else f"{s['mean']:.{d}f}")


def _table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _header(exp: Experiment, records: list[dict], figures: list[Path], out: Path) -> list[str]:
    seeds = sorted({r["config"]["seed"] for r in records})
    wall = sum(r["wall_seconds"] for r in records)
    viol = sum(r["violations"] for r in records)
    starving = sum(r["starving"] for r in records)
    lines = [f"# {exp.title}", "",
             f"Experiment `{exp.name}` ({exp.kind}) from `{exp.source}`: {len(records)} runs, "
             f"seeds {seeds[0]}–{seeds[-1]} ({len(seeds)}), {wall:.0f} s of simulation. "
             f"Safety violations: {viol}. Starving agents: {starving}.", ""]
    for p in figures:
        if p.suffix == ".png":
            lines += [f"![{p.stem}]({p.relative_to(out).as_posix()})", ""]
    return lines


def _scenarios(exp: Experiment, records: list[dict]):
    """(label, its records) for every scenario that has runs, in definition order."""
    for label in exp.labels:
        recs = [r for r in records if r["label"] == label]
        if recs:
            yield label, recs


def efficiency(exp: Experiment, records: list[dict]) -> list[str]:
    """Tables of completed tasks and A* calls per agent count, beside the paper's values."""
    lines = []
    for label, recs in _scenarios(exp, records):
        grid, ticks = recs[0]["config"]["grid"], recs[0]["config"]["ticks"]
        pols = ordered(r["config"]["policy"] for r in recs)
        comparable = paper.EFFICIENCY_TICKS.get(grid) == ticks
        lines += [f"## {label} (grid {grid}, T = {ticks})", ""]
        if not comparable:
            lines += [f"The paper's {grid}×{grid} values are for T = {paper.EFFICIENCY_TICKS.get(grid)}; "
                      "no side-by-side column here.", ""]
        for metric, short in (("Completed Tasks", "completed tasks"), ("A* Calls", "A* calls")):
            head = ["agents"]
            for p in pols:
                head.append(p)
                if comparable:
                    head.append(f"{p} (paper)")
            rows = []
            for (n,), g in sorted(by(recs, "agents").items()):
                row = [str(n)]
                for p in pols:
                    row.append(_ms(stat([r["metrics"][metric] for r in g if r["config"]["policy"] == p])))
                    if comparable:
                        row.append(_f(paper.efficiency(grid, p).get(n, {}).get(metric), 1))
                rows.append(row)
            lines += [f"**{short}**, mean (std) over seeds:", "", _table(head, rows), ""]
    return lines + [GAPS_EFFICIENCY]


def distribution(exp: Experiment, records: list[dict]) -> list[str]:
    """Median and IQR of task and service times per policy, beside the paper's."""
    lines = []
    for label, recs in _scenarios(exp, records):
        grid, agents = recs[0]["config"]["grid"], recs[0]["config"]["agents"]
        rows = []
        for p in ordered(r["config"]["policy"] for r in recs):
            row = [p]
            for key, kind in (("task_times", "task"), ("service_times", "service")):
                xs = [x for r in recs if r["config"]["policy"] == p for x in r[key]]
                s = stat(xs)
                pub = stat(paper.times(kind, p, grid, agents))
                row += [f"{_f(s['median'], 1)} [{_f(s['q1'], 1)}, {_f(s['q3'], 1)}]",
                        f"{_f(pub['median'], 1)} [{_f(pub['q1'], 1)}, {_f(pub['q3'], 1)}]" if pub["n"] else "–"]
            rows.append(row)
        lines += [f"## {label} ({grid}×{grid}/{agents})", "",
                  _table(["policy", "task time: median [q1, q3]", "paper", "service time: median [q1, q3]",
                          "paper"], rows), ""]
    return lines + [GAPS_DISTRIBUTION]


def tau(exp: Experiment, records: list[dict]) -> list[str]:
    """The service-time increase against τ, beside the paper's sweep."""
    metric = "Avg Service Time Increase (%) (all agents)"
    lines = []
    for label, recs in _scenarios(exp, records):
        grid, agents = recs[0]["config"]["grid"], recs[0]["config"]["agents"]
        karma_pols = [p for p in ordered(r["config"]["policy"] for r in recs) if POLICIES[p].uses_karma]
        others = [p for p in ordered(r["config"]["policy"] for r in recs) if p not in karma_pols]
        taus = sorted({r["config"]["tau"] for r in recs if r["config"]["policy"] in karma_pols})
        rows = []
        for t in taus:
            row = [f"{t:g}"]
            for p in karma_pols:
                row.append(_ms(stat([r["metrics"][metric] for r in recs
                                     if r["config"]["policy"] == p and r["config"]["tau"] == t]), 2))
            row.append(_f(paper.tau_sweep(grid, agents, "karma").get(round(t, 10)), 2))
            rows.append(row)
        lines += [f"## {label} ({grid}×{grid}/{agents})", "", "Service time increase (%), mean (std):", "",
                  _table(["τ"] + karma_pols + ["paper Karma (trip, v1)"], rows), ""]
        rows = []
        for p in others:
            pub = paper.tau_sweep(grid, agents, p)
            rows.append([p, _ms(stat([r["metrics"][metric] for r in recs if r["config"]["policy"] == p]), 2),
                         _f(np.mean(list(pub.values())) if pub else float("nan"), 2)])
        if rows:
            lines += ["Policies without Karma (independent of τ):", "",
                      _table(["policy", "this model", "paper"], rows), ""]
    return lines + [GAPS_TAU]


#: The goal of a fairer Karma (the same as the Pareto figure's): spread and cost as ratios to utilitarian.
GOAL_SPREAD, GOAL_DELAY = 0.75, 1.02
#: The settings that make a mechanism, beside its policy.
MECHANISM_FIELDS = ("tau", "payment", "delay_credit", "initial_karma", "min_balance", "max_balance",
                    "delta_threshold")


def mechanism(row: dict) -> tuple:
    """What makes a series' mechanism: its policy and its Karma settings (not its seeds)."""
    cfg = row["config"]
    karma = POLICIES[row["policy"]].uses_karma
    return (row["policy"],) + tuple(cfg.get(f) if karma else None for f in MECHANISM_FIELDS)


def _verdict(row: dict) -> str:
    s, d = row.get("ratio Std Cumulative Delay (per agent)"), row.get("ratio Avg Task Delay (all agents)")
    if s is None or d is None or row["policy"] == "utilitarian":
        return ""
    return "yes" if s[0] <= GOAL_SPREAD and d[0] <= GOAL_DELAY else "no"


def choose(rows: list[dict], seeds: str) -> tuple | None:
    """The mechanism tuning picks: on the given seeds, among those within the delay goal on every
    scenario, the one whose worst spread ratio is lowest (None: no Karma mechanism ran)."""
    by_mech: dict[tuple, list[dict]] = {}
    for r in rows:
        if r["seeds"] == seeds and POLICIES[r["policy"]].uses_karma and "ratio Std Cumulative Delay (per agent)" in r:
            by_mech.setdefault(mechanism(r), []).append(r)
    n_scen = len({r["world"] for r in rows if r["seeds"] == seeds})
    scored = []
    for mech, rs in by_mech.items():
        if len(rs) < n_scen:
            continue
        worst_spread = max(r["ratio Std Cumulative Delay (per agent)"][0] for r in rs)
        worst_delay = max(r["ratio Avg Task Delay (all agents)"][0] for r in rs)
        scored.append((worst_delay > GOAL_DELAY, worst_spread, worst_delay, mech))
    return min(scored)[3] if scored else None


def fairness(exp: Experiment, records: list[dict]) -> list[str]:
    """Std and Gini of cumulative delay, their ratios to utilitarian with 95 % intervals, on the
    tuning seeds and on the checking seeds; the mechanism tuning chose; what the spread is made of."""
    def ratio(r: dict, m: str) -> str:
        e = r.get("ratio " + m)
        return "–" if e is None else f"{e[0]:.2f} [{e[1]:.2f}, {e[2]:.2f}]"

    table = fairness_table(records)
    seed_sets = sorted({r["seeds"] for r in table}, key=lambda s: int(s.split("–")[0].split(",")[0]))
    head = ["scenario", "series", "policy", "runs", "std cum. delay", "÷ utilitarian [95 % CI]", "Gini ÷ util.",
            "task delay", "÷ utilitarian [95 % CI]", "trips alone", "r yields", "r idle", "goal"]
    lines = []
    names = {}
    for r in table:
        base = r["world"]
        names.setdefault(mechanism(r), (r["label"][len(base):].lstrip(" ,") or POLICIES[r["policy"]].label))
    for k, seeds in enumerate(seed_sets):
        rows = [[r["world"], r["label"], r["policy"], str(r["runs"]),
                 _ms(r["Std Cumulative Delay (per agent)"], 2), ratio(r, "Std Cumulative Delay (per agent)"),
                 _f(r.get("ratio Gini Cumulative Delay (per agent)", (float("nan"),))[0]),
                 _ms(r["Avg Task Delay (all agents)"], 2), ratio(r, "Avg Task Delay (all agents)"),
                 _f(r["trip_share"]), _f(r["with_yields"]), _f(r["with_idle"]), _verdict(r)]
                for r in table if r["seeds"] == seeds]
        title = "Tuning" if k == 0 else "Checking, on seeds tuning never saw"
        lines += [f"## {title}: seeds {seeds}", "", _table(head, rows), ""]
    chosen = choose(table, seed_sets[0]) if seed_sets else None
    if chosen is not None:
        lines += ["## The chosen mechanism", ""]
        picked = [r for r in table if mechanism(r) == chosen]
        defaults = SimConfig()
        settings = [f"{f} = {v}" for f, v in zip(MECHANISM_FIELDS, chosen[1:])
                    if v is not None and (f == "tau" or v != getattr(defaults, f))]
        lines.append(f"Tuning (seeds {seed_sets[0]}) picks **{names[chosen]}** (policy {chosen[0]}, "
                     + ", ".join(settings) + f"): the fairest within +{100 * (GOAL_DELAY - 1):.0f} % mean task "
                     "delay on every scenario (or, if none is, the cheapest).")
        lines.append("")
        for r in picked:
            s, d = r["ratio Std Cumulative Delay (per agent)"], r["ratio Avg Task Delay (all agents)"]
            lines.append(f"- {r['world']}, seeds {r['seeds']}: spread {s[0]:.2f}× "
                         f"[{s[1]:.2f}, {s[2]:.2f}], mean task delay {100 * (d[0] - 1):+.1f} % "
                         f"[{100 * (d[1] - 1):+.1f}, {100 * (d[2] - 1):+.1f}]: goal {_verdict(r)}")
        unseen = [r for r in picked if r["seeds"] != seed_sets[0]]
        if len(seed_sets) > 1 and not unseen:
            lines.append("- It has not been run on the checking seeds: add it to the checking scenarios.")
        missed = [r["world"] for r in unseen if _verdict(r) != "yes"]
        if unseen:
            lines += ["", ("On the checking seeds it meets the goal everywhere." if not missed else
                           f"On the checking seeds it misses the goal on {', '.join(missed)}; beside it there, "
                           "the paper's Karma (same seeds):")]
            for w in missed:
                karma = next((r for r in table if r["world"] == w and r["seeds"] in {x["seeds"] for x in unseen}
                              and mechanism(r)[0] == "karma" and r["config"].get("payment", "peer") == "peer"
                              and not r["config"].get("delay_credit")), None)
                if karma is not None:
                    s, d = karma["ratio Std Cumulative Delay (per agent)"], karma["ratio Avg Task Delay (all agents)"]
                    lines.append(f"- {w}: the paper's Karma {s[0]:.2f}× at {100 * (d[0] - 1):+.1f} %")
        lines.append("")
    return lines + [
        f"The goal: spread at most {GOAL_SPREAD}× utilitarian's with mean task delay at most "
        f"+{100 * (GOAL_DELAY - 1):.0f} %. Ratios are mean over seeds divided by utilitarian's mean on the same "
        "seeds, with a bootstrap interval over seeds (paired: the same seeds give the same worlds). "
        "\"Trips alone\" is what the spread would be if every trip of a run had the run's mean delay (the "
        "std over robots of trips × mean delay per trip), over the real spread: how much of it the number "
        "of trips a robot made would make by itself, which no negotiation reaches. Near 1 and above, the "
        "rest of the spread is gone or works against it (robots with more trips had less delay per "
        "trip). \"r yields\" and \"r idle\" are the correlations across robots (mean over runs) of cumulative "
        "delay with the times a robot gave way while busy and with the ticks it stood idle: what the rest "
        "is made of.", "",
        GAPS_FAIRNESS]


def throughput(exp: Experiment, records: list[dict]) -> list[str]:
    """Throughput per robot count and policy, with the robots that got stuck."""
    lines = []
    for label, recs in _scenarios(exp, records):
        cfg = recs[0]["config"]
        pols = ordered(r["config"]["policy"] for r in recs)
        what = "goals" if cfg.get("tasks", "delivery") == "lifelong" else "tasks"
        lines += [f"## {label} (T = {cfg['ticks']}, {what} per tick)", ""]
        rows = []
        for (n,), g in sorted(by(recs, "agents").items()):
            row = [str(n)]
            for p in pols:
                mine = [r for r in g if r["config"]["policy"] == p]
                row.append(_ms(stat([r.get("throughput", float("nan")) for r in mine]), 3)
                           + f" ({sum(r.get('stuck_at_end', 0) for r in mine)} stuck)")
            rows.append(row)
        lines += ["Throughput, mean (std) over seeds, and robots still stuck at the end:", "",
                  _table(["robots"] + pols, rows), ""]
    return lines + [GAPS_THROUGHPUT]


GAPS_THROUGHPUT = (
    "Published figures on the Kiva layout (POGEMA's lifelong benchmark, 256 steps, 4-connected moves "
    "without rotation): RHCR 3.49 goals/step at 128 agents, 1.57 at 192; Follower 3.94 at 192. Robots "
    "here turn before they move (a turn is a step), so the same goals take more steps.")

SECTIONS = {"efficiency": efficiency, "distribution": distribution, "tau": tau, "fairness": fairness,
            "throughput": throughput}


def write(exp: Experiment, records: list[dict], figures: list[Path], out: Path) -> Path:
    """Write out/report.md."""
    lines = _header(exp, records, figures, out) + SECTIONS[exp.kind](exp, records)
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
