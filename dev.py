#!/usr/bin/env python3
"""Set up a local virtual environment (once) and run the simulator or the test suite.

    python3 dev.py sim [karma-sim options]   # the main job: the embedded default scenario
    python3 dev.py test [pytest options]     # the whole default test suite
    python3 dev.py experiments run NAME      # one of the paper's analyses (see analyses/)

Only Python >= 3.11 is needed; everything else is installed into ./.venv from the package
registry. The environment is reinstalled when pyproject.toml changes.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / ("python.exe" if os.name == "nt" else "python")
#: the other simulator the embedding API is shown in (tests/test_fleet.py)
POGEMA = "pogema==1.4.0"


def ensure(extras: str) -> None:
    """Create .venv and install the project with the given extras, unless already done."""
    if sys.version_info < (3, 11):  # noqa: UP036 - say so clearly when run by an old Python
        sys.exit(f"dev.py: Python 3.11 or newer is needed, this is {sys.version.split()[0]}")
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes() + extras.encode()).hexdigest()[:16]
    stamp = VENV / f".installed-{digest}"
    if stamp.exists():
        return
    if not PY.exists():
        print("dev.py: creating .venv", file=sys.stderr)
        venv.EnvBuilder(with_pip=True).create(VENV)
    print(f"dev.py: installing karma-dmapf[{extras}] into .venv", file=sys.stderr)
    subprocess.run([str(PY), "-m", "pip", "install", "--quiet", "--upgrade", "pip"], check=True)
    subprocess.run([str(PY), "-m", "pip", "install", "--quiet", "-e", f".[{extras}]"], cwd=ROOT, check=True)
    if "pogema" in extras.split(","):
        # POGEMA pins numpy <= 1.26 and an old pydantic that it does not need; it runs on ours
        subprocess.run([str(PY), "-m", "pip", "install", "--quiet", "--no-deps", POGEMA], cwd=ROOT, check=True)
    stamp.touch()


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("sim", "test", "experiments"):
        print(__doc__.strip(), file=sys.stderr)
        return 2
    cmd, rest = argv[0], argv[1:]
    if cmd == "sim":
        ensure("dev,viz")
        return subprocess.call([str(BIN / "karma-sim"), *rest], cwd=ROOT)
    if cmd == "experiments":
        ensure("dev,viz")
        return subprocess.call([str(BIN / "karma-experiments"), *rest], cwd=ROOT)
    ensure("dev,viz,pogema")
    jobs = os.environ.get("KARMA_TEST_JOBS", str(max(1, min(os.cpu_count() or 1, 4))))
    # loadgroup: tests that share one costly module fixture (a wheel, an image) run on one worker
    return subprocess.call([str(PY), "-m", "pytest", "-n", jobs, "--dist", "loadgroup", "-q", *rest], cwd=ROOT)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
