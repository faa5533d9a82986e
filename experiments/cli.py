"""``karma-experiments``: run the paper's analyses, with figures and a report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from karma_dmapf.cli.options import OneLineParser, positive_int
from karma_dmapf.experiments.runner import run_experiment
from karma_dmapf.experiments.spec import ExperimentError, load, with_seeds
from karma_dmapf.sim.scenario import ScenarioError, parse_seeds

ANALYSES = Path(__file__).resolve().parent.parent / "analyses"


def make_figures(exp, records, out: Path) -> list[Path]:
    """The experiment's figures (PNG and PDF) under out/figures."""
    from karma_dmapf.experiments import figures  # matplotlib: only to draw

    fig_dir = out / "figures"
    if exp.kind == "efficiency":
        return figures.efficiency(records, exp.labels, fig_dir)
    if exp.kind == "distribution":
        return figures.distribution(records, exp.labels, fig_dir)
    if exp.kind == "tau":
        return figures.tau(records, exp.labels, fig_dir)
    if exp.kind == "throughput":
        return figures.throughput(records, exp.labels, fig_dir)
    return figures.fairness(records, fig_dir) + figures.pareto(records, fig_dir)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``karma-experiments``."""
    p = OneLineParser(prog="karma-experiments", description="Run an experiment file; write runs, figures, report.")
    sub = p.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", help="run (or resume) an experiment, then write figures and report")
    run.add_argument("file", help="experiment TOML, or the name of a shipped analysis")
    run.add_argument("--out", help="output folder (default: results/<name>)")
    run.add_argument("--jobs", type=positive_int, help="parallel processes (default: all cores)")
    run.add_argument("--seeds", help="override the seeds, e.g. 41-43")
    run.add_argument("--fresh", action="store_true", help="forget cached runs")
    run.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None)
    sub.add_parser("list", help="list the shipped analyses")
    args = p.parse_args(argv)
    if args.cmd == "list":
        for f in sorted(ANALYSES.glob("*.toml")):
            exp = load(f)
            print(f"{f.stem:16} {exp.kind:12} {len(exp.runs):5} runs  {exp.title}")
        return 0
    path = Path(args.file)
    if not path.exists() and (ANALYSES / f"{args.file}.toml").exists():
        path = ANALYSES / f"{args.file}.toml"
    try:
        exp = load(path)
        if args.seeds:
            exp = with_seeds(exp, parse_seeds(args.seeds))
    except (ExperimentError, ScenarioError) as exc:
        p.error(str(exc))
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        p.error("the figures need matplotlib: pip install 'karma-dmapf[experiments]' (python3 dev.py has it)")
    from karma_dmapf.experiments import report

    out = Path(args.out) if args.out else Path("results") / exp.name
    try:
        records = run_experiment(exp, out, jobs=args.jobs, progress=args.progress, fresh=args.fresh)
    except KeyboardInterrupt:
        sys.stderr.write(f"karma-experiments: interrupted; finished runs are kept in {out}\n")
        return 130
    except OSError as exc:
        p.error(f"cannot write to {out}: {exc.strerror or exc}")
    figs = make_figures(exp, records, out)
    rep = report.write(exp, records, figs, out)
    print(f"{len(records)} runs in {out / 'runs.jsonl'}; report {rep}; figures in {out / 'figures'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
