"""Figures of the analyses (matplotlib, headless): colour-blind safe, readable in greyscale.

Colours are Okabe-Ito; every policy also has its own marker and hatch, so the figures work
without colour. Each figure is written as PNG and PDF.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from karma_dmapf.engine.policies import POLICIES  # noqa: E402
from karma_dmapf.experiments.analysis import by, by_world, fairness_table, ordered, stat  # noqa: E402

#: (colour, marker, hatch) per policy; a policy without one gets the spare styles in turn
STYLE = {
    "token_passing": ("#000000", "D", "xxx"),
    "egoistic": ("#0072B2", "^", "\\\\\\"),
    "utilitarian": ("#009E73", "s", "///"),
    "karma": ("#D55E00", "o", ""),
    "trip_karma": ("#CC79A7", "v", "..."),
}
SPARE = (("#E69F00", "P", "++"), ("#56B4E9", "X", "--"), ("#F0E442", "*", "oo"), ("#999999", "h", "||"))


def _style(policy: str):
    """(colour, marker, hatch, label) of a policy."""
    label = POLICIES[policy].label if policy in POLICIES else policy
    if policy in STYLE:
        return (*STYLE[policy], label)
    names = [p for p in POLICIES if p not in STYLE]
    spare = SPARE[names.index(policy) % len(SPARE)] if policy in names else SPARE[-1]
    return (*spare, label)


def _save(fig, out: Path, name: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{name}.png", out / f"{name}.pdf"]
    fig.savefig(paths[0], dpi=130, bbox_inches="tight")
    fig.savefig(paths[1], bbox_inches="tight")
    plt.close(fig)
    return paths


def _against_agents(records: list[dict], labels, out: Path, name: str, panels, title: str, xlabel: str,
                    column_title) -> list[Path]:
    """One column per scenario, one row per panel (y label, value of a record): mean ± std over
    seeds against the number of agents, one line per policy."""
    labels = [lab for lab in labels if any(r["label"] == lab for r in records)]
    fig, axes = plt.subplots(len(panels), len(labels), figsize=(4.4 * len(labels), 3.2 * len(panels)),
                             squeeze=False, layout="constrained")
    for col, label in enumerate(labels):
        recs = [r for r in records if r["label"] == label]
        for policy in ordered(r["config"]["policy"] for r in recs):
            colour, marker, _, policy_name = _style(policy)
            groups = by([r for r in recs if r["config"]["policy"] == policy], "agents")
            xs = sorted(n for (n,) in groups)
            for row, (_, value) in enumerate(panels):
                s = [stat([value(r) for r in groups[(n,)]]) for n in xs]
                mean = np.array([v["mean"] for v in s])
                std = np.array([v["std"] for v in s])
                ax = axes[row][col]
                ax.plot(xs, mean, marker=marker, color=colour, label=policy_name, lw=1.5, ms=5)
                ax.fill_between(xs, mean - std, mean + std, color=colour, alpha=0.15, lw=0)
        axes[0][col].set_title(column_title(label, recs[0]["config"]))
        for row, (ylabel, _) in enumerate(panels):
            axes[row][col].set_ylabel(ylabel)
            axes[row][col].grid(alpha=0.3)
        axes[-1][col].set_xlabel(xlabel)
    axes[0][0].legend(frameon=False, fontsize=8)
    fig.suptitle(title)
    return _save(fig, out, name)


def efficiency(records: list[dict], labels, out: Path) -> list[Path]:
    """Completed tasks and A* calls against the number of agents, mean ± std over seeds."""
    return _against_agents(
        records, labels, out, "efficiency",
        (("completed tasks", lambda r: r["metrics"]["Completed Tasks"]),
         ("A* calls", lambda r: r["metrics"]["A* Calls"])),
        "Efficiency against the number of agents (mean ± std over seeds)", "agents",
        lambda label, cfg: label if "T =" in label else f"{label} (T = {cfg['ticks']})")


def throughput(records: list[dict], labels, out: Path) -> list[Path]:
    """Throughput (tasks or goals per tick) and A* calls per tick against the number of robots,
    one column per scenario (a map), mean ± std over seeds."""
    return _against_agents(
        records, labels, out, "throughput",
        (("throughput (per tick)", lambda r: r["throughput"]),
         ("A* calls per tick", lambda r: r["metrics"]["A* Calls"] / r["config"]["ticks"])),
        "Throughput against the number of robots (mean ± std over seeds)", "robots",
        lambda label, cfg: f"{label} (T = {cfg['ticks']})")


def distribution(records: list[dict], labels, out: Path) -> list[Path]:
    """Box plots of task and service times per policy, all seeds pooled."""
    labels = [lab for lab in labels if any(r["label"] == lab for r in records)]
    fig, axes = plt.subplots(2, len(labels), figsize=(4.2 * len(labels), 6.4), squeeze=False)
    for col, label in enumerate(labels):
        recs = [r for r in records if r["label"] == label]
        pols = ordered(r["config"]["policy"] for r in recs)
        for row, key in enumerate(("task_times", "service_times")):
            data = [[x for r in recs if r["config"]["policy"] == p for x in r[key]] for p in pols]
            ax = axes[row][col]
            bp = ax.boxplot(data, patch_artist=True, showfliers=False, widths=0.6)
            for patch, p in zip(bp["boxes"], pols):
                colour, _, hatch, _ = _style(p)
                patch.set_facecolor(colour)
                patch.set_alpha(0.55)
                patch.set_hatch(hatch)
                patch.set_edgecolor("black")
            for med in bp["medians"]:
                med.set_color("black")
            ax.set_xticks(range(1, len(pols) + 1), [_style(p)[3] for p in pols], rotation=20, fontsize=8)
            ax.set_ylabel("task time" if row == 0 else "service time")
            ax.grid(alpha=0.3, axis="y")
        axes[0][col].set_title(label)
    fig.suptitle("Task times (assignment to delivery) and service times (pickup to delivery)")
    return _save(fig, out, "distribution")


def tau(records: list[dict], labels, out: Path, metric: str = "Avg Service Time Increase (%) (all agents)"):
    """A metric against τ for the Karma policies; the others as flat references."""
    labels = [lab for lab in labels if any(r["label"] == lab for r in records)]
    fig, axes = plt.subplots(1, len(labels), figsize=(4.6 * len(labels), 3.8), squeeze=False)
    for col, label in enumerate(labels):
        ax = axes[0][col]
        recs = [r for r in records if r["label"] == label]
        taus = sorted({r["config"]["tau"] for r in recs if POLICIES[r["config"]["policy"]].uses_karma})
        for policy in ordered(r["config"]["policy"] for r in recs):
            colour, marker, _, name = _style(policy)
            prs = [r for r in recs if r["config"]["policy"] == policy]
            if POLICIES[policy].uses_karma:
                g = by(prs, "tau")
                s = [stat([r["metrics"][metric] for r in g[(t,)]]) for t in taus]
                mean, std = np.array([v["mean"] for v in s]), np.array([v["std"] for v in s])
                ax.plot(taus, mean, marker=marker, color=colour, label=name)
                ax.fill_between(taus, mean - std, mean + std, color=colour, alpha=0.15, lw=0)
            elif taus:
                m = stat([r["metrics"][metric] for r in prs])["mean"]
                ax.plot([taus[0], taus[-1]], [m, m], color=colour, ls="-", lw=1.2, marker=marker,
                        markevery=[0, 1], label=name)
        ax.set_xlabel("τ (Karma influence)")
        ax.set_ylabel("service time increase (%)")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    axes[0][0].legend(frameon=False, fontsize=8)
    fig.suptitle("The τ trade-off (mean ± std over seeds)")
    return _save(fig, out, "tau")


def _series_name(policy: str, label: str, base: str) -> str:
    """A series' name in a panel about ``base``: the policy, and the variant its label adds."""
    name = _style(policy)[3]
    variant = label[len(base):].lstrip(" ,;:-") if label.startswith(base) else label
    return f"{name} ({variant})" if variant else name


