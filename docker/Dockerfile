# syntax=docker/dockerfile:1
# zfleet image: one image for every process (router, world, agent, observer).
# Build from the repository root:  docker build -f docker/Dockerfile -t zfleet:latest .
# (docker compose -f docker/compose.<scenario>.yml build does the same).

ARG PYTHON_VERSION=3.11

# ---- builder: wheels of zfleet and of every dependency -----------------------------------
FROM python:${PYTHON_VERSION}-slim AS builder
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
# Metadata first, so the dependency layer is cached while only the code changes.
COPY pyproject.toml README.md ./
COPY agents ./agents
COPY middleware ./middleware
COPY world ./world
COPY launch ./launch
# `pip wheel .` builds the zfleet wheel (pip install . in the final stage installs it)
RUN pip wheel --wheel-dir /wheels .

# ---- final: runtime only, no compilers, no source tree -----------------------------------
FROM python:${PYTHON_VERSION}-slim
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 MPLBACKEND=Agg
RUN --mount=type=bind,from=builder,source=/wheels,target=/wheels \
    pip install --no-index --find-links /wheels zfleet \
    && useradd --create-home --uid 10001 --user-group zfleet \
    && mkdir -p /data /etc/zfleet/certs \
    && chown zfleet:zfleet /data
USER zfleet
WORKDIR /data
# a fresh named volume mounted on /data is owned by zfleet (the world writes run folders there)
VOLUME ["/data"]
# Zenoh router endpoint
EXPOSE 7447
ENTRYPOINT ["zfleet"]
CMD ["--help"]
