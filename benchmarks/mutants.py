"""Bugs that matter, planted one at a time: each must make the default test suite fail.

Every mutant below is a one-line (or one-idea) bug that once passed the whole default suite
(issue 10), or, in the trust layer's checks, every in-process test (issue 25, point 9). The
script copies the tracked tree into a scratch folder, plants one mutant, runs
the default suite there (``pytest -x``, the scratch tree first on the path, so that the
processes the tests start run the mutant too) and says whether a test caught it.

    python benchmarks/mutants.py              # every mutant
    python benchmarks/mutants.py dedup torn   # some of them
    python benchmarks/mutants.py --list

Runs the unmutated tree first (it must pass). Exits 1 if a mutant survives, 2 if the
baseline fails. For the general mutation run over whole modules see benchmarks/mutation.py.
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parent.parent


class Mutant(NamedTuple):
    """A planted bug: in ``path``, each ``old`` text replaced by its ``new`` (exactly once each)."""

    name: str
    what: str
    path: str
    edits: tuple[tuple[str, str], ...]


MUTANTS = [
    Mutant("carried-returned", "a carried task of a stopped agent reported as returned instead of lost",
           "coordinator/faults.py", (("            if task.picked is None:\n                task.agent, task.assigned",
                                     "            if True:\n                task.agent, task.assigned"),)),
    Mutant("next-cell", "a stopped robot's next route cell not blocked",
           "coordinator/faults.py", (("                cells.append(tr.cells[k + 1])", "                pass"),)),
    Mutant("ghost-collision", "a collision with a stopped robot no longer reported",
           "engine/safety.py", (("        if stopped and (x, y) in stopped:", "        if False:"),)),
    Mutant("bound", "the safety bound off by one (< size → <= size)",
           "engine/safety.py", (("0 <= x < width and 0 <= y < height", "0 <= x <= width and 0 <= y <= height"),)),
    Mutant("old-version", "the codec accepting older protocol versions",
           "protocol/codec.py", (("    if msg.v != PROTOCOL_VERSION:", "    if msg.v > PROTOCOL_VERSION:"),)),
    Mutant("foreign-run", "the foreign-run filter removed",
           "protocol/gate.py", (("        if run is not None and msg.run != run:", "        if False:"),)),
    Mutant("dedup", "duplicate detection disabled",
           "protocol/gate.py", (("        if key in seen:\n            return False",
                                      "        if False:\n            return False"),)),
    Mutant("newline", "a journal line without its newline accepted",
           "coordinator/journal.py", (("        if torn:\n            break  # complete JSON",
                                       "        if False:\n            break  # complete JSON"),)),
    Mutant("torn", "the torn tail not cut on resume",
           "coordinator/journal.py", (("            self._fh.truncate(truncate_to)\n", ""),)),
    Mutant("threshold", "the Karma decision threshold's sign flipped",
           "engine/policies.py", (("    if diff > terms.threshold:", "    if diff > -terms.threshold:"),
                                  ("    if diff < terms.threshold:", "    if diff < -terms.threshold:"))),
    # issue 25, point 9: the trust layer's checks, each of which once passed the tests with its bug
    Mutant("key-shape", "a broadcast's sender not checked against the key it came on",
           "protocol/gate.py", (("        if named != msg.sender:",
                                 "        if named != msg.sender and not key.endswith(\"/all\"):"),)),
    Mutant("sender-range", "the identities of the run off by one: one id past the last taken as a member",
           "protocol/gate.py", (("return 0 <= sender <= (self.dims.agents",
                                 "return 0 <= sender <= 1 + (self.dims.agents"),)),
    Mutant("empty-run", "a message with an empty run id taken as this run's",
           "protocol/gate.py", (("        if run is not None and msg.run != run:",
                                 "        if run is not None and msg.run and msg.run != run:"),)),
    Mutant("audit-version", "the audit not comparing a State's route version",
           "coordinator/audit.py", (("st.remaining, st.version) != (cell", "st.remaining, tr.version) != (cell"),)),
    Mutant("audit-delivery", "the audit not comparing whether a State stands at its delivery",
           "coordinator/audit.py", (("st.min_task, st.at_delivery)", "st.min_task, want[4])"),)),
    Mutant("interlock-ghost", "the interlock letting a route drive into a stopped robot's cell",
           "coordinator/faults.py", (("            if c in at or c in state.ghost_cells:",
                                      "            if c in at:"),)),
    Mutant("blocked-delivery", "a task whose delivery cell a stopped robot blocks neither cancelled nor lost",
           "coordinator/faults.py", (("if task.pickup in state.ghost_cells or task.delivery in state.ghost_cells:",
                                      "if task.pickup in state.ghost_cells:"),)),
    Mutant("journal-repeat", "the journal accepting a repeated (or earlier) tick",
           "coordinator/journal.py", (("            if item.record.tick != want:",
                                       "            if item.record.tick > want:"),)),
    Mutant("row-late", "the right of way claimed one tick late",
           "engine/traffic/right_of_way.py", (("tick - since[a] >= after", "tick - since[a] > after"),)),
]


def tracked(root: Path) -> list[str]:
    """The files git tracks (what a fresh clone has), or everything but caches if not a checkout."""
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=root, check=True, capture_output=True).stdout
        return [p for p in out.decode().split("\0") if p]
    except (OSError, subprocess.CalledProcessError):
        skip = {".venv", ".git", "__pycache__", ".pytest_cache"}
        return [str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and not skip & set(p.parts)]


def copy(files: list[str], tree: Path) -> None:
    """Copy the tracked files into a scratch tree."""
    for rel in files:
        (tree / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, tree / rel)


#: Put first on the path of every process a scratch run starts (as its sitecustomize): karma_dmapf
#: and each of its layers from the scratch tree.
BOOT = """import sys
from importlib.util import spec_from_file_location

