# One CPU image for every crar service (actor, learner, api), and, where no registry can be
# reached, for the cluster's Redis too (it carries Debian's redis-server).
#
#   docker build -t crar:latest .                                   # official Python image, torch
#                                                                   # from the PyTorch CPU index
#   docker build --build-arg BASE_IMAGE=crar-base:bookworm -t crar:latest .   # a local base
#
# Build arguments:
#   BASE_IMAGE   a Debian-based image with python3 (3.11) and python3-venv; default the official
#                python:3.11-slim. docs/DEPLOY.md builds one with debootstrap for machines
#                without a registry.
#   TORCH_INDEX  where the CPU build of torch comes from (default the PyTorch CPU index). A
#                torch-*.whl placed in docker/extra/wheels/ is installed instead (no index asked).
# docker/extra/ca.pem, when present, is the CA bundle pip trusts (a TLS-intercepting proxy). It is
# read only in the build stage; the final image never holds it, and git ignores it.
ARG BASE_IMAGE=python:3.11-slim

FROM ${BASE_IMAGE} AS build
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ARG TORCH_VERSION=2.13.0
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PATH=/opt/venv/bin:$PATH
COPY docker/extra/ /tmp/extra/
RUN python3 -m venv /opt/venv
RUN if [ -s /tmp/extra/ca.pem ]; then export PIP_CERT=/tmp/extra/ca.pem; fi; \
    if ls /tmp/extra/wheels/torch-*.whl >/dev/null 2>&1; then pip install /tmp/extra/wheels/torch-*.whl; \
    else pip install --index-url "$TORCH_INDEX" "torch==$TORCH_VERSION"; fi
WORKDIR /src
COPY pyproject.toml README.md ./
COPY crar_common ./crar_common
COPY services ./services
RUN if [ -s /tmp/extra/ca.pem ]; then export PIP_CERT=/tmp/extra/ca.pem; fi; pip install '.[services]'
# compile the acting kernels (crar_common/jit.py) and the API's scan lexer (services/api/jsonscan.py)
# into the packages' numba caches, so containers load them instead of compiling at start (a
# container on another CPU model compiles its own)
RUN python -c "from crar_common import jit; print('acting kernels compiled in %.1f s' % jit.warm_up()); \
from services.api import jsonscan; jsonscan.warm_up()"

FROM ${BASE_IMAGE}
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PATH=/opt/venv/bin:$PATH
# redis-server: the cluster's Redis where no registry serves redis:7.2-alpine (CRAR_REDIS_IMAGE)
RUN command -v redis-server >/dev/null || (apt-get update \
    && apt-get install -y --no-install-recommends redis-server && rm -rf /var/lib/apt/lists/*)
COPY --from=build /opt/venv /opt/venv
# non-root; checkpoints and Redis data live on volumes mounted under /data
RUN useradd --create-home --uid 10001 crar && mkdir -p /data/checkpoints /data/redis \
    && chown -R crar:crar /data
USER crar
WORKDIR /home/crar
CMD ["crar", "--help"]
