"""The access-control rules of a world (Zenoh's ``access_control``, enforced by the hub).

Default deny. Every identity but a viewer may write (publish, serve, reply, hold a liveliness
token) only under its own prefix ``karma/<world>/<identity>/``; a viewer writes nothing (it only
watches: a message on its prefix could only be a forgery); it may read what its role reads: an agent its
own inbox and every broadcast; the coordinator everything (it audits the negotiations); a
viewer the broadcasts and the event records. Queries and presence are open to every member of
the world. A process without a certificate of the world's CA never gets past the TLS handshake.
"""

from __future__ import annotations

from karma_dmapf.protocol import keys

_WRITE = ["put", "declare_queryable", "reply", "liveliness_token"]
_READ_SETUP = ["declare_subscriber"]
_OPEN_INGRESS = ["query", "declare_liveliness_subscriber", "liveliness_query"]
_OPEN_EGRESS = ["reply", "liveliness_token", "declare_subscriber", "declare_queryable"]  # who listens is no secret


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
    other peer, whose certificate names it: no identity may write under another's prefix (deny
    rules over a default allow: measured, allow rules alone also stop what peers declare to each
    other). Unlike the hub's policy it does not keep members from reading each other's inboxes."""
    names = members(agents, viewers)
    rules, subjects, policies = [], [], []
    for name in names:
        # another's prefix, and a viewer's (viewers write nothing, not even under their own)
        rules.append({"id": f"{name} forges", "permission": "deny", "flows": ["ingress"], "messages": _WRITE,
                      "key_exprs": [f"{keys.prefix(world, other)}/**" for other in names + [keys.HUB_NAME]
                                    if other != name or _is_viewer(other)]})
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"rules": [f"{name} forges"], "subjects": [name]})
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
        mine = [f"{name} subscribes", f"{name} reads"]
        if not _is_viewer(name):
            rules.append({"id": f"{name} writes", "permission": "allow", "flows": ["ingress"], "messages": _WRITE,
                          "key_exprs": [f"{keys.prefix(world, name)}/**"]})
            mine.insert(0, f"{name} writes")
        rules.append({"id": f"{name} subscribes", "permission": "allow", "flows": ["ingress"],
                      "messages": _READ_SETUP, "key_exprs": _reads(world, name)})
        rules.append({"id": f"{name} reads", "permission": "allow", "flows": ["egress"], "messages": ["put"],
                      "key_exprs": _reads(world, name)})
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"rules": mine, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
