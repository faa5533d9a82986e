"""The mutation run: mutmut over the code whose bugs are the costly ones — the safety checker,
the decision and payment rules, the wire protocol and the coordinator's journal — against the
in-process tests that cover them. Prints mutmut's tally per file and every surviving mutant
(its name and the changed line), so that each one is either killed by a new test or shown to
be harmless.

    python benchmarks/mutation.py                  # needs mutmut: pip install -e '.[mutation]'
    python benchmarks/mutation.py --children 2 --keep /tmp/mutation   # keep the work folder

    python benchmarks/mutation.py --only protocol/gate.py coordinator/audit.py   # some targets only

It works on a scratch copy of the tracked tree (mutmut writes a mutants/ folder next to the
code) with the configuration below appended to that copy's pyproject.toml. In the copy each
layer lies in the package folder it is installed as (engine/ in karma_dmapf/engine/, as
pyproject's package-dir maps it), so that mutmut's module names are the ones the tests import
and its mutants/ copy, not the checkout, is what they import. The process-level tests are left
out: their processes import the installed code, not mutmut's copy.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from mutants import ROOT, tracked  # noqa: E402

TARGETS = ["engine/safety.py", "engine/policies.py", "engine/karma.py", "protocol/*", "coordinator/journal.py",
           "coordinator/audit.py", "coordinator/faults.py"]
TESTS = ["tests/test_safety.py", "tests/test_protocol.py", "tests/test_checks.py", "tests/test_journal.py",
         "tests/test_negotiation.py",
         "tests/test_karma.py", "tests/test_turn.py", "tests/test_brains.py", "tests/test_fuzz.py",
         "tests/test_keystore.py",
         # the trust layer's: the gate, the audit, the fault handling (issue 25, point 9)
         "tests/test_admission.py", "tests/test_wire_gate.py", "tests/test_route_continuity.py", "tests/test_lies.py",
         "tests/test_faults.py::test_stopped_agents_block_their_cells_and_the_rest_goes_on",
         "tests/test_faults.py::test_a_stopped_agents_carried_task_is_lost_and_the_one_it_drove_to_goes_back",
         "tests/test_faults.py::test_a_stopped_robot_blocks_its_cell_and_the_next_cell_of_its_route"]
PACKAGE = "karma_dmapf"


def layers() -> dict[str, str]:
    """Each top-level folder that is a subpackage of karma_dmapf -> its folder inside the package."""
    dirs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    return {folder: name.replace(".", "/") for name, folder in dirs.items() if name != PACKAGE}


def packaged(rel: str, moved: dict[str, str]) -> str:
    """Where a tracked file lies in the scratch copy: a layer's files inside the package folder."""
    top, _, rest = rel.partition("/")
    return f"{moved[top]}/{rest}" if rest and top in moved else rel


def config(targets: list[str], tests: list[str], moved: dict[str, str]) -> str:
    """The [tool.mutmut] table for the scratch copy."""
    def toml(items: list[str]) -> str:
        return "[" + ", ".join(f'"{x}"' for x in items) + "]"

    return (f"\n[tool.mutmut]\nsource_paths = {toml([PACKAGE])}\n"
            f"only_mutate = {toml([packaged(t, moved) for t in targets])}\n"
            # the long sweeps cover the safety checker only as a whole; its own tests kill its mutants
            f'pytest_add_cli_args = ["-p", "no:xdist", "-p", "no:cacheprovider", "-q", "-k", '
            f'"not no_violation_and_no_starving and not v1_step_order_is_safe"]\n'
            f"pytest_add_cli_args_test_selection = {toml(tests)}\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--children", type=int, default=2, help="mutants tested at once (default 2)")
    ap.add_argument("--keep", metavar="DIR", help="work in DIR (kept) instead of a temporary folder")
    ap.add_argument("--only", nargs="+", metavar="PATH", help="mutate these files (or globs) instead of TARGETS")
    args = ap.parse_args()
    if importlib.util.find_spec("mutmut") is None:
        print("benchmarks/mutation.py needs mutmut: pip install -e '.[mutation]'", file=sys.stderr)
        return 2
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="karma-mutation-"))
    if work.exists() and any(work.iterdir()) and not (work / "mutants").exists():
        print(f"benchmarks/mutation.py: {work} is not empty and holds no earlier mutation run", file=sys.stderr)
        return 2
    moved = layers()
    files = tracked(ROOT)
    for rel in files:
        dest = work / packaged(rel, moved)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, dest)
    # a test file not in this tree (a run of an older checkout) would stop pytest before any mutant
    tests = [t for t in TESTS if t.split("::")[0] in files]
    for t in sorted(set(TESTS) - set(tests)):
        print(f"benchmarks/mutation.py: {t} is not in the tree, left out", file=sys.stderr)
    with open(work / "pyproject.toml", "a", encoding="utf-8") as fh:
        fh.write(config(args.only or TARGETS, tests, moved))
    mutmut = [sys.executable, "-m", "mutmut"]
    t0 = time.monotonic()
    try:
        subprocess.run(mutmut + ["run", "--max-children", str(args.children)], cwd=work, check=False,
                       stdout=subprocess.DEVNULL)
        listing = subprocess.run(mutmut + ["results", "--all", "true"], cwd=work, capture_output=True,
                                 text=True).stdout
        print(f"mutmut over {', '.join(args.only or TARGETS)}: {time.monotonic() - t0:.0f} s, "
              f"{args.children} children")
        report(work, mutmut, listing)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    return 0


def report(work: Path, mutmut: list[str], listing: str) -> None:
    """The tally per file and status, and each survivor's changed line."""
    rows = [re.match(r"\s*(\S+): (.+)$", line) for line in listing.splitlines()]
    rows = [(m.group(1), m.group(2).strip()) for m in rows if m]
    per: Counter[tuple[str, str]] = Counter()
    for name, status in rows:
        # karma_dmapf.engine.safety.x_check_tick__mutmut_3, karma_dmapf.protocol.gate.xǁGateǁ…
        per[(name.split(".x")[0].removeprefix(PACKAGE + "."), status)] += 1
    files = sorted({f for f, _ in per})
    statuses = sorted({s for _, s in per})
    print(f"{'module':28} " + " ".join(f"{s:>10}" for s in statuses))
    for f in files:
        print(f"{f:28} " + " ".join(f"{per[(f, s)]:10d}" for s in statuses))
    total = Counter(s for _, s in rows)
    print(f"{'all':28} " + " ".join(f"{total[s]:10d}" for s in statuses))
    survivors = [name for name, status in rows if status == "survived"]
    print(f"\n{len(survivors)} surviving mutants:")
    for name in survivors:
        diff = subprocess.run(mutmut + ["show", name], cwd=work, capture_output=True, text=True).stdout
        changed = [line for line in diff.splitlines()
                   if line.startswith(("-", "+")) and not line.startswith(("---", "+++"))]
        print(f"  {name}\n      " + "\n      ".join(changed[:4]))


if __name__ == "__main__":
    sys.exit(main())