def fairness(records: list[dict], out: Path) -> list[Path]:
    """Std of cumulative delay as a ratio to utilitarian (95 % CI), and over time."""
    rows = fairness_table(records)
    groups = by_world(records)
    most = max(len(by(recs, "label", "policy")) for recs in groups.values())
    fig, axes = plt.subplots(2, len(groups), figsize=(5.6 * len(groups), 4.2 + 0.32 * most), squeeze=False,
                             gridspec_kw={"height_ratios": [max(1.0, 0.3 * most), 1.6]})
    for col, (name, recs) in enumerate(groups.items()):
        base = recs[0]["label"]
        ax = axes[0][col]
        mine = [r for r in rows if r["world"] == name]
        names, est, lo, hi, colours, hatches = [], [], [], [], [], []
        for r in mine:
            e, low, high = r.get("ratio Std Cumulative Delay (per agent)", (np.nan,) * 3)
            colour, _, hatch, _ = _style(r["policy"])
            names.append(_series_name(r["policy"], r["label"], base))
            est.append(e)
            lo.append(e - low)
            hi.append(high - e)
            colours.append(colour)
            hatches.append(hatch)
        # horizontal bars: every series' name stays readable, however many variants there are
        ys = range(len(est))[::-1]
        bars = ax.barh(list(ys), est, xerr=[lo, hi], color=colours, alpha=0.6, edgecolor="black", capsize=3)
        for b, h in zip(bars, hatches):
            b.set_hatch(h)
        ax.axvline(1.0, color="black", lw=0.8, ls="--")
        ax.set_yticks(list(ys), names, fontsize=8)
        ax.set_xlabel("std of cumulative delay / utilitarian (95 % CI)")
        ax.set_title(name)
        ax2 = axes[1][col]
        for (label, policy), runs in by(recs, "label", "policy").items():
            colour, marker, _, _ = _style(policy)
            ts = [t for t, _ in runs[0]["fairness_over_time"]]
            with warnings.catch_warnings():  # early ticks, before any robot delivered: NaN, not a warning
                warnings.simplefilter("ignore", RuntimeWarning)
                ys = np.nanmean([[v for _, v in r["fairness_over_time"]] for r in runs], axis=0)
            ax2.plot(ts, ys, color=colour, marker=marker, markevery=max(1, len(ts) // 6),
                     ls="-" if label == base else ":", label=_series_name(policy, label, base))
        ax2.set_xlabel("t")
        ax2.set_ylabel("std of cumulative delay")
        ax2.grid(alpha=0.3)
        ax2.legend(frameon=False, fontsize=7)
    fig.suptitle("Fairness: across-agent spread of cumulative delay")
    fig.tight_layout()
    return _save(fig, out, "fairness")


#: The goal of a fairer Karma: at most this spread of cumulative delay and mean task delay,
#: as ratios to utilitarian's on the same seeds.
GOAL = (0.75, 1.02)


def pareto(records: list[dict], out: Path, widest: float = 1.25) -> list[Path]:
    """Spread ratio against delay ratio, one point per series (95 % intervals both ways),
    utilitarian at (1, 1), the goal's corner shaded; hollow points: seeds tuning never saw.
    Series costlier than ``widest`` are named below the panel instead of squeezing it."""
    rows = fairness_table(records)
    groups = list(dict.fromkeys(r["world"] for r in rows))
    fig, axes = plt.subplots(1, len(groups), figsize=(6.2 * len(groups), 5.6), squeeze=False)
    tuning = min((r["seeds"] for r in rows), key=lambda s: int(s.split("–")[0].split(",")[0]))
    for ax, world in zip(axes[0], groups):
        mine = [r for r in rows if r["world"] == world]
        base = mine[0]["label"]
        off = []
        for r in mine:
            s, d = r.get("ratio Std Cumulative Delay (per agent)"), r.get("ratio Avg Task Delay (all agents)")
            if s is None or d is None:
                continue
            unseen = r["seeds"] != tuning
            series = _series_name(r["policy"], r["label"], base) + (f" [{r['seeds']}]" if unseen else "")
            if d[0] > widest:
                off.append(f"{series}: ({d[0]:.2f}, {s[0]:.2f})")
                continue
            colour, marker, _, _ = _style(r["policy"])
            ax.errorbar(d[0], s[0], xerr=[[d[0] - d[1]], [d[2] - d[0]]], yerr=[[s[0] - s[1]], [s[2] - s[0]]],
                        fmt=marker, color=colour, mfc="white" if unseen else colour, ms=7, capsize=2, lw=0.8,
                        alpha=0.9)
            ax.annotate(series, (d[0], s[0]), textcoords="offset points", xytext=(5, 3), fontsize=6.5)
        ax.axvline(1.0, color="black", lw=0.6, ls="--")
        ax.axhline(1.0, color="black", lw=0.6, ls="--")
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        x0, y0 = min(x0, 0.95), min(y0, GOAL[0] - 0.05)
        ax.fill_between([x0, GOAL[1]], y0, GOAL[0], color="#009E73", alpha=0.12, label="the goal", zorder=0)
        ax.set_xlim(x0, max(x1, GOAL[1] + 0.01))
        ax.set_ylim(y0, y1)
        ax.set_xlabel("mean task delay / utilitarian's" + ("\noff the chart: " + "; ".join(off) if off else ""))
        ax.set_ylabel("std of cumulative delay / utilitarian's")
        ax.set_title(world)
        ax.grid(alpha=0.3)
        ax.legend(frameon=False, fontsize=7, loc="lower right")
    fig.suptitle("Fairness against cost, one point per mechanism and setting (95 % CI)")
    fig.tight_layout()
    return _save(fig, out, "fairness_pareto")
