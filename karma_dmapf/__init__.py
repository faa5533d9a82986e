"""karma-dmapf: decentralised, cooperative multi-agent path finding with Karma negotiation.

This folder holds only the package's root. Its subpackages are the repository's top-level
folders, mapped into it by ``pyproject.toml`` (``package-dir``), lowest layer first:
``engine`` (the pure model), ``protocol`` (the wire), ``security``, ``cli`` (the options every
program shares), ``agent`` and ``coordinator`` (sans-I/O brains and their Zenoh runtimes),
``sim`` (the in-process simulator), ``viz`` (Rerun) and ``experiments`` (the paper's analyses).

The names most users need are importable from here::

    from karma_dmapf import SimConfig, simulate, Fleet
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

__version__ = "0.1.0"

#: public name -> the module that defines it (imported on first use: ``karma-sim --help`` and the
#: agent processes import only what they need)
_PUBLIC = {
    "SimConfig": "karma_dmapf.engine.config",
    "Layout": "karma_dmapf.engine.config",
    "RunResult": "karma_dmapf.engine.results",
    "simulate": "karma_dmapf.sim.run",
    "Fleet": "karma_dmapf.sim.fleet",
}

__all__ = ["Fleet", "Layout", "RunResult", "SimConfig", "__version__", "simulate"]

if TYPE_CHECKING:
    from karma_dmapf.engine.config import Layout, SimConfig
    from karma_dmapf.engine.results import RunResult
    from karma_dmapf.sim.fleet import Fleet
    from karma_dmapf.sim.run import simulate


def __getattr__(name: str):
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'karma_dmapf' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value
