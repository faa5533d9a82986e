"""The shape of the house (benchmarks/shape.py measures it): a README for users, no room too big,
imports one way, and every package folder installed."""

from __future__ import annotations

import importlib.util
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("shape", ROOT / "benchmarks" / "shape.py")
shape = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(shape)
REPORT = shape.report(10_000)


def test_the_readme_is_for_users_and_short():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 300, f"README.md has {len(lines)} lines; measurements and research go to docs/"


def test_no_class_is_over_400_lines():
    big = [(n, what) for n, what in REPORT["largest"] if what.split(": ")[1].startswith("class ") and n > 400]
    assert big == []


def test_no_module_imports_round_a_cycle():
    assert REPORT["cycles"] == []


def test_imports_go_down_the_layers_only():
    assert REPORT["upward"] == []
    protocol = {b for a, bs in REPORT["edges"].items() if a.startswith("protocol") for b in bs}
    assert {b.split(".")[0] for b in protocol} <= {"engine", "protocol"}
    viz_users = {a for a, bs in REPORT["edges"].items() for b in bs if b.startswith("viz") and not a.startswith("viz")}
    assert all(a.endswith(".cli") for a in viz_users), viz_users  # only programs choose a viewer


def test_every_package_folder_is_installed():
    """A sub-package missing from pyproject's list would be missing from the wheel (and from users)."""
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]
    listed, dirs = set(tool["packages"]), tool["package-dir"]
    found = set()
    for package, folder in dirs.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder)
            found.add(".".join([package, *rel.parts]))
    assert found - listed == set()