MAPPING = {mapping!r}


class ScratchTree:
    @staticmethod
    def find_spec(fullname, path=None, target=None):
        folder = MAPPING.get(fullname)
        if folder is None:
            return None
        return spec_from_file_location(fullname, folder + "/__init__.py", submodule_search_locations=[folder])


sys.meta_path.insert(0, ScratchTree)
"""


def importable(tree: Path, boot: Path) -> dict[str, str]:
    """The environment in which ``tree`` is the package karma_dmapf, for pytest and every process
    its tests start; checked (a mutant planted in a tree nobody imports is caught by nothing)."""
    # An editable install maps each layer (karma_dmapf.engine -> engine/, pyproject's package-dir)
    # after the path has been searched: with only the scratch tree on the path, karma_dmapf came
    # from it but every layer from the checkout, and no mutant was ever run.
    dirs = tomllib.loads((tree / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    boot.mkdir(exist_ok=True)
    (boot / "sitecustomize.py").write_text(BOOT.format(mapping={name: str(tree / d) for name, d in dirs.items()}))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(boot), str(tree)]), PYTHONDONTWRITEBYTECODE="1")
    probe = "import karma_dmapf.coordinator.faults as f, karma_dmapf.engine.search as s; print(f.__file__, s.__file__)"
    out = subprocess.run([sys.executable, "-c", probe], cwd=tree, env=env, capture_output=True, text=True).stdout
    if not all(Path(f).is_relative_to(tree) for f in out.split()) or not out.split():
        raise SystemExit(f"the scratch tree {tree} is not what karma_dmapf imports ({out.strip() or 'nothing'})")
    return env


def plant(tree: Path, mutant: Mutant) -> None:
    """Apply a mutant's edits; each old text must occur exactly once (else the list is stale)."""
    path = tree / mutant.path
    text = path.read_text()
    for old, new in mutant.edits:
        if text.count(old) != 1:
            raise SystemExit(f"mutant {mutant.name}: {old!r} occurs {text.count(old)} times in {mutant.path}")
        text = text.replace(old, new)
    path.write_text(text)


def caught(tree: Path, jobs: str, extra: list[str]) -> tuple[bool, str, float]:
    """Run the default suite in ``tree``: whether it failed, the first failing test, seconds."""
    env = importable(tree, tree.parent / "boot")
    t0 = time.monotonic()
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-n", jobs, *extra]
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    failed = [line.split(" ", 1)[1].split(" - ")[0] for line in proc.stdout.splitlines()
              if line.startswith(("FAILED ", "ERROR "))]
    if proc.returncode != 0 and os.environ.get("MUTANTS_VERBOSE"):
        print(proc.stdout[-6000:], file=sys.stderr)
    return proc.returncode != 0, (failed[0] if failed else ""), time.monotonic() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="mutants to plant (default: all)")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--jobs", default="2", help="pytest-xdist workers (default 2)")
    ap.add_argument("--pytest", default="",
                    help="extra pytest arguments, e.g. a test selection or \"-m 'not processes'\"")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the unmutated run (which must pass, or no mutant's failure means anything)")
    args = ap.parse_args()
    if args.list:
        for mu in MUTANTS:
            print(f"{mu.name:18} {mu.what}")
        return 0
    unknown = set(args.names) - {mu.name for mu in MUTANTS}
    if unknown:
        ap.error(f"unknown mutants: {', '.join(sorted(unknown))} (see --list)")
    chosen = [mu for mu in MUTANTS if not args.names or mu.name in args.names]
    files = tracked(ROOT)
    survivors = 0
    print(f"{'mutant':18} {'caught':6} {'s':>6}  first failing test")
    if not args.no_baseline:
        with tempfile.TemporaryDirectory(prefix="karma-mutant-") as tmp:
            copy(files, Path(tmp) / "tree")
            failed, first, secs = caught(Path(tmp) / "tree", args.jobs, shlex.split(args.pytest))
        print(f"{'(none)':18} {'-':6} {secs:6.0f}  {first or '-'}", flush=True)
        if failed:
            print(f"the unmutated tree fails ({first or 'see pytest'}): fix that first "
                  "(MUTANTS_VERBOSE=1 shows pytest's report)", file=sys.stderr)
            return 2
    for mu in chosen:
        with tempfile.TemporaryDirectory(prefix="karma-mutant-") as tmp:
            tree = Path(tmp) / "tree"
            copy(files, tree)
            plant(tree, mu)
            ok, first, secs = caught(tree, args.jobs, shlex.split(args.pytest))
        survivors += not ok
        print(f"{mu.name:18} {'yes' if ok else 'NO':6} {secs:6.0f}  {first or '-'}", flush=True)
    print(f"{len(chosen) - survivors} of {len(chosen)} caught")
    return 1 if survivors else 0


if __name__ == "__main__":
    sys.exit(main())
