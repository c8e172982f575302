"""The container files, checked without a Docker engine: lint, one package list, invariants,
and the image's install steps reproduced on this machine (scripts/image_smoke.py)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from server.settings import Settings

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
IMAGES = [DOCKER / "Dockerfile", DOCKER / "Dockerfile.cuda"]
sys.path.insert(0, str(ROOT / "scripts"))
import image_smoke  # noqa: E402
import runtime_requirements  # noqa: E402


@pytest.mark.parametrize("dockerfile", IMAGES, ids=lambda p: p.name)
def test_hadolint_passes(dockerfile):
    hadolint = shutil.which("hadolint") or str(Path(sys.executable).parent / "hadolint")
    out = subprocess.run([hadolint, "--failure-threshold", "warning", str(dockerfile)],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.parametrize("dockerfile", IMAGES, ids=lambda p: p.name)
def test_the_images_and_make_install_read_one_package_list(dockerfile):
    text = dockerfile.read_text()
    assert "COPY apt-packages.txt scripts/install_system_packages.sh /tmp/setup/" in text
    assert "/tmp/setup/install_system_packages.sh /tmp/setup/apt-packages.txt" in text
    make = (ROOT / "Makefile").read_text()
    assert "scripts/install_system_packages.sh apt-packages.txt" in make
    assert "chromium" not in (ROOT / "apt-packages.txt").read_text()  # test-only stays out


@pytest.mark.parametrize("dockerfile", IMAGES, ids=lambda p: p.name)
def test_image_invariants(dockerfile):
    text = dockerfile.read_text()
    lines = text.splitlines()
    assert sum(line.startswith("FROM ") for line in lines) >= 3  # multi-stage
    deps = next(i for i, ln in enumerate(lines) if "pip install -r /tmp/requirements.txt" in ln)
    source = next(i for i, ln in enumerate(lines) if ln.startswith("COPY avatar_runtime"))
    assert deps < source  # the dependency layer comes before the source
    code = "\n".join(ln for ln in lines if not ln.lstrip().startswith("#"))
    assert "torch" not in code
    assert "USER 10001" in text and "useradd --uid 10001" in text
    assert re.search(r"HEALTHCHECK .*\n.*CMD \[.*/livez", text)
    assert json.loads(next(ln for ln in lines if ln.startswith("CMD "))[4:]) == \
        ["python", "-m", "server"]  # exec form; `avatar serve` with the production flags
    assert "COPY avatars/default /app/avatars/default" in text
    env = image_smoke.dockerfile_env(dockerfile)
    assert env["AVATAR_ENV"] == "production" and env["AVATAR_HOST"] == "0.0.0.0"
    assert env["HOME"].startswith("/tmp")  # read-only root: writes go to the tmpfs
    fields = set(Settings.model_fields)
    for name in env:
        if name.startswith("AVATAR_"):
            assert name[7:].lower() in fields, f"{dockerfile.name}: {name} is no setting"
    if dockerfile.name.endswith("cuda"):
        assert env["NVIDIA_DRIVER_CAPABILITIES"] == "compute,utility,graphics"
        assert env["AVATAR_PROFILE"] == "paper"


def test_runtime_requirements_have_no_extras():
    plain = runtime_requirements.requirements(str(ROOT / "pyproject.toml"))
    gpu = runtime_requirements.requirements(str(ROOT / "pyproject.toml"), gpu=True)
    assert not any(r.startswith("torch") for r in plain)
    assert any(r.startswith("onnxruntime>=") for r in plain)
    assert any(r.startswith("onnxruntime-gpu>=") for r in gpu)
    assert not any(r.startswith("onnxruntime>=") for r in gpu)


def test_compose_nginx_and_prometheus():
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    services = compose["services"]
    avatar = services["avatar"]
    assert avatar["read_only"] is True and any(t.startswith("/tmp") for t in avatar["tmpfs"])
    assert avatar["build"]["dockerfile"] == "docker/Dockerfile"
    settings = Settings()
    grace = float(avatar["stop_grace_period"].rstrip("s"))
    assert grace > settings.drain_timeout_s + settings.graceful_shutdown_s
    for name in avatar["environment"]:
        assert name[7:].lower() in Settings.model_fields
    assert services["nginx"]["profiles"] == ["proxy"]
    assert services["prometheus"]["profiles"] == ["metrics"]
    nginx = (DOCKER / "nginx.conf").read_text()
    for needle in ("proxy_set_header Upgrade $http_upgrade", "client_header_timeout 10s",
                   "proxy_buffering off", "access_log off", "server avatar:8000"):
        assert needle in nginx
    body = re.search(r"client_max_body_size (\d+)k", nginx)
    assert body and int(body.group(1)) * 1024 == settings.max_body_bytes
    assert nginx.count("{") == nginx.count("}")
    prom = yaml.safe_load((DOCKER / "prometheus.yml").read_text())
    job = prom["scrape_configs"][0]
    assert job["metrics_path"] == "/metrics"
    assert job["static_configs"][0]["targets"] == ["avatar:8000"]


@pytest.mark.slow
def test_the_image_steps_install_and_serve_here(tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "image_smoke.py"),
                          "--keep", str(tmp_path / "image")], capture_output=True, text=True,
                         timeout=900)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert '"status":"ready"' in out.stdout and "ok: the image's steps" in out.stdout


def test_the_build_context_is_what_the_dockerfiles_copy():
    """.dockerignore ignores everything but an allowlist: every COPY source is on it, and the
    checkout's bulk (.git, .venv, runs/, training) is not."""
    lines = [ln.strip() for ln in (ROOT / ".dockerignore").read_text().splitlines()
             if ln.strip() and not ln.startswith("#")]
    assert lines[0] == "*"
    allowed = [ln[1:].rstrip("/") for ln in lines if ln.startswith("!")]
    sources = set()
    for dockerfile in IMAGES:
        for ln in dockerfile.read_text().splitlines():
            if ln.startswith("COPY ") and "--from=" not in ln:
                sources.update(ln.split()[1:-1])
    assert sources
    for src in sources:
        assert any(src == a or src.startswith(a + "/") for a in allowed), src
    for bulk in (".git", ".venv", "runs", "training", "tests", "avatars"):
        assert bulk not in allowed
