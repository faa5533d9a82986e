"""The package as a user installs it: a wheel built from the repository adds one import name,
karma_dmapf (with its data files), to a fresh environment, and its commands run from anywhere."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: a venv and pip: OS processes; one worker builds the wheel once for all three tests
pytestmark = [pytest.mark.processes, pytest.mark.xdist_group("wheel")]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, set[str], Path]:
    """(the fresh environment's bin, what the install added to its site-packages, the wheel)."""
    tmp = tmp_path_factory.mktemp("wheel")
    # a copy of the checkout, so setuptools' build/ can never carry a module the tree no longer has
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", "build", "dist", "*.egg-info",
                                                              "__pycache__", ".pytest_cache", ".ruff_cache"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(tmp), str(src)],
                   check=True, capture_output=True)
    (wheel,) = tmp.glob("karma_dmapf-*.whl")
    env = tmp / "env"
    venv.EnvBuilder(with_pip=True).create(env)
    py = env / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    before = set(os.listdir(site))
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--no-deps", str(wheel)], check=True,
                   capture_output=True)
    return env / "bin", set(os.listdir(site)) - before, wheel


def test_the_wheel_holds_one_package_and_its_metadata(installed):
    _, _, wheel = installed
    tops = {name.split("/")[0] for name in zipfile.ZipFile(wheel).namelist()}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"karma_dmapf"}


def test_an_install_adds_only_karma_dmapf(installed):
    _, added, _ = installed
    assert {a for a in added if not a.endswith(".dist-info")} == {"karma_dmapf"}, added


def test_the_installed_commands_run_outside_the_repository(installed, tmp_path):
    bin_dir, _, _ = installed
    # the dependencies come from this environment; the package only from the wheel
    deps = sysconfig.get_paths()["purelib"]
    env = {**os.environ, "PYTHONPATH": deps}
    run = subprocess.run([str(bin_dir / "karma-sim"), "--grid", "5", "--agents", "4", "--ticks", "10", "--seeds",
                          "1", "--policy", "karma"], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    assert "karma" in run.stdout
    probe = ("import karma_dmapf, karma_dmapf.engine.maps as m, karma_dmapf.sim.reference as r;"
             "from karma_dmapf.experiments.cli import ANALYSES;"
             "print(karma_dmapf.__file__);"
             "print(m.resolve('kiva').free, len(r.load()), len(list(ANALYSES.glob('*.toml'))))")
    out = subprocess.run([str(bin_dir / "python"), "-c", probe], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    where, figures = out.stdout.strip().splitlines()
    assert str(bin_dir.parent) in where and str(ROOT) not in where
    free, rows, analyses = map(int, figures.split())
    assert free == 1278 and rows == 55 and analyses >= 5
