"""Scenario files (TOML) and the embedded default scenario, validated with clear errors."""

from __future__ import annotations

import os
import tomllib
from typing import Any

from karma_dmapf.cli.files import InputFileError, map_spec, read_text
from karma_dmapf.engine.config import SETTINGS, SimConfig
from karma_dmapf.engine.policies import POLICIES

#: The scenario ``karma-sim`` runs with no arguments: the paper's middle warehouse.
DEFAULT_SCENARIO = """
# 10x10 warehouse (12x12 with the border), 30 robots, 100 steps, the paper's four policies
policies = ["token_passing", "egoistic", "utilitarian", "karma"]
seeds = "41-45"
grid = 10
agents = 30
ticks = 100
"""


#: The most seeds one list may name.
MAX_SEEDS = 100_000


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
        lo, dash, hi = part.strip().partition("-")
        try:
            a, b = int(lo), int(hi if dash else lo)
        except ValueError:
            a = b = -1
        if a < 0 or b < a:
            raise ScenarioError(f"bad seed list {spec!r}: use numbers and ranges like 41-45,50")
        if len(out) + b - a + 1 > MAX_SEEDS:  # bounded before it is expanded
            raise ScenarioError(f"seed list {spec!r} names more than {MAX_SEEDS} seeds")
        out.extend(range(a, b + 1))
    return out


#: The most robots one run may stop.
MAX_STOPS = 10_000


def parse_stops(spec: Any) -> dict[int, list[int | tuple[int, int]]]:
    """Robots stopped for good: "29:2,40:7" (TICK:AGENT) or a list of [tick, agent] pairs, as
    ``{tick: [agent, ...]}``; a run's result lists them back as ``stopped``. TICK:AGENT:AFTER (a
    triple in a list) is a process that died within the tick, after its message numbered AFTER,
    as a result's ``stopped`` entry [agent, tick, after] of a run of processes says; it comes back
    as ``(agent, after)`` in the tick's list."""
    if isinstance(spec, str):
        pairs = []
        for part in filter(None, (p.strip() for p in spec.split(","))):
            fields = [f.strip() for f in part.split(":")]
            if len(fields) not in (2, 3) or not all(f.isdigit() for f in fields):
                raise ScenarioError(f"bad stop {part!r}: use TICK:AGENT (e.g. 29:2) or TICK:AGENT:AFTER")
            pairs.append([int(f) for f in fields])
    elif isinstance(spec, list) and all(isinstance(p, list) and len(p) in (2, 3) for p in spec):
        pairs = spec
    else:
        raise ScenarioError(f"stops must be a text like '29:2,40:7' or a list of [tick, agent] pairs, got {spec!r}")
    if len(pairs) > MAX_STOPS:
        raise ScenarioError(f"at most {MAX_STOPS} stops, got {len(pairs)}")
    out: dict[int, list[int | tuple[int, int]]] = {}
    named: set[int] = set()
    for pair in pairs:
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in pair) or min(pair) < 1:
            raise ScenarioError(f"a stop is a tick and an agent (and a message number), each at least 1, "
                                f"got {pair!r}")
        tick, agent = pair[0], pair[1]
        if agent in named:
            raise ScenarioError(f"agent {agent} is stopped twice")
        named.add(agent)
        out.setdefault(tick, []).append(agent if len(pair) == 2 else (agent, pair[2]))
    return out


def check_stops(stops: dict[int, list[int | tuple[int, int]]], ticks: int, agents: int) -> None:
    """Raise ScenarioError unless every stop names a tick of the run and one of its robots."""
    for tick, who in stops.items():
        if tick > ticks:
            raise ScenarioError(f"a stop at tick {tick}, after the run's last tick {ticks}")
        for a in who:
            a = a if isinstance(a, int) else a[0]
            if a > agents:
                raise ScenarioError(f"a stop of agent {a}, but the run has {agents} agents")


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


def load_scenario(text: str, origin: str = "scenario",
                  base: str | None = None) -> tuple[dict[str, Any], list[str], list[int]]:
    """(config fields, policies, seeds) from TOML text (a map file is looked for beside ``base``); a
    ``stops`` key comes back among the fields, as :func:`parse_stops` reads it, for the caller to take out."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{origin}: not valid TOML: {exc}") from None
    known = set(SETTINGS) - {"policy", "seed"}
    policies = parse_policies(data.pop("policies", data.pop("policy", ["karma"])))
    seeds = parse_seeds(data.pop("seeds", data.pop("seed", [41])))
    stops = parse_stops(data.pop("stops")) if "stops" in data else None
    unknown = sorted(set(data) - known)
    if unknown:
        raise ScenarioError(f"{origin}: unknown key(s) {', '.join(unknown)}; "
                            f"known: policies, seeds, stops, {', '.join(sorted(known))}")
    if "max_balance" in data and data["max_balance"] == "none":
        data["max_balance"] = None
    if "map" in data:
        if not isinstance(data["map"], str):
            raise ScenarioError(f"{origin}: map must be a map name or file, got {data['map']!r}")
        try:
            data["map"] = map_spec(data["map"], base=base)
        except InputFileError as exc:
            raise ScenarioError(f"{origin}: {exc}") from None
    try:
        cfg = SimConfig(**data, policy=policies[0], seed=seeds[0])
        if stops is not None:
            check_stops(stops, cfg.ticks, cfg.agents)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{origin}: {exc}") from None
    if stops is not None:
        data["stops"] = stops
    return data, policies, seeds


def load_scenario_file(path: str) -> tuple[dict[str, Any], list[str], list[int]]:
    """A scenario from a TOML file."""
    try:
        text = read_text(path, "scenario file")
    except InputFileError as exc:
        raise ScenarioError(str(exc)) from None
    return load_scenario(text, origin=str(path), base=os.path.dirname(os.path.abspath(path)))
