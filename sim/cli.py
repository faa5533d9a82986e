"""``karma-sim``: run the in-process simulator and print a result table."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from karma_dmapf.cli.options import OneLineParser, add_config_arguments, add_viewer_arguments, positive_int
from karma_dmapf.engine.config import SETTINGS, SimConfig
from karma_dmapf.engine.policies import POLICIES
from karma_dmapf.protocol.codec import record_line
from karma_dmapf.sim.batch import expand, run_many, summary_by_policy
from karma_dmapf.sim.scenario import (
    DEFAULT_SCENARIO,
    ScenarioError,
    check_stops,
    load_scenario,
    load_scenario_file,
    parse_policies,
    parse_seeds,
    parse_stops,
)

TABLE = (
    ("completed", "Completed Tasks", 1),
    ("per tick", "throughput", 3),
    ("A* calls", "A* Calls", 0),
    ("task time", "Avg Task Time (incl. Reallocation) (all agents)", 2),
    ("service", "Avg Service Time (all agents)", 2),
    ("incr. %", "Avg Service Time Increase (%) (all agents)", 1),
    ("delay", "Avg Task Delay (all agents)", 2),
    ("std cum. delay", "Std Cumulative Delay (per agent)", 2),
    ("gini", "Gini Cumulative Delay (per agent)", 3),
    ("violations", "violations", 0),
    ("starving", "starving agents", 0),
    ("stuck", "stuck robots", 0),
    ("wall s", "wall seconds", 2),
)


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = OneLineParser(prog="karma-sim", description=(
        "Run the in-process Karma-MAPF warehouse simulator. With no options it runs the embedded "
        "default scenario (10x10 grid, 30 robots, 100 steps, four policies, seeds 41-45)."))
    p.add_argument("--scenario", metavar="FILE", help="TOML scenario file (keys as the options below)")
    p.add_argument("--policy", "--policies", dest="policies", metavar="P[,P]",
                   help=f"policies, comma separated, or all ({', '.join(POLICIES)})")
    p.add_argument("--seeds", "--seed", dest="seeds", metavar="LIST", help="seeds, e.g. 41-45,50")
    add_config_arguments(p, skip=("policy", "seed"))
    p.add_argument("--json", metavar="FILE", help="write every run's metrics and the summary as JSON")
    p.add_argument("--events", metavar="FILE", help="write the per-tick event record as JSON Lines")
    p.add_argument("--jobs", type=positive_int, default=None, help="parallel processes (default: all cores)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: when stderr is a terminal)")
    p.add_argument("--quiet", action="store_true", help="print no table")
    p.add_argument("--stop", metavar="TICK:AGENT[:AFTER][,...]",
                   help="robots whose process is gone as a tick begins, as a killed process's would be (e.g. "
                        "29:2,40:7; TICK:AGENT:AFTER: it dies within the tick, after its message numbered AFTER); "
                        "the result's 'stopped' lists who was taken out when (scenario files: stops)")
    add_viewer_arguments(p, "PATH", "write a recording: a .rrd file for one run, "
                         "else a folder with one <policy>-seed<seed>.rrd per run")
    return p


def _views(args: argparse.Namespace, configs: list[SimConfig], parser) -> list | None:
    """Where each run's recording goes, checking that the viewer extra is installed."""
    if not (args.record or args.spawn or args.serve or args.connect_viewer):
        return None
    try:
        import rerun  # noqa: F401
    except ImportError:
        parser.error("the Rerun viewer is not installed; install the viz extra: pip install 'karma-dmapf[viz]' "
                     "(python3 dev.py sim installs it)")
    if args.record:
        from pathlib import Path
        path = Path(args.record)
        if len(configs) == 1 and path.suffix == ".rrd":
            targets = [path]
        else:
            if path.suffix == ".rrd":
                parser.error(f"{len(configs)} runs need a folder for --record, not the file {path}")
            try:
                path.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                parser.error(f"cannot create {path}: {exc.strerror or exc}")
            targets = [path / f"{c.policy}-seed{c.seed}.rrd" for c in configs]
        try:
            for t in targets:
                t.parent.mkdir(parents=True, exist_ok=True)
                open(t, "ab").close()
        except OSError as exc:
            parser.error(f"cannot write {args.record}: {exc.strerror or exc}")
        return [("record", str(t)) for t in targets]
    args.jobs = 1  # live views stream one run after the other
    if args.spawn:
        return [("spawn", None)] * len(configs)
    if args.serve:
        return [("serve", None)] * len(configs)
    return [("connect", args.connect_viewer)] * len(configs)


#: live recordings (served or streamed) are kept open until the process ends
LIVE_RECORDINGS: list = []


def rerun_sink(config: SimConfig, view: tuple):
    """A Rerun sink for one run, writing or streaming where ``view`` (from :func:`_views`) says."""
    from karma_dmapf.viz.sink import RerunSink, open_recording  # only with a recording: rerun is optional

    kind, target = view
    name = f"{config.policy}-seed{config.seed}"
    rec = open_recording(name, record=target if kind == "record" else None, spawn=kind == "spawn",
                         serve=kind == "serve", connect=target if kind == "connect" else None)
    if kind != "record":
        LIVE_RECORDINGS.append(rec)
    return RerunSink(rec, batch=kind == "record")


