"""The Zenoh session's configuration from the options every program shares (``--mode``,
``--listen``, ``--connect``, ``--keystore``, ``--cfg``, ...).

It lives with the options rather than in protocol/: turning flags into a session needs the
keystore (security/) and the flags' own rules (cli/options.py), and the wire contract below
must not depend on either.
"""

from __future__ import annotations

import json
import re

import zenoh

from karma_dmapf.cli.options import is_loopback
from karma_dmapf.protocol import keys
from karma_dmapf.security.keystore import KeystoreError, check_enclave, load


def zenoh_error(exc: BaseException) -> str:
    """A Zenoh error as one readable line (without the paths into Zenoh's Rust source)."""
    text = " ".join(str(exc).split())
    text = re.sub(r",? ?location: Some\(Location \{[^}]*\}\)", "", text)
    text = re.sub(r" at /\S+?\.rs:\d+\.?", "", text)
    m = re.search(r'msg: "(.*?)"', text)
    return (m.group(1) if m else text).rstrip(".") or type(exc).__name__


def _insert(conf: zenoh.Config, key: str, value: str, what: str) -> None:
    try:
        conf.insert_json5(key, value)
    except Exception as exc:  # zenoh reports unknown keys and bad values as ZError
        raise ValueError(f"{what}: {zenoh_error(exc)}") from None


#: How a process that connects keeps trying to reach its hub or peer (milliseconds).
RECONNECT = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


def zenoh_config(args, mode: str | None = None, default_listen: bool = True,
                 identity: str | None = None) -> zenoh.Config:
    """A zenoh.Config from the common flags (ValueError naming the flag on anything Zenoh refuses).
    ``identity`` is this process's name in the world (its certificate's, with ``--keystore``)."""
    conf = zenoh.Config()
    mode = mode or args.mode
    keystore = getattr(args, "keystore", None)
    if keystore is None:
        _refuse_open_listening(args, mode, identity)
    _insert(conf, "mode", json.dumps(mode), "--mode")
    _insert(conf, "scouting/multicast/enabled", json.dumps(bool(args.multicast_scouting)), "--multicast-scouting")
    if args.no_gossip:
        _insert(conf, "scouting/gossip/enabled", "false", "--no-gossip")
    scheme = "tls" if keystore else "tcp"
    listen = args.listen or ([f"{scheme}/127.0.0.1:0"] if default_listen and mode != "client" else [])
    _insert(conf, "listen/endpoints", json.dumps(listen), "--listen")
    _insert(conf, "connect/endpoints", json.dumps(args.connect), "--connect")
    if args.connect:
        # keep trying in the background: processes of a world may start in any order
        _insert(conf, "connect/exit_on_failure", "false", "--connect")
        # and soon again after a hub restart (Zenoh's default backs off to 4 s; measured: a client
        # is back 0.5-0.8 s after its hub with these)
        _insert(conf, "connect/retry", json.dumps(RECONNECT), "--connect")
    if args.lease_ms is not None:
        _insert(conf, "transport/link/tx/lease", json.dumps(args.lease_ms), "--lease-ms")
    if keystore is not None:
        _secure(conf, keystore, args.world, identity, mode, listen, args.connect)
    for item in args.cfg:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"--cfg takes KEY:JSON, got {item!r}")
        _insert(conf, key, value, f"--cfg {item!r}")
    return conf


def _refuse_open_listening(args, mode: str, identity: str | None) -> None:
    """A coordinator or hub listening beyond this machine without security would let anyone
    who reaches it join the world as any robot: refused, unless the user says --insecure."""
    if identity not in (keys.COORDINATOR_NAME, keys.HUB_NAME) or getattr(args, "insecure", False):
        return
    for ep in args.listen:
        if not is_loopback(ep):
            raise ValueError(f"listening on {ep} without security would let anyone who reaches it speak for "
                             "any robot: give --keystore DIR (karma-keystore create), or --insecure to accept that")


def _secure(conf: zenoh.Config, root: str, world: str, identity: str | None, mode: str, listen, connect) -> None:
    """Mutual TLS with this identity's enclave, tls/ only, and the world's access control."""
    try:
        store = load(root)
        if store.world != world:
            raise KeystoreError(f"the keystore {root} is for world {store.world!r}, not {world!r}")
        if identity is None:
            raise KeystoreError("this process has no identity in a secured world")
        cert, key = store.enclave(identity)
        # here, before any session: Zenoh finds a bad file only when it connects, and then says
        # "Unable to connect" without naming it
        check_enclave(cert, key, store.ca, identity)
    except KeystoreError as exc:
        raise ValueError(f"--keystore: {exc}") from None
    for ep in list(listen) + list(connect):
        if not ep.startswith("tls/"):
            raise ValueError(f"a secured world speaks tls/ only, not {ep}")
    tls = {"root_ca_certificate": str(store.ca), "enable_mtls": True,
           "listen_private_key": str(key), "listen_certificate": str(cert),
           "connect_private_key": str(key), "connect_certificate": str(cert)}
    _insert(conf, "transport/link/tls", json.dumps(tls), "--keystore")
    _insert(conf, "transport/link/protocols", json.dumps(["tls"]), "--keystore")
    acl = store.acl if mode == "router" else store.mesh_acl if mode == "peer" else None
    if acl is not None:  # a client is held to the rules by the hub it connects to
        _insert(conf, "access_control", acl.read_text(encoding="utf-8"), "--keystore")
