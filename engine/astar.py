"""Moved to :mod:`engine.search`; this name stays only until the last importer has moved."""

from karma_dmapf.engine.search import (  # noqa: F401
    distances_to_goal,
    min_time,
    search_exact,
    search_fast,
    use_compiled,
    warm_kernels,
)