def _settings(args: argparse.Namespace) -> tuple[SimConfig, list[str], list[int], dict[int, list[int]] | None]:
    if args.scenario:
        data, policies, seeds = load_scenario_file(args.scenario)
    else:
        data, policies, seeds = load_scenario(DEFAULT_SCENARIO, "default scenario")
        if any(getattr(args, k.replace("-", "_"), None) is not None
               for k in ("grid", "agents", "ticks", "policies", "seeds")):
            data = {}  # an explicit experiment starts from the model's defaults
            policies, seeds = ["karma"], [41]
    overrides = {name: getattr(args, name) for name in SETTINGS if getattr(args, name, None) is not None}
    data.update(overrides)
    stops = data.pop("stops", None)
    if args.stop is not None:
        stops = parse_stops(args.stop)
    if args.policies is not None:
        policies = parse_policies(args.policies)
    if args.seeds is not None:
        seeds = parse_seeds(args.seeds)
    for k in ("grid", "agents", "ticks", "planning_horizon", "max_iterations"):
        if k in data and isinstance(data[k], float) and data[k].is_integer():
            data[k] = int(data[k])
    try:
        base = SimConfig(**data, policy=policies[0], seed=seeds[0])
        if stops is not None:
            check_stops(stops, base.ticks, base.agents)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(str(exc)) from None
    return base, policies, seeds, stops


def _fmt(s: dict, digits: int) -> str:
    mean, std = s["mean"], s["std"]
    if math.isnan(mean):
        return "n/a"
    if s["n"] > 1:
        return f"{mean:.{digits}f} ({std:.{digits}f})"
    return f"{mean:.{digits}f}"


def _floor(config: SimConfig) -> str:
    if not config.map:
        return f"{config.grid}x{config.grid} grid ({config.size}x{config.size} with border)"
    floor = config.world_map
    return f"map {floor.name} ({floor.width}x{floor.height}, {floor.free} free cells)"


def format_table(summary: dict, base: SimConfig, n_seeds: int) -> str:
    """The result table: one row per policy, mean (std) over seeds."""
    head = ["policy"] + [h for h, _, _ in TABLE]
    rows = [head]
    for policy, s in summary.items():
        rows.append([policy] + [_fmt(s[key], d) for _, key, d in TABLE])
    widths = [max(len(r[c]) for r in rows) for c in range(len(head))]
    lines = [f"{_floor(base)}, {base.agents} agents, "
             f"T = {base.ticks}, {n_seeds} seed(s), "
             + ("lifelong MAPF, " if base.tasks == "lifelong" else f"{base.loop} loop, ")
             + ("4-connected moves, " if base.actions == "4-connected" else "")
             + f"{base.step_order} step order, {base.streams} streams"
             + (f", tau = {base.tau}" if any(POLICIES[p].uses_karma for p in summary) else "")]
    for k, r in enumerate(rows):
        lines.append("  ".join(x.rjust(w) if c else x.ljust(w) for c, (x, w) in enumerate(zip(r, widths))))
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    lines.append("values: mean (population std) over seeds")
    return "\n".join(lines)


def _writable(parser, path: str | None, mode: str = "a"):
    """An open file for ``path`` (None without one), or one line and exit 2 if it cannot be written."""
    if not path:
        return None
    try:
        return open(path, mode, encoding="utf-8")
    except OSError as exc:
        parser.error(f"cannot write {path}: {exc.strerror or exc}")


def write_json(path: str, results, summary) -> None:
    """Every run's row and the summary per policy, as ``--json`` writes them."""
    doc = {"runs": [{"config": r.config.to_dict(), **r.config.profile_row(), **r.row(),
                     "wall_seconds": r.wall_seconds} for r in results],
           "summary": summary}
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1, allow_nan=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``karma-sim``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        base, policies, seeds, stops = _settings(args)
    except ScenarioError as exc:
        parser.error(str(exc))
    configs = expand(base, policies, seeds)
    if base.profile_line() and not args.quiet:
        print(base.profile_line(), flush=True)
    views = _views(args, configs, parser)
    events_fh = _writable(parser, args.events, "w")
    json_fh = _writable(parser, args.json)  # checked now: a long batch must not fail at its end
    if json_fh is not None:
        json_fh.close()

    def write_events(result) -> None:
        # written as each run finishes, so an interrupted batch keeps what it recorded
        if events_fh is not None:
            for rec in result.records:
                events_fh.write(record_line(result.config.policy, result.config.seed, rec))
            events_fh.flush()

    try:
        results = run_many(configs, jobs=args.jobs, keep_records=events_fh is not None, stops=stops,
                           progress=args.progress, on_result=write_events, views=views, make_sink=rerun_sink)
    except KeyboardInterrupt:
        sys.stderr.write("karma-sim: interrupted\n")
        return 130
    finally:
        if events_fh is not None:
            events_fh.close()
    summary = summary_by_policy(results)
    if args.json:
        write_json(args.json, results, summary)
    if not args.quiet:
        print(format_table(summary, base, len(seeds)))
        if args.record:
            print(f"Rerun recording(s) in {args.record}: open with `rerun {args.record}`"
                  + (" (a folder: `rerun <file>.rrd`)" if views and len(views) > 1 else ""))
    bad = sum(len(r.violations) for r in results)
    if bad:
        sys.stderr.write(f"karma-sim: {bad} safety violation(s) recorded\n")
    if args.serve:
        _serve_forever()
    return 0


def _serve_forever() -> None:
    sys.stderr.write("karma-sim: serving the recording(s); press Ctrl-C to stop\n")
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    raise SystemExit(main())
