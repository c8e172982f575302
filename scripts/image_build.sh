#!/usr/bin/env bash
# Build docker/Dockerfile unchanged with podman (no Docker engine or registry is reachable here)
# and check the container: non-root, no torch, /readyz, a session, the health check, a read-only
# root with a tmpfs /tmp, and a SIGTERM drain that exits 0. docs/deploy.md has the figures.
#
#   sudo scripts/image_build.sh            # TAG=style-avatar:cpu PORT=18000 to change
#
# What it takes on a Debian 12 VM (each step is skipped when already done):
# - podman, buildah, mmdebstrap and runc from Debian;
# - containers.conf: runc (crun refuses this VM's hybrid cgroup layout), cgroupfs, the file
#   events logger, and default ulimits within the VM's hard limits (it cannot raise them);
# - the base image: a bookworm rootfs from mmdebstrap (python3, venv, pip, CA certificates and
#   python-is-python3, since the Dockerfile calls `python`), imported and passed as PYTHON_IMAGE;
# - pip inside the build reads this machine's CA bundle and pip configuration, mounted for the
#   build steps only (never into a layer);
# - --format docker: the OCI format silently drops the HEALTHCHECK.
set -euo pipefail
cd "$(dirname "$0")/.."
TAG=${TAG:-style-avatar:cpu}
BASE=${BASE:-localhost/bookworm-python:latest}
PORT=${PORT:-18000}
WORK=${WORK:-/var/tmp/avatar-image}
KEY=${KEY:-image-smoke-key-$(date +%s)}
NAME=avatar-image-smoke
mkdir -p "$WORK"

need=()
for p in podman buildah mmdebstrap runc; do command -v "$p" >/dev/null || need+=("$p"); done
if ((${#need[@]})); then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}"
fi

conf=/etc/containers/containers.conf
if ! grep -q 'runtime = "runc"' "$conf" 2>/dev/null; then
  mkdir -p /etc/containers
  cat > "$conf" <<'EOF'
[containers]
default_ulimits = ["nofile=20000:20000", "nproc=32768:32768"]
[engine]
runtime = "runc"
cgroup_manager = "cgroupfs"
events_logger = "file"
EOF
fi

if ! podman image exists "$BASE"; then
  mmdebstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates,python-is-python3 \
    bookworm "$WORK/rootfs.tar"
  podman import --change 'CMD ["python3"]' "$WORK/rootfs.tar" "$BASE"
fi

mounts=()
for f in /etc/ssl/certs /etc/pip.conf /etc/xdg/pip /root/.config/pip /opt/wheels /opt/pypi /opt/pypi-more; do
  [[ -e $f ]] && mounts+=(--volume "$f:$f:ro")
done
t0=$(date +%s)
podman build --format docker --build-arg "PYTHON_IMAGE=$BASE" "${mounts[@]}" \
  -f docker/Dockerfile -t "$TAG" .
echo "build: $(($(date +%s) - t0)) s"

size=$(podman image inspect --format '{{.Size}}' "$TAG")
gz=$(podman save "$TAG" 2>/dev/null | gzip -1 | wc -c)
echo "image: $((size / 1000000)) MB, $((gz / 1000000)) MB gzipped"
echo "uid: $(podman run --rm "$TAG" id -u)"
podman run --rm "$TAG" python -c "import importlib.util as u, sys; sys.exit(u.find_spec('torch') is not None)" \
  && echo "torch: absent"

podman rm -f "$NAME" >/dev/null 2>&1 || true
t0=$(date +%s%N)
podman run -d --name "$NAME" --network host --read-only --tmpfs /tmp \
  -e AVATAR_PORT="$PORT" -e AVATAR_API_KEYS="[\"$KEY\"]" "$TAG" >/dev/null
until curl -fs "http://127.0.0.1:$PORT/readyz" >/dev/null; do
  [[ $(podman inspect -f '{{.State.Running}}' "$NAME") == true ]] || { podman logs "$NAME"; exit 1; }
  sleep 0.2
done
echo "readyz 200 after $((($(date +%s%N) - t0) / 1000000)) ms"
curl -fs -H "Authorization: Bearer $KEY" -H 'Content-Type: application/json' -d '{}' \
  "http://127.0.0.1:$PORT/v1/sessions" | python3 -c "import json, sys; print('session:', json.load(sys.stdin)['session_id'][:8])"
if [[ -x .venv/bin/avatar-client ]]; then  # the whole path in the image: TTS, EGL, encoder
  .venv/bin/avatar-client --url "http://127.0.0.1:$PORT" --key "$KEY" \
    say "Hello from inside the container." --out "$WORK/say.webm" | sed 's/^/say: /'
fi
podman healthcheck run "$NAME" && echo "healthcheck: healthy"
t0=$(date +%s%N)
podman stop -t 30 "$NAME" >/dev/null
echo "SIGTERM: exit $(podman inspect -f '{{.State.ExitCode}}' "$NAME") after $((($(date +%s%N) - t0) / 1000000)) ms"
podman logs "$NAME" 2>&1 | grep -c Traceback | sed 's/^/tracebacks: /' || true
podman rm "$NAME" >/dev/null
