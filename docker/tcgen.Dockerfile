# syntax=docker/dockerfile:1
# One image for the tcgen job API (`tcgen serve`, the entry point), the Ray head and the Ray
# workers of docker/compose.yaml, and for KubeRay (docs/cluster.md).
#
#   docker build -f docker/tcgen.Dockerfile -t tcgen:0.1.0 .          # from the repository root
#   docker run --rm -p 127.0.0.1:8000:8000 -v tcgen-data:/data \
#       -v "$PWD/docker/tcgen_token:/run/secrets/tcgen_token:ro" tcgen:0.1.0
#
# Rendering: the default `egl` renderer runs on Mesa's llvmpipe, so no GPU is needed; libegl1
# (with libegl-mesa0), libgl1 and libgl1-mesa-dri below are what it loads. Where EGL cannot
# work, submit jobs with "config": {"renderer": "pybullet"} (slower, the same labels).
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    RAY_USAGE_STATS_ENABLED=0

# wget: KubeRay's readiness probes call it inside Ray containers.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libegl1 libgl1 libgl1-mesa-dri wget \
    && rm -rf /var/lib/apt/lists/*

# ray[default] rather than the bare `ray` extra: Ray nodes started with `ray start` (compose,
# KubeRay) want its dashboard agent and health endpoints.
COPY packages/tcgen/pyproject.toml packages/tcgen/README.md /src/tcgen/
COPY packages/tcgen/src /src/tcgen/src
RUN pip install "/src/tcgen[ray]" "ray[default]" \
    && rm -rf /src \
    && python -c "import tcgen.service, tcgen.jobs_ray, sys; assert 'torch' not in sys.modules"

RUN useradd --create-home --uid 1000 --shell /bin/bash tcgen \
    && mkdir /data \
    && chown tcgen:tcgen /data
USER tcgen
WORKDIR /home/tcgen
VOLUME /data
EXPOSE 8000

# Inside a container the server must listen on all interfaces, so it needs a token (it refuses
# to start without one unless --insecure): mount one at /run/secrets/tcgen_token.
ENTRYPOINT ["tcgen", "serve", "--data", "/data"]
CMD ["--host", "0.0.0.0", "--port", "8000", "--token-file", "/run/secrets/tcgen_token"]
