"""The access-control rules of a world (Zenoh's ``access_control``, enforced by the hub).

Default deny. Each identity may write exactly the keys its processes write, and only under its
own prefix ``karma/<world>/<identity>/``: the coordinator publishes on its ``all``, its ``to/agent-*``
and its ``events``, serves ``start`` and ``history`` and holds ``alive``; agent k publishes on its
``all``, its ``to/coordinator`` and its ``to/agent-*`` (never ``to/agent-k``), serves ``traj`` and holds
``alive``; a viewer writes nothing (it only watches: a message on its prefix could only be a
forgery). Any other key, under one's own prefix or another's, the hub drops. It may read what
its role reads: an agent its own inbox and every broadcast; the coordinator everything (it
audits the negotiations); a viewer the broadcasts and the event records. Queries and presence
are open to every member of the world. A process without a certificate of the world's CA never
gets past the TLS handshake.

The keys come from what the gate lets each role send (:data:`protocol.checks.SENDS`, per role and
channel) and the channels that carry no message (the event records, presence). The hub cannot
see a message's kind, only its key: which kinds a role sends on each of its keys the receiving
gate enforces, decoding a payload as one of those kinds only (:mod:`protocol.gate`).

Measured with Zenoh 1.10 through a hub (``tests/test_roles.py``): ``$*`` inside a chunk works in
rules (``to/agent-$*``); a deny rule wins over an allow rule of the same subject; a put, a
queryable's reply and a liveliness token on a key no rule allows never reach anyone. An agent may
still address an id beyond the run (``to/agent-77``: listing the run's ids would make the rules
grow with the square of the fleet); nobody subscribes to it but the coordinator, whose gate
refuses it. A query reached no queryable until ``query`` was allowed on the way out of the hub.
"""

from __future__ import annotations

from karma_dmapf.protocol import keys
from karma_dmapf.protocol.checks import SENDS

_WRITE = ["put", "declare_queryable", "reply", "liveliness_token"]
_READ_SETUP = ["declare_subscriber"]
_OPEN_INGRESS = ["query", "declare_liveliness_subscriber", "liveliness_query"]
# who listens and who serves is no secret; and a query must reach the queryable that answers it
_OPEN_EGRESS = ["reply", "liveliness_token", "declare_subscriber", "declare_queryable", "query"]
_SERVE = ["declare_queryable", "reply"]

#: The channels answered by a queryable (the others are published on).
_QUERYABLES = frozenset({"traj", "start", "history"})
#: What a role writes beside messages: the coordinator's event records, published and served
#: as a history, and every process's presence.
_BESIDE_MESSAGES = {"coordinator": ("events", "history", "alive"), "agent": ("alive",)}
#: Every channel some process reads under another's prefix (the ones a forger would aim at).
_CHANNELS = ("all", "to/coordinator", "to/agent", "to/viewer", "to/hub", "traj", "start", "events", "history",
             "alive")


def _role(name: str) -> str | None:
    if _is_viewer(name):
        return None
    return "coordinator" if name == keys.COORDINATOR_NAME else "agent"


def _key(world: str, name: str, channel: str) -> str:
    """The key expression of one channel under ``name``'s prefix (a pattern over every agent for
    ``to/agent``: ``$*`` matches within a chunk)."""
    p = keys.prefix(world, name)
    dest = {"to/agent": "agent-$*", "to/viewer": f"{keys.VIEWER_NAME}$*"}.get(channel)
    return f"{p}/to/{dest}" if dest else f"{p}/{channel}"


def channels(name: str) -> list[str]:
    """The channels identity ``name`` writes on (none for a viewer)."""
    role = _role(name)
    if role is None:
        return []
    sent = [c for (r, c) in SENDS if r == role]
    return sent + [c for c in _BESIDE_MESSAGES[role] if c not in sent]


def writes(world: str, name: str) -> dict[str, list[str]]:
    """The key expressions ``name`` may write, by what it does there: ``put`` (publish), ``serve``
    (a queryable and its replies) and ``token`` (its presence)."""
    out: dict[str, list[str]] = {"put": [], "serve": [], "token": []}
    for channel in channels(name):
        what = "token" if channel == "alive" else "serve" if channel in _QUERYABLES else "put"
        out[what].append(_key(world, name, channel))
    return out


def _never(world: str, name: str) -> list[str]:
    """Keys under its own prefix that the allowed patterns would match but ``name`` never writes."""
    return [f"{keys.prefix(world, name)}/to/{name}"] if _role(name) == "agent" else []


