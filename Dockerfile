# One CPU image for every crar service (actor, learner, api). No CUDA wheels: torch comes from the
# PyTorch CPU index, so the image stays small.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1

RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0

WORKDIR /app
COPY pyproject.toml README.md ./
COPY crar_common ./crar_common
COPY services ./services
RUN pip install '.[services]'

# non-root; checkpoints live on a volume mounted at /data
RUN useradd --create-home --uid 10001 crar && mkdir -p /data/checkpoints && chown -R crar:crar /data
USER crar
WORKDIR /home/crar

CMD ["crar", "--help"]
