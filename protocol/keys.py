"""Every Zenoh key expression of the system, built in one place, under ``karma/<world>/``.

Many worlds can share one Zenoh network: nothing of one world matches a key of another.

| key | published by | carries |
|---|---|---|
| ``karma/<w>/all`` | coordinator and agents | Start, Tick, End (coordinator); Trajectory, Levy (agents) |
| ``karma/<w>/coord`` | agents | State, AssignAck, PlanDone, Report |
| ``karma/<w>/agent/<id>`` | coordinator, planners | Release, Assign, Turn; Offer, Bid, Decision, Restore |
| ``karma/<w>/events`` | coordinator | each finished tick's event record (for viewers) |
| ``karma/<w>/start`` | coordinator (queryable) | the Start message, once every agent is alive |
| ``karma/<w>/history`` | coordinator (queryable) | every event record so far, for a viewer that joins late |
| ``karma/<w>/traj/<id>`` | each agent (queryable) | its latest Trajectory, for an agent that missed one |
| ``karma/<w>/alive/agent/<id>``, ``karma/<w>/alive/coordinator`` | liveliness tokens | presence |
"""

from __future__ import annotations

import re

_WORLD = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_world(world: str) -> str:
    """A world name that is safe inside a key expression, or ValueError."""
    if not _WORLD.match(world):
        raise ValueError(f"world name {world!r} must be 1-64 letters, digits, '-' or '_'")
    return world


def everyone(world: str) -> str:
    """Broadcasts to every process of the world."""
    return f"karma/{world}/all"


def coordinator(world: str) -> str:
    """The coordinator's inbox."""
    return f"karma/{world}/coord"


def agent(world: str, aid: int) -> str:
    """One agent's inbox."""
    return f"karma/{world}/agent/{aid}"


def events(world: str) -> str:
    """The coordinator's per-tick event records."""
    return f"karma/{world}/events"


def start(world: str) -> str:
    """The coordinator's queryable that hands out the Start message."""
    return f"karma/{world}/start"


def history(world: str) -> str:
    """The coordinator's queryable for the event records so far."""
    return f"karma/{world}/history"


def trajectory(world: str, aid: int) -> str:
    """One agent's queryable for its latest trajectory."""
    return f"karma/{world}/traj/{aid}"


def trajectories(world: str) -> str:
    """Every agent's trajectory queryable (a pattern)."""
    return f"karma/{world}/traj/*"


def alive_agent(world: str, aid: int) -> str:
    """An agent's liveliness token."""
    return f"karma/{world}/alive/agent/{aid}"


def alive_agents(world: str) -> str:
    """Every agent's liveliness token (a pattern)."""
    return f"karma/{world}/alive/agent/*"


def alive_coordinator(world: str) -> str:
    """The coordinator's liveliness token."""
    return f"karma/{world}/alive/coordinator"


def agent_of(key: str) -> int | None:
    """The agent id at the end of an agent key, or None."""
    tail = key.rsplit("/", 1)[-1]
    return int(tail) if tail.isdigit() else None
