"""Scenario files (TOML) and the embedded default scenario, validated with clear errors."""

from __future__ import annotations

import tomllib
from dataclasses import fields
from pathlib import Path
from typing import Any

from engine.config import SimConfig
from engine.policies import POLICIES

#: The scenario ``karma-sim`` runs with no arguments: the paper's middle warehouse.
DEFAULT_SCENARIO = """
# 10x10 warehouse (12x12 with the border), 30 robots, 100 steps, the paper's four policies
policies = ["token_passing", "egoistic", "utilitarian", "karma"]
seeds = "41-45"
grid = 10
agents = 30
ticks = 100
"""


class ScenarioError(ValueError):
    """A scenario file or option that cannot be used, with the reason."""


def parse_seeds(spec: Any) -> list[int]:
    """Seeds from "41-45,50", a list of ints, or one int."""
    if isinstance(spec, bool):
        raise ScenarioError(f"seeds must be integers, got {spec!r}")
    if isinstance(spec, int):
        spec = [spec]
    if isinstance(spec, list):
        if not spec or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in spec):
            raise ScenarioError(f"seeds must be a non-empty list of non-negative integers, got {spec!r}")
        return list(spec)
    if not isinstance(spec, str):
        raise ScenarioError(f"seeds must be a list, a number or a text like '41-45,50', got {spec!r}")
    out: list[int] = []
    for part in spec.split(","):
        part = part.strip()
        try:
            if "-" in part:
                lo, hi = part.split("-", 1)
                a, b = int(lo), int(hi)
                if b < a or a < 0:
                    raise ValueError
                out.extend(range(a, b + 1))
            else:
                a = int(part)
                if a < 0:
                    raise ValueError
                out.append(a)
        except ValueError:
            raise ScenarioError(f"bad seed list {spec!r}: use numbers and ranges like 41-45,50") from None
    if len(out) > 100_000:
        raise ScenarioError(f"seed list {spec!r} is too long")
    return out


def parse_policies(spec: Any) -> list[str]:
    """Policies from "karma,egoistic", "all", or a list."""
    if isinstance(spec, str):
        spec = list(POLICIES) if spec.strip() == "all" else [p.strip() for p in spec.split(",")]
    if not isinstance(spec, list) or not spec:
        raise ScenarioError(f"policies must be a non-empty list, got {spec!r}")
    for p in spec:
        if p not in POLICIES:
            raise ScenarioError(f"unknown policy {p!r} (choose from {', '.join(POLICIES)}, or all)")
    return list(dict.fromkeys(spec))


def load_scenario(text: str, origin: str = "scenario") -> tuple[dict[str, Any], list[str], list[int]]:
    """(config fields, policies, seeds) from TOML text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{origin}: not valid TOML: {exc}") from None
    known = {f.name for f in fields(SimConfig)} - {"policy", "seed"}
    policies = parse_policies(data.pop("policies", data.pop("policy", ["karma"])))
    seeds = parse_seeds(data.pop("seeds", data.pop("seed", [41])))
    unknown = sorted(set(data) - known)
    if unknown:
        raise ScenarioError(f"{origin}: unknown key(s) {', '.join(unknown)}; "
                            f"known: policies, seeds, {', '.join(sorted(known))}")
    if "max_balance" in data and data["max_balance"] == "none":
        data["max_balance"] = None
    try:
        SimConfig(**data, policy=policies[0], seed=seeds[0])
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{origin}: {exc}") from None
    return data, policies, seeds


def load_scenario_file(path: str) -> tuple[dict[str, Any], list[str], list[int]]:
    """A scenario from a TOML file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"scenario file {path} is not UTF-8 text") from None
    return load_scenario(text, origin=str(path))
