# One image for the world's processes (hub, coordinator, agents, the keystore) without the viewer
# extra, and a "viewer" target that adds Rerun (about 500 MB) for the viewer slot only.
FROM python:3.11-slim AS runtime
# The search kernels are compiled once, here, into a cache every container of the image loads
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 NUMBA_CACHE_DIR=/numba-cache
WORKDIR /app
COPY pyproject.toml README.md ./
COPY karma_dmapf ./karma_dmapf
COPY engine ./engine
COPY protocol ./protocol
COPY cli ./cli
COPY security ./security
COPY agent ./agent
COPY coordinator ./coordinator
COPY sim ./sim
COPY experiments ./experiments
COPY viz ./viz
COPY analyses ./analyses
COPY reference ./reference
COPY maps ./maps
RUN pip install --no-cache-dir . && useradd --create-home karma && mkdir /keystore /keys /results /numba-cache && \
    cd / && python -m karma_dmapf.engine.search && chown karma /keystore /keys /results && chown -R karma /numba-cache
USER karma
CMD ["karma-sim"]

FROM runtime AS viewer
USER root
RUN pip install --no-cache-dir ".[viz]"
USER karma
