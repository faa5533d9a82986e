"""Settings that come with the floor: profiles of the settings measured to work on a map.

The profiles are data (``maps/profiles.toml``). :func:`profile_for` names the profile a floor
gets, :func:`load` reads them all. A profile may only set the settings :class:`SimConfig`
declares as ``profiled``; which values it holds, and why, is in ``docs/warehouse.md``.
"""

from __future__ import annotations

import tomllib
from functools import lru_cache
from importlib import resources
from types import MappingProxyType
from typing import Any

from karma_dmapf.engine.maps import BUILTIN, Map
from karma_dmapf.engine.traffic.shelf_cap import shelf_area

#: The profile of the paper's square, and the one that changes nothing.
PAPER = "paper"


class ProfileError(ValueError):
    """A profile file that cannot be used; the message names the profile and the setting."""


def parse(text: str, allowed: frozenset[str], origin: str = "profiles.toml") -> dict[str, dict[str, Any]]:
    """Every profile of a profiles file, each with its base's settings folded in."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{origin}: {exc}") from None
    out: dict[str, dict[str, Any]] = {}

    def settle(name: str, seen: tuple[str, ...]) -> dict[str, Any]:
        if name in out:
            return out[name]
        if name in seen:
            raise ProfileError(f"{origin}: profile {name!r} is its own base ({' -> '.join((*seen, name))})")
        table = raw.get(name)
        if not isinstance(table, dict):
            raise ProfileError(f"{origin}: no profile {name!r}")
        unknown = sorted(set(table) - allowed - {"about", "base"})
        if unknown:
            raise ProfileError(f"{origin}: profile {name!r} sets {', '.join(unknown)}, which a profile may not "
                               f"(it may set {', '.join(sorted(allowed))})")
        base = table.get("base")
        values = dict(settle(base, (*seen, name))) if base is not None else {}
        values.update({k: v for k, v in table.items() if k not in ("about", "base")})
        out[name] = values
        return values

    for name in raw:
        settle(name, ())
    if PAPER not in out or out[PAPER]:
        raise ProfileError(f"{origin}: the profile {PAPER!r} must exist and set nothing")
    return out


@lru_cache(maxsize=1)
def load(allowed: frozenset[str], check) -> MappingProxyType:
    """The shipped profiles, by name (read once); ``allowed`` and ``check``: the settings a profile
    may set and their check, SimConfig's (:func:`engine.config.known_profiles`)."""
    text = resources.files("karma_dmapf.maps").joinpath("profiles.toml").read_text(encoding="utf-8")
    found = parse(text, allowed)
    for name, values in found.items():
        for key, value in values.items():
            try:
                check(key, value)
            except ValueError as exc:
                raise ProfileError(f"profiles.toml: profile {name!r}: {exc}") from None
    return MappingProxyType({k: MappingProxyType(v) for k, v in found.items()})


def profile_for(map_spec: str, floor: Map, known) -> str:
    """The profile a floor gets among ``known``: the paper's square ``paper``, a built-in map its own,
    any other map ``warehouse`` when it has shelves and ``open`` when it has none."""
    if not map_spec:
        return PAPER
    if map_spec in BUILTIN and map_spec in known:
        return map_spec
    return "warehouse" if shelf_area(floor) else "open"
