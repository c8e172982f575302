# syntax=docker/dockerfile:1
# The CPU server image: avatar_runtime + server, no torch (docs/deploy.md). Build from the
# repository root:  docker build -f docker/Dockerfile -t style-avatar:cpu .
ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# --- the dependency layer: pyproject's runtime dependencies only (no extras, so no torch) ----
FROM ${PYTHON_IMAGE} AS deps
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PATH=/opt/venv/bin:$PATH
RUN python -m venv /opt/venv
WORKDIR /src
COPY pyproject.toml ./
COPY scripts/runtime_requirements.py scripts/
RUN python scripts/runtime_requirements.py pyproject.toml > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt

# --- the source, on top of the dependencies ---------------------------------------------------
FROM deps AS app
COPY README.md ./
COPY avatar_runtime ./avatar_runtime
COPY server ./server
COPY clients ./clients
RUN pip install --no-deps . && python -c "import server.app, avatar_runtime.session" \
    && find /opt/venv -depth -type d -path '*/site-packages/*' -name tests -exec rm -rf {} + \
    && python -m pip uninstall -q -y pip setuptools
# (the venv ships without pip and the packages' own test suites: 52 MB of 1194, docs/deploy.md)

# --- the runtime image -------------------------------------------------------------------------
FROM ${PYTHON_IMAGE} AS runtime
# the system packages come from the list `make install` reads, through the same script
COPY apt-packages.txt scripts/install_system_packages.sh /tmp/setup/
RUN printf 'path-exclude=/usr/share/%s/*\n' doc man locale info > /etc/dpkg/dpkg.cfg.d/no-docs \
    && /tmp/setup/install_system_packages.sh /tmp/setup/apt-packages.txt \
    && rm -rf /var/lib/apt/lists/* /tmp/setup \
    && useradd --uid 10001 --no-create-home --home-dir /nonexistent --shell /usr/sbin/nologin avatar
COPY --from=app /opt/venv /opt/venv
COPY avatars/default /app/avatars/default
COPY clients/web /app/clients/web
WORKDIR /app
# A read-only root file system works: the only writes go to /tmp (mount a tmpfs there).
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    HOME=/tmp XDG_CACHE_HOME=/tmp/.cache MESA_SHADER_CACHE_DISABLE=true \
    AVATAR_ENV=production AVATAR_HOST=0.0.0.0 AVATAR_PORT=8000 \
    AVATAR_BUNDLES=/app/avatars AVATAR_WEB_ROOT=/app/clients/web
USER 10001
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen(f\"http://127.0.0.1:{os.environ.get('AVATAR_PORT', '8000')}/livez\", timeout=2)"]
# `python -m server` is `avatar serve`: uvicorn with the production flags of server.settings
CMD ["python", "-m", "server"]
