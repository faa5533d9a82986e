"""Quick start: what a user's first run costs in a fresh process, against a second run in the same one.

One Karma run on the paper's 10x10 square with 30 robots, T = 100 (the default scenario's world),
timed from the call (the interpreter and the package imported) to its result, in fresh
processes; then ``karma-sim --help``. Each figure is the median over the fresh processes. They
run with their bytecode cached, as an installed copy has it (pip writes it): in a folder of
their own, filled by one untimed process first, even where PYTHONDONTWRITEBYTECODE is set
(compiling the sources anew costs every process about 0.1 s).

    python benchmarks/quick_start.py                 # the default: kernels where they repay
    python benchmarks/quick_start.py --modes auto,compiled,python --runs 7
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: use_compiled's argument per mode: the default choice, kernels on every floor (how every
#: process ran before the choice), Python only
MODES = {"auto": None, "compiled": True, "python": False}


def child(mode: str) -> None:
    """One fresh process: the first and the second run, wall and CPU seconds, as JSON."""
    from karma_dmapf.engine.config import SimConfig
    from karma_dmapf.engine.search import use_compiled
    from karma_dmapf.sim.run import simulate

    use_compiled(MODES[mode])
    cfg = SimConfig(policy="karma", grid=10, agents=30, ticks=100, seed=41)
    out = {}
    for run in ("first", "second"):
        w, c = time.perf_counter(), time.process_time()
        simulate(cfg)
        out[run], out[run + "_cpu"] = time.perf_counter() - w, time.process_time() - c
    out["numba"] = "numba" in sys.modules
    print(json.dumps(out))


#: the children's environment: bytecode cached in a folder of this benchmark's (see the docstring)
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
ENV["PYTHONPYCACHEPREFIX"] = os.path.join(tempfile.gettempdir(), "karma-dmapf-quick-start-pyc")


def fresh(mode: str) -> dict:
    """:func:`child` in a new interpreter."""
    proc = subprocess.run([sys.executable, __file__, "--child", mode], capture_output=True, text=True, check=True,
                          env=ENV)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def scipy_import() -> float:
    """Seconds a fresh process spends importing scipy.optimize (the first assignment's), the package loaded."""
    code = ("import time, karma_dmapf.sim.run; t = time.perf_counter(); import scipy.optimize;"
            "print(time.perf_counter() - t)")
    return float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                                env=ENV).stdout)


def help_seconds() -> float:
    """Wall seconds of ``karma-sim --help``, interpreter start included."""
    exe = Path(sys.executable).with_name("karma-sim")
    cmd = [str(exe)] if exe.exists() else [shutil.which("karma-sim") or "karma-sim"]
    t0 = time.perf_counter()
    subprocess.run([*cmd, "--help"], check=True, stdout=subprocess.DEVNULL, env=ENV)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="fresh processes per figure (the median is shown)")
    ap.add_argument("--modes", default="auto", help=f"comma separated, of {', '.join(MODES)}")
    ap.add_argument("--child", choices=MODES, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child)
        return 0
    fresh("compiled")  # fills the bytecode cache and numba's, untimed
    help_seconds()
    print(f"10x10 / 30 robots / T = 100, Karma, seed 41; medians of {args.runs} fresh processes "
          f"(load average {os.getloadavg()[0]:.1f})")
    print(f"{'mode':9} {'first run s':>11} {'second s':>9} {'first CPU':>10} {'second CPU':>11}  numba loaded")
    for mode in args.modes.split(","):
        rows = [fresh(mode) for _ in range(args.runs)]

        def med(key: str, rows: list = rows) -> float:
            return statistics.median(r[key] for r in rows)

        loaded = {r["numba"] for r in rows}
        print(f"{mode:9} {med('first'):11.2f} {med('second'):9.2f} {med('first_cpu'):10.2f} "
              f"{med('second_cpu'):11.2f}  {'yes' if loaded == {True} else 'no' if loaded == {False} else 'some'}")
    print(f"of a first run, importing scipy.optimize (the first assignment): "
          f"{statistics.median(scipy_import() for _ in range(args.runs)):.2f} s")
    print(f"karma-sim --help: {statistics.median(help_seconds() for _ in range(args.runs)):.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
