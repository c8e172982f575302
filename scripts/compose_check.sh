#!/usr/bin/env bash
# Run docker/compose.yaml's server and nginx proxy with podman-compose (Debian's package), and
# speak through the proxy: /readyz, a session, a WebSocket stream, then `down`. No registry is
# reachable here, so the proxy is Debian's nginx in a local image (NGINX_IMAGE); the official
# nginx image takes the same nginx.conf. Run scripts/image_build.sh first (the server image).
#
#   sudo scripts/compose_check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
BASE=${BASE:-localhost/bookworm-python:latest}
export NGINX_IMAGE=${NGINX_IMAGE:-localhost/nginx-debian:bookworm}
export AVATAR_API_KEY=${AVATAR_API_KEY:-compose-smoke-key-$(date +%s)}
WORK=${WORK:-/var/tmp/avatar-image}
mkdir -p "$WORK"
# Debian's podman-compose (1.0.3) has no --profile: a newer one from PyPI, in its own venv
PC=${PODMAN_COMPOSE:-/opt/podman-compose/bin/podman-compose}
if [[ ! -x $PC ]]; then
  python3 -m venv /opt/podman-compose && /opt/podman-compose/bin/pip install -q podman-compose
fi

if ! podman image exists "$NGINX_IMAGE"; then
  podman build --format docker -t "$NGINX_IMAGE" -f - "$WORK" <<DOCKERFILE
FROM $BASE
RUN apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends nginx \
    && rm -rf /var/lib/apt/lists/*
CMD ["nginx", "-g", "daemon off;"]
DOCKERFILE
fi

compose=("$PC" -f docker/compose.yaml --profile proxy)
"${compose[@]}" up -d
trap '"${compose[@]}" down >/dev/null 2>&1 || true' EXIT
t0=$(date +%s%N)
until curl -fs http://127.0.0.1:8080/readyz >/dev/null; do
  (( ($(date +%s%N) - t0) / 1000000000 < 90 )) || { "${compose[@]}" logs; exit 1; }
  sleep 0.5
done
echo "proxy /readyz 200 after $((($(date +%s%N) - t0) / 1000000)) ms"
.venv/bin/avatar-client --url http://127.0.0.1:8080 --key "$AVATAR_API_KEY" \
  say "Hello through the proxy." --out "$WORK/proxy.webm" | sed 's/^/say via nginx: /'
"${compose[@]}" logs avatar 2>&1 | grep -c Traceback | sed 's/^/tracebacks: /' || true
t0=$(date +%s%N)
"${compose[@]}" down >/dev/null 2>&1
echo "down after $((($(date +%s%N) - t0) / 1000000)) ms"
trap - EXIT
