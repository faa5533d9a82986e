"""Experiment files (TOML): what to run, validated once with clear errors.

    name = "efficiency"            # also the default output folder results/<name>
    kind = "efficiency"            # efficiency | distribution | tau | fairness
    title = "Efficiency against the number of agents (paper Fig. 3)"
    policies = ["token_passing", "egoistic", "utilitarian", "karma"]
    seeds = "41-50"

    [base]                         # any karma-sim setting, for every run
    ticks = 100

    [[scenario]]                   # one or more; list values are swept (cartesian product)
    label = "5x5"
    grid = 5
    agents = [1, 2, 3]
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from karma_dmapf.cli.files import InputFileError, map_spec, read_text
from karma_dmapf.engine.config import SETTINGS, SimConfig
from karma_dmapf.engine.policies import POLICIES
from karma_dmapf.sim.scenario import ScenarioError, parse_policies, parse_seeds

KINDS = ("efficiency", "distribution", "tau", "fairness", "throughput")
KARMA_FIELDS = ("tau", "initial_karma", "payment", "min_balance", "max_balance", "delta_threshold", "delay_credit")
_CONFIG_FIELDS = set(SETTINGS) - {"policy", "seed"}


class ExperimentError(ValueError):
    """An experiment file that cannot be used, and why."""


@dataclass(frozen=True)
class Run:
    """One simulation of an experiment: its scenario label and configuration."""

    label: str
    config: SimConfig

    @property
    def key(self) -> str:
        """Stable identity of the run (its configuration), for the cache."""
        text = json.dumps(self.config.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:20]


@dataclass(frozen=True)
class Experiment:
    """A validated experiment definition."""

    name: str
    kind: str
    title: str
    runs: tuple[Run, ...]
    labels: tuple[str, ...]
    policies: tuple[str, ...]
    source: str


def _product(table: dict[str, Any]) -> list[dict[str, Any]]:
    keys = sorted(table)
    values = [table[k] if isinstance(table[k], list) else [table[k]] for k in keys]
    for k, v in zip(keys, values):
        if not v:
            raise ExperimentError(f"the list for {k!r} is empty")
    return [dict(zip(keys, combo)) for combo in itertools.product(*values)]


def load(path: str | Path) -> Experiment:
    """Read and validate an experiment file."""
    path = Path(path)
    try:
        data = tomllib.loads(read_text(path, "experiment file"))
    except InputFileError as exc:
        raise ExperimentError(str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ExperimentError(f"{path}: not valid TOML: {exc}") from None
    return parse(data, str(path))


def _scenario_runs(k: int, sc: dict, base: dict, policies, seeds, labels: list[str], fail):
    """The label and the runs of the k-th [[scenario]] table: every combination of its listed
    values, per policy and seed (Karma settings swept only for Karma policies)."""
    label = sc.pop("label", f"scenario {k}")
    if not isinstance(label, str):
        fail(f"scenario {k}: label must be text")
    if label in labels:
        fail(f"scenario label {label!r} is used twice")
    try:
        sc_policies = parse_policies(sc.pop("policies")) if "policies" in sc else policies
        sc_seeds = parse_seeds(sc.pop("seeds")) if "seeds" in sc else seeds
    except ScenarioError as exc:
        fail(f"scenario {label!r}: {exc}")
    bad = sorted(set(sc) - _CONFIG_FIELDS)
    if bad:
        fail(f"scenario {label!r}: unknown setting(s) {', '.join(bad)}")
    runs, seen = [], set()
    for combo in _product(sc):
        for policy in sc_policies:
            cfg_fields = {**base, **combo}
            if not POLICIES[policy].uses_karma:
                # Karma settings do not change these policies: sweep them once only.
                for f in KARMA_FIELDS:
                    cfg_fields.pop(f, None)
            for seed in sc_seeds:
                try:
                    run = Run(label, SimConfig(**cfg_fields, policy=policy, seed=seed))
                except (TypeError, ValueError) as exc:
                    fail(f"scenario {label!r}: {exc}")
                if run.key not in seen:
                    seen.add(run.key)
                    runs.append(run)
    return label, runs


def _maps_read(table: dict, folder: str | None, fail) -> dict:
    """A table's ``map`` (one or a list): each map file, beside the experiment file, as its text."""
    if "map" in table:
        value = table["map"]
        try:
            if isinstance(value, list) and all(isinstance(v, str) for v in value):
                table["map"] = [map_spec(v, base=folder) for v in value]
            elif isinstance(value, str):
                table["map"] = map_spec(value, base=folder)
            else:
                fail(f"map must be a map name or file, or a list of them, got {value!r}")
        except InputFileError as exc:
            fail(str(exc))
    return table


def parse(data: dict[str, Any], origin: str = "experiment") -> Experiment:
    """Validate an experiment given as a mapping."""
    def fail(msg: str) -> None:
        raise ExperimentError(f"{origin}: {msg}")

    known = {"name", "kind", "title", "policies", "seeds", "base", "scenario"}
    unknown = sorted(set(data) - known)
    if unknown:
        fail(f"unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    name = data.get("name")
    if not isinstance(name, str) or not name or not all(ch.isalnum() or ch in "-_" for ch in name):
        fail("name must be a short word of letters, digits, - or _")
    kind = data.get("kind")
    if kind not in KINDS:
        fail(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    title = data.get("title", name)
    if not isinstance(title, str):
        fail("title must be text")
    try:
        policies = parse_policies(data.get("policies", ["token_passing", "egoistic", "utilitarian", "karma"]))
        seeds = parse_seeds(data.get("seeds", "41-45"))
    except ScenarioError as exc:
        fail(str(exc))
    base = data.get("base", {})
    if not isinstance(base, dict):
        fail("[base] must be a table")
    bad = sorted(set(base) - _CONFIG_FIELDS)
    if bad:
        fail(f"[base] has unknown setting(s) {', '.join(bad)}")
    scenarios = data.get("scenario")
    if not isinstance(scenarios, list) or not scenarios or not all(isinstance(s, dict) for s in scenarios):
        fail("at least one [[scenario]] table is needed")
    folder = os.path.dirname(os.path.abspath(origin)) if os.path.isfile(origin) else None
    base = _maps_read(dict(base), folder, fail)
    runs: list[Run] = []
    labels: list[str] = []
    for k, sc in enumerate(scenarios, 1):
        label, sc_runs = _scenario_runs(k, _maps_read(dict(sc), folder, fail), base, policies, seeds, labels, fail)
        labels.append(label)
        runs.extend(sc_runs)
    used = tuple(dict.fromkeys(r.config.policy for r in runs))
    return Experiment(name, kind, title, tuple(runs), tuple(labels), used, origin)


def with_seeds(exp: Experiment, seeds: list[int]) -> Experiment:
    """The same experiment over other seeds (for quick looks and tests)."""
    runs, seen = [], set()
    for r in exp.runs:
        for s in seeds:
            run = Run(r.label, replace(r.config, seed=s))
            if run.label + run.key not in seen:
                seen.add(run.label + run.key)
                runs.append(run)
    return replace(exp, runs=tuple(runs))
