# One image for the API server, the workers and the CLI (see docs/service.md):
#
#   docker compose build                  # torch from the default index: the CUDA build (GPU workers)
#   docker compose build --build-arg TORCH_INDEX_URL=<PyTorch's CPU wheel index>   # small CPU image
#   docker run --rm -v "$PWD:/work" lasst:latest lasst stylize /work/room.ply --prompt floor="wooden floor" -o /work/out
#
# The viewers' three.js and the API docs' Swagger UI and Redoc come from npm (package-lock.json),
# never from a CDN; .npmrc says how npm installs them (no peer dependencies, no install scripts).
# The image installs the wheel built from the repository, as a user installs it: the wheel
# carries those files, the front-end modules and the migrations (setup.py), so nothing of the
# checkout is left in the image.

FROM node:20-slim AS web
WORKDIR /app
COPY package.json package-lock.json .npmrc ./
RUN npm ci --no-audit --no-fund --loglevel=error

FROM python:3.11-slim
ARG TORCH_SPEC="torch==2.13.0"
ARG TORCH_INDEX_URL=""
ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    LASST_DATA_DIR=/data \
    HF_HOME=/data/hf-cache \
    TORCHINDUCTOR_CACHE_DIR=/data/compile-cache
WORKDIR /app
# The Debian packages whose libraries the wheels load (scripts/check-shared-libs checks this)
# and g++, which builds the compiled CLIP and VCDN kernels (kept in /data/compile-cache).
COPY scripts/system-packages.txt /tmp/system-packages.txt
RUN apt-get update -qq \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        $(sed 's/#.*//' /tmp/system-packages.txt) \
 && rm -rf /var/lib/apt/lists/* /tmp/system-packages.txt
RUN pip install ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"} "$TORCH_SPEC"
WORKDIR /src
COPY pyproject.toml setup.py MANIFEST.in README.md alembic.ini package.json package-lock.json .npmrc ./
COPY lasst ./lasst
COPY server ./server
COPY worker ./worker
COPY study_app ./study_app
COPY static ./static
COPY migrations ./migrations
COPY --from=web /app/node_modules ./node_modules
RUN pip wheel --no-deps -w /tmp/wheels . \
 && pip install "$(ls /tmp/wheels/lasst-*.whl)[server]" \
 && cd / && rm -rf /src /tmp/wheels
WORKDIR /app
RUN useradd --create-home --uid 1000 lasst && mkdir -p /data && chown lasst /data
USER lasst
VOLUME ["/data"]
EXPOSE 8000
CMD ["lasst", "serve", "--no-worker", "--host", "0.0.0.0", "--port", "8000"]
