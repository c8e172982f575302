#!/usr/bin/env bash
# The prepared GPU check (issue 19): times the paper renderer, the face decoders and the raster
# on one NVIDIA GPU and prints streams per GPU; all the logic is in scripts/gpu_check.py.
#
# The GPU machine has torch with CUDA, onnx and a CPU-only onnxruntime, but no moderngl,
# glcontext or pydantic (the runtime's bundle loader and face_vae.py need pydantic), and nothing
# can be downloaded there. So prepare cp312 wheels here, once (about 3 MB; runs/ is git-ignored):
#
#   pip download --only-binary=:all: --python-version 3.12 --platform manylinux2014_x86_64 \
#       -d runs/gpu-wheels moderngl glcontext pydantic
#
# Optional, if that machine's image lacks libEGL (the raster then says so): the GL loader
# packages, unpacked there by --gl-debs (as root, only when libEGL.so.1 is missing):
#
#   mkdir -p runs/gl-debs /tmp/amd64/partial && cd runs/gl-debs && \
#   o='-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64' && \
#   apt-get $o update && apt-get $o download libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2
#
# Run (on the GPU machine: the device tool with carry ["runs/gpu-wheels"] or
# ["runs/gpu-wheels", "runs/gl-debs"]; figures go to $OUT/gpu_check.json when $OUT is set):
#
#   bash scripts/gpu_check.sh --wheels runs/gpu-wheels [--gl-debs runs/gl-debs]
#
# Here, without a GPU (seconds to a minute; the test runs this):
#
#   bash scripts/gpu_check.sh --device cpu --quick
#
# Other arguments go to gpu_check.py (--help). PYTHON=... picks the interpreter (default python3).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="${PYTHON:-$(command -v python3 || command -v python || true)}"
if [ -z "$py" ]; then
    echo "gpu_check: no python3 on PATH (set PYTHON=...)" >&2
    exit 2
fi

# --gl-debs is ours; everything else is passed on.
gl_debs=""
args=()
while [ $# -gt 0 ]; do
    case "$1" in
        --gl-debs) gl_debs="${2:?--gl-debs needs a folder}"; shift 2 ;;
        --gl-debs=*) gl_debs="${1#*=}"; shift ;;
        *) args+=("$1"); shift ;;
    esac
done

ldconfig_bin="$(command -v ldconfig || echo /sbin/ldconfig)"
if [ -n "$gl_debs" ]; then
    if "$ldconfig_bin" -p 2>/dev/null | grep -q 'libEGL\.so\.1'; then
        echo "gpu_check: libEGL.so.1 is installed; not unpacking $gl_debs"
    elif [ "$(id -u)" != 0 ]; then
        echo "gpu_check: --gl-debs needs root (it unpacks into /); skipped" >&2
    else
        echo "gpu_check: unpacking the GL loader packages from $gl_debs into /"
        for f in "$gl_debs"/*.deb; do [ -e "$f" ] && dpkg -x "$f" /; done
        "$ldconfig_bin"
    fi
fi

# NVIDIA's EGL vendor file, where the driver mount has one and nothing else was chosen: without
# it glvnd may find no vendor (or Mesa's llvmpipe) and the raster would not run on the GPU.
nv_egl=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
if [ -z "${__EGL_VENDOR_LIBRARY_FILENAMES:-}" ] && [ -f "$nv_egl" ]; then
    export __EGL_VENDOR_LIBRARY_FILENAMES="$nv_egl"
    echo "gpu_check: __EGL_VENDOR_LIBRARY_FILENAMES=$nv_egl"
fi

export PYTHONPATH="$root${PYTHONPATH:+:$PYTHONPATH}"
export PYTHONUNBUFFERED=1
echo "gpu_check: $py ($("$py" --version 2>&1)), PYTHONPATH=$PYTHONPATH"
echo "gpu_check: $py scripts/gpu_check.py ${args[*]:-}"
exec "$py" "$root/scripts/gpu_check.py" ${args[@]+"${args[@]}"}
