"""Every Zenoh key expression of the system, built in one place, under ``karma/<world>/``.

The key names its sender: everything a process publishes, serves or declares lies under
``karma/<world>/<identity>/``, where the identity is ``coordinator``, ``agent-<k>`` or
``viewer`` — the common name of that process's certificate in a secured world. So the access
control can let each identity write only under its own prefix, and every receiver checks that
the key a message came on and the sender the message names agree. Many worlds can share one
Zenoh network: nothing of one world matches a key of another.

* ``karma/<w>/<id>/all``: broadcasts (Start, Tick, Gone, Freeze, End, Finished; Trajectory, Levy);
* ``karma/<w>/<id>/to/<id'>``: to one process (Release, Assign, Turn; State, AssignAck, PlanDone,
  Report; Offer, Bid, Decision, Restore); the coordinator overhears the agents' negotiations;
* ``karma/<w>/coordinator/events``: each finished tick's event record, for viewers;
* ``karma/<w>/coordinator/start`` and ``.../history`` (queryables): the Start message, and the
  event records so far for a viewer that joins late;
* ``karma/<w>/agent-<k>/traj`` (queryable): agent k's latest Trajectory, for one who missed it;
* ``karma/<w>/<id>/alive``: each process's liveliness token.
"""

from __future__ import annotations

import re

from karma_dmapf.protocol.messages import ALL, COORDINATOR, VIEWER

_WORLD = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_AGENT = re.compile(r"^agent-([1-9][0-9]{0,8})$")

COORDINATOR_NAME = "coordinator"
VIEWER_NAME = "viewer"
HUB_NAME = "hub"


def check_world(world: str) -> str:
    """A world name that is safe inside a key expression, or ValueError."""
    if not isinstance(world, str) or not _WORLD.match(world):
        raise ValueError(f"world name {world!r} must be 1-64 letters, digits, '-' or '_'")
    return world


def identity(pid: int) -> str:
    """The name of a process in keys and certificates: ``coordinator``, ``agent-<k>`` or ``viewer``."""
    if pid == COORDINATOR:
        return COORDINATOR_NAME
    return VIEWER_NAME if pid == VIEWER else f"agent-{pid}"


def pid_of(name: str) -> int | None:
    """The process id an identity names (None: not the coordinator and not an agent)."""
    if name == COORDINATOR_NAME:
        return COORDINATOR
    m = _AGENT.match(name)
    return int(m.group(1)) if m else None


def prefix(world: str, name: str) -> str:
    """Everything the identity ``name`` may write lies under this prefix."""
    return f"karma/{world}/{name}"


def outbox(world: str, sender: int, dest: int) -> str:
    """Where ``sender`` publishes a message for ``dest`` (ALL: everyone)."""
    src = prefix(world, identity(sender))
    return f"{src}/all" if dest == ALL else f"{src}/to/{identity(dest)}"


def inbox(world: str, me: int) -> list[str]:
    """What process ``me`` subscribes to: what is sent to it, and every broadcast."""
    return [f"karma/{world}/*/to/{identity(me)}", f"karma/{world}/*/all"]


def broadcasts(world: str) -> str:
    """Every broadcast of the world (a pattern)."""
    return f"karma/{world}/*/all"


def sender_of(world: str, key: str) -> int | None:
    """The process a key of this world names as its writer (None: not one of ours)."""
    head = f"karma/{world}/"
    if not key.startswith(head):
        return None
    return pid_of(key[len(head):].split("/", 1)[0])


def receiver_of(world: str, key: str) -> int | None:
    """The process a direct key of this world addresses (None: a broadcast, or not one of ours)."""
    parts = key.split("/")
    if len(parts) != 5 or parts[:2] != ["karma", world] or parts[3] != "to":
        return None
    return pid_of(parts[4])


#: The channels a key names by one word after its writer's prefix.
_CHANNELS = frozenset({"all", "traj", "start", "events", "history", "alive"})


def channel_of(world: str, key: str) -> str | None:
    """What a key of this world is for, after its writer's prefix: ``all``, ``to/coordinator``,
    ``to/agent``, ``traj``, ``start``, ``events``, ``history`` or ``alive`` (None: none of ours,
    such as a key to a viewer or one grown longer)."""
    parts = key.split("/")
    if len(parts) == 4 and parts[:2] == ["karma", world] and parts[3] in _CHANNELS:
        return parts[3]
    if len(parts) != 5 or parts[:2] != ["karma", world] or parts[3] != "to":
        return None
    dest = pid_of(parts[4])
    if dest is None:
        return None
    return "to/coordinator" if dest == COORDINATOR else "to/agent"


def events(world: str) -> str:
    """The coordinator's per-tick event records."""
    return f"{prefix(world, COORDINATOR_NAME)}/events"


def start(world: str) -> str:
    """The coordinator's queryable that hands out the Start message."""
    return f"{prefix(world, COORDINATOR_NAME)}/start"


def history(world: str) -> str:
    """The coordinator's queryable for the event records so far."""
    return f"{prefix(world, COORDINATOR_NAME)}/history"


def trajectory(world: str, aid: int) -> str:
    """One agent's queryable for its latest trajectory."""
    return f"{prefix(world, identity(aid))}/traj"


def trajectories(world: str) -> str:
    """Every agent's trajectory queryable (a pattern)."""
    return f"karma/{world}/*/traj"


def alive(world: str, pid: int) -> str:
    """A process's liveliness token."""
    return f"{prefix(world, identity(pid))}/alive"


def alive_all(world: str) -> str:
    """Every liveliness token of the world (a pattern)."""
    return f"karma/{world}/*/alive"