def _reads(world: str, name: str) -> list[str]:
    """The key expressions an identity subscribes to."""
    if name == keys.COORDINATOR_NAME:
        return [f"karma/{world}/**"]
    if _is_viewer(name):
        return [keys.broadcasts(world), keys.events(world)]
    return [f"karma/{world}/*/to/{name}", keys.broadcasts(world)]


def _is_viewer(name: str) -> bool:
    return name.startswith(keys.VIEWER_NAME)


def members(agents: int, viewers: int = 1) -> list[str]:
    """Every identity of a world but its hub."""
    names = [keys.COORDINATOR_NAME] + [keys.identity(a) for a in range(1, agents + 1)]
    return names + [keys.VIEWER_NAME if v == 0 else f"{keys.VIEWER_NAME}-{v + 1}" for v in range(viewers)]


def mesh_control(world: str, agents: int, viewers: int = 1) -> dict:
    """The ``access_control`` of every peer of a mesh. A peer filters what comes in from each
    other peer, whose certificate names it: no identity may write under another's prefix, nor
    on a channel of its own prefix that it never writes (deny rules over a default allow: measured,
    allow rules alone also stop what peers declare to each other, so what is not one of the
    world's channels cannot be refused here, only by the gate). Unlike the hub's policy it does
    not keep members from reading each other's inboxes."""
    names = members(agents, viewers)
    rules, subjects, policies = [], [], []
    for name in names:
        # another's prefix, and a viewer's (viewers write nothing, not even under their own)
        rules.append({"id": f"{name} forges", "permission": "deny", "flows": ["ingress"], "messages": _WRITE,
                      "key_exprs": [f"{keys.prefix(world, other)}/**" for other in names + [keys.HUB_NAME]
                                    if other != name or _is_viewer(other)]})
        mine = [f"{name} forges"]
        if not _is_viewer(name):
            allowed = writes(world, name)
            denied = []
            for what, messages in (("put", ["put"]), ("serve", _SERVE), ("token", ["liveliness_token"])):
                keep = set(allowed[what])
                off = [_key(world, name, c) for c in _CHANNELS if _key(world, name, c) not in keep]
                off += _never(world, name) if what == "put" else []
                if off:
                    denied.append((what, messages, off))
            for what, messages, off in denied:
                rules.append({"id": f"{name} strays ({what})", "permission": "deny", "flows": ["ingress"],
                              "messages": messages, "key_exprs": off})
                mine.append(f"{name} strays ({what})")
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"rules": mine, "subjects": [name]})
    # nobody deletes anything (measured: a peer's delete reached a subscriber as an empty sample)
    rules.append({"id": "members never delete", "permission": "deny", "flows": ["ingress"], "messages": ["delete"],
                  "key_exprs": [f"karma/{world}/**"]})
    subjects.append({"id": "members", "cert_common_names": names})
    policies.append({"rules": ["members never delete"], "subjects": ["members"]})
    return {"enabled": True, "default_permission": "allow", "rules": rules, "subjects": subjects,
            "policies": policies}


def access_control(world: str, agents: int, viewers: int = 1) -> dict:
    """The ``access_control`` configuration of the world's hub."""
    names = members(agents, viewers)
    rules = [
        {"id": "members ask and watch presence", "permission": "allow", "flows": ["ingress"],
         "messages": _OPEN_INGRESS, "key_exprs": [f"karma/{world}/**"]},
        {"id": "members get answers and presence", "permission": "allow", "flows": ["egress"],
         "messages": _OPEN_EGRESS, "key_exprs": [f"karma/{world}/**"]},
    ]
    subjects = [{"id": "members", "cert_common_names": names}]
    policies = [{"rules": ["members ask and watch presence", "members get answers and presence"],
                 "subjects": ["members"]}]
    for name in names:
        mine = []
        allowed = writes(world, name)
        for what, messages in (("put", ["put"]), ("serve", _SERVE), ("token", ["liveliness_token"])):
            if allowed[what]:
                rules.append({"id": f"{name} writes ({what})", "permission": "allow", "flows": ["ingress"],
                              "messages": messages, "key_exprs": allowed[what]})
                mine.append(f"{name} writes ({what})")
        if _never(world, name):
            rules.append({"id": f"{name} never writes", "permission": "deny", "flows": ["ingress"],
                          "messages": ["put"], "key_exprs": _never(world, name)})
            mine.append(f"{name} never writes")
        rules.append({"id": f"{name} subscribes", "permission": "allow", "flows": ["ingress"],
                      "messages": _READ_SETUP, "key_exprs": _reads(world, name)})
        rules.append({"id": f"{name} reads", "permission": "allow", "flows": ["egress"], "messages": ["put"],
                      "key_exprs": _reads(world, name)})
        mine += [f"{name} subscribes", f"{name} reads"]
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"rules": mine, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
