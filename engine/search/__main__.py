"""``python -m karma_dmapf.engine.search``: compile the search kernels into numba's cache (the Dockerfile does)."""

from karma_dmapf.engine.search.warm import warm_kernels

print("search kernels:", "compiled and cached" if warm_kernels() else
      "not in use (numba is missing or KARMA_DMAPF_JIT=0), the Python searches run")
