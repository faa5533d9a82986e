"""``karma-keystore``: make a world's keystore (a CA, one certificate per process, the access
control), or show one.

    karma-keystore create keys --world demo --agents 10
    karma-coordinator --keystore keys --connect tls/127.0.0.1:7447 ...   # every process of the world
"""

from __future__ import annotations

import json
import sys

from karma_dmapf.cli.options import OneLineParser, positive_int, world


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``karma-keystore``."""
    p = OneLineParser(prog="karma-keystore", description="Make or show a world's keystore (mutual TLS and access "
                                                         "control for its hub, coordinator, agents and viewers).")
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("create", help="make a keystore in a new or empty folder")
    c.add_argument("dir")
    c.add_argument("--world", required=True, type=world, help="the world's name (its keys' prefix)")
    c.add_argument("--agents", required=True, type=positive_int, help="how many agents the world has (at most 1000)")
    c.add_argument("--viewers", type=positive_int, default=1,
                   help="how many viewer identities (default 1, at most 100)")
    c.add_argument("--host", action="append", default=[], metavar="NAME",
                   help="a further host name or address the processes reach each other by (repeatable; "
                        "localhost, 127.0.0.1, hub and coordinator are always in; at most 64 more)")
    c.add_argument("--exist-ok", action="store_true",
                   help="if DIR already holds a keystore for this world and number of agents, keep it")
    s = sub.add_parser("show", help="what a keystore holds")
    s.add_argument("dir")
    args = p.parse_args(argv)
    from karma_dmapf.security.keystore import DEFAULT_HOSTS, KeystoreError, check_counts, create, load

    try:
        if args.cmd == "create":  # before anything is read or made: a count out of bounds is a typo
            check_counts(args.agents, args.viewers, tuple(args.host))
        if args.cmd == "show":
            store = load(args.dir)
            print(json.dumps({"world": store.world, "agents": store.agents, "identities": store.identities()},
                             indent=1))
            return 0
        if args.exist_ok:
            try:
                store = load(args.dir)
            except KeystoreError:
                store = None
            if store is not None:
                if (store.world, store.agents) != (args.world, args.agents):
                    raise KeystoreError(f"{args.dir} holds the keystore of world {store.world!r} with "
                                        f"{store.agents} agents")
                print(f"karma-keystore: {args.dir} already holds the keystore of world {args.world!r}")
                return 0
        create(args.dir, args.world, args.agents, tuple(DEFAULT_HOSTS) + tuple(args.host), args.viewers)
    except (KeystoreError, OSError) as exc:
        p.error(str(exc))
    print(f"karma-keystore: the keystore of world {args.world!r} ({args.agents} agents) is in {args.dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
