"""Named random streams (DESIGN.md "Algorithm 1 over the wire").

Every draw comes from a generator keyed by (run seed, purpose, ...), so any process can
derive the draws it owns without sharing generator state. :class:`ReferenceStream` instead
hands out one generator for every purpose, consumed in the reference code's order (MODEL.md
§19); it exists only for the in-process simulator's ``reference`` mode.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

StreamMode = Literal["keyed", "reference"]

_AGENT_SPAWN, _TASK_SPAWN, _ASSIGNMENT, _PLANNING_ORDER, _CONFLICTS, _COIN = range(1, 7)


class KeyedStreams:
    """A fresh generator per (seed, purpose, key…): no state to share or restore."""

    mode: StreamMode = "keyed"

    def __init__(self, seed: int) -> None:
        self.seed = seed

    def _gen(self, *key: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, *key])

    def agent_spawn(self) -> np.random.Generator:
        """Spawn cells and headings of all agents (coordinator)."""
        return self._gen(_AGENT_SPAWN)

    def task_spawn(self, tick: int) -> np.random.Generator:
        """Task spawns of one tick (coordinator)."""
        return self._gen(_TASK_SPAWN, tick)

    def assignment(self, tick: int) -> np.random.Generator:
        """The candidate shuffle before the Hungarian solve (coordinator)."""
        return self._gen(_ASSIGNMENT, tick)

    def planning_order(self, tick: int) -> np.random.Generator:
        """The planners' order of one tick (coordinator)."""
        return self._gen(_PLANNING_ORDER, tick)

    def conflict_shuffle(self, tick: int, agent: int, round_: int) -> np.random.Generator:
        """The conflict shuffle of one planner's negotiation round (agent)."""
        return self._gen(_CONFLICTS, tick, agent, round_)

    def coin(self, tick: int, i: int, j: int, round_: int) -> np.random.Generator:
        """The tie coin of one negotiation; both sides derive the same one (agents)."""
        return self._gen(_COIN, tick, i, j, round_)


class ReferenceStream:
    """One generator for everything, consumed in the reference code's order."""

    mode: StreamMode = "reference"

    def __init__(self, seed: int) -> None:
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def agent_spawn(self) -> np.random.Generator:
        """The shared generator."""
        return self.rng

    def task_spawn(self, tick: int) -> np.random.Generator:
        """The shared generator."""
        return self.rng

    def assignment(self, tick: int) -> np.random.Generator:
        """The shared generator."""
        return self.rng

    def planning_order(self, tick: int) -> np.random.Generator:
        """The shared generator."""
        return self.rng

    def conflict_shuffle(self, tick: int, agent: int, round_: int) -> np.random.Generator:
        """The shared generator."""
        return self.rng

    def coin(self, tick: int, i: int, j: int, round_: int) -> np.random.Generator:
        """The shared generator."""
        return self.rng


def make_streams(mode: StreamMode, seed: int) -> KeyedStreams | ReferenceStream:
    """Streams of a run."""
    if mode == "keyed":
        return KeyedStreams(seed)
    if mode == "reference":
        return ReferenceStream(seed)
    raise ValueError(f"unknown random-stream mode {mode!r} (choose keyed or reference)")


def toss(rng: np.random.Generator) -> bool:
    """The reference's tie coin: ``rng.choice([True, False])``, one draw in [0, 2)."""
    return bool(rng.choice([True, False]))
