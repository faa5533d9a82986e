"""The option groups every karma command shares: the one-line parser, one option per run
setting, the Zenoh flags and where a Rerun view goes. Argument parsing lives here, never in the
engine."""

from __future__ import annotations

import argparse
import ipaddress
import math
import re
import sys
import typing

from karma_dmapf.cli.files import InputFileError, map_spec
from karma_dmapf.engine.config import FIELD_HELP, SETTINGS, SimConfig, known_profiles
from karma_dmapf.protocol.keys import check_world


class OneLineParser(argparse.ArgumentParser):
    """The parser of every karma command: a bad option is one line on stderr and exit code 2."""

    def error(self, message: str) -> typing.NoReturn:  # no usage dump, no traceback
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


# ---------------------------------------------------------------------- value types
def seconds(text: str) -> float:
    """A duration: a finite number of seconds, not negative."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number of seconds, not negative")
    return v


def positive_int(text: str) -> int:
    """A whole number of at least 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 1")
    return v


def port(text: str) -> int:
    """A TCP port, 1-65535."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"port {v} is not between 1 and 65535")
    return v


def world(text: str) -> str:
    """A world name that is safe inside a key expression."""
    try:
        return check_world(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(\d{1,5})([?#].*)?$")


def endpoint(text: str) -> str:
    """A Zenoh endpoint, <protocol>/<host>:<port> (tcp, udp, tls, quic or ws), checked before Zenoh sees it."""
    m = _ENDPOINT.match(text)
    if m is None:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not an endpoint: use <protocol>/<host>:<port>, e.g. tcp/127.0.0.1:7447")
    if int(m.group(3)) > 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: port {m.group(3)} is not between 0 and 65535")
    return text


def is_loopback(endpoint_text: str) -> bool:
    """Whether an endpoint only listens on this machine."""
    m = _ENDPOINT.match(endpoint_text)
    if m is None:
        return False
    host = m.group(2).strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _option_type(name: str):
    """The argparse type of a SimConfig field, read from its annotation."""
    if name == "map":
        return _map_option
    hint = typing.get_type_hints(SimConfig)[name]
    if hint is bool:
        return _bool_option
    args = set(typing.get_args(hint)) - {type(None)}
    if hint is int:
        return int
    if hint is float or float in args:
        return float
    return str


def _bool_option(value: str) -> bool:
    low = value.strip().lower()
    if low in ("true", "yes", "on", "1"):
        return True
    if low in ("false", "no", "off", "0"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {value!r}")


def _map_option(value: str) -> str:
    try:
        return map_spec(value)
    except InputFileError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_config_arguments(parser, skip: tuple[str, ...] = ()) -> None:
    """One command-line option per setting of SimConfig (``--planning-horizon`` for planning_horizon);
    settings with a fixed set of values offer exactly those."""
    hints = typing.get_type_hints(SimConfig)
    for name in SETTINGS:
        if name in skip:
            continue
        choices = typing.get_args(hints[name]) if typing.get_origin(hints[name]) is typing.Literal else None
        if name == "profile":
            choices = ("auto", *known_profiles())
        parser.add_argument("--" + name.replace("_", "-"), dest=name, type=_option_type(name), default=None,
                            choices=choices, help=FIELD_HELP[name])


def config_from_args(args) -> SimConfig:
    """The SimConfig of the options that were given (others keep their defaults)."""
    given = {name: getattr(args, name) for name in SETTINGS if getattr(args, name, None) is not None}
    return SimConfig(**given)


def config_to_args(config: SimConfig, skip: tuple[str, ...] = ("agents",)) -> list[str]:
    """The command-line options that give ``config`` back (the inverse of config_from_args)."""
    out: list[str] = []
    profiled = dict(config.from_profile)  # the receiver's profile gives them again, and says so
    for k, v in config.to_dict().items():
        if k not in skip and v is not None and k not in profiled:
            out += ["--" + k.replace("_", "-"), str(v)]
    return out


def add_viewer_arguments(parser, record_metavar: str = "FILE.rrd", record_help: str = "write a recording") -> None:
    """Where a Rerun view goes (karma-sim and karma-viz; the viewer itself is imported only when used)."""
    g = parser.add_argument_group("Rerun viewer (needs the viz extra: pip install 'karma-dmapf[viz]')")
    out = g.add_mutually_exclusive_group()
    out.add_argument("--record", metavar=record_metavar, help=record_help)
    out.add_argument("--spawn", action="store_true", help="stream live to a newly started viewer")
    out.add_argument("--serve", action="store_true", help="serve live over gRPC for viewers to connect")
    out.add_argument("--connect-viewer", metavar="URL", help="stream live to a viewer at this gRPC URL")


def add_zenoh_arguments(parser) -> None:
    """The Zenoh flags every program takes (as zenoh-python's examples do)."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--world", default="default", type=world, help="world name: the key prefix karma/<world>/")
    g.add_argument("--connect", "-e", action="append", default=[], metavar="ENDPOINT", type=endpoint,
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", "-l", action="append", default=[], metavar="ENDPOINT", type=endpoint,
                   help="endpoint to listen on (repeatable; default tcp/127.0.0.1:0)")
    g.add_argument("--mode", choices=("peer", "client"), default="peer", help="zenoh session mode")
    g.add_argument("--multicast-scouting", action="store_true",
                   help="enable multicast scouting (off by default: use explicit endpoints)")
    g.add_argument("--no-gossip", action="store_true", help="disable gossip scouting between peers")
    g.add_argument("--lease-ms", type=positive_int, default=None,
                   help="transport lease in ms (link-loss detection)")
    g.add_argument("--cfg", action="append", default=[], metavar="KEY:JSON",
                   help="any zenoh configuration key, e.g. transport/link/tx/lease:2000")
    g.add_argument("--keystore", metavar="DIR",
                   help="a secured world: mutual TLS with this process's certificate from the keystore "
                        "(karma-keystore create), tls/ endpoints only, the world's access control")
    g.add_argument("--insecure", action="store_true",
                   help="allow listening on a non-loopback address without --keystore (anyone who reaches "
                        "it can then speak for any robot of the world)")
