"""Reproduce docker/Dockerfile's install steps on this machine, then start the server the way
the image's CMD does and check /readyz (no Docker engine runs here).

    .venv/bin/python scripts/image_smoke.py [--keep DIR]

1. the system packages: ``scripts/install_system_packages.sh apt-packages.txt`` (the image's
   list and script; installs only what is missing);
2. a fresh venv, the dependency layer (``scripts/runtime_requirements.py``: no extras, no
   torch), then only the files the Dockerfile copies, installed with ``pip install --no-deps``;
3. the runtime layout (``/app``: the default bundle and the web page) in a temporary
   directory, the Dockerfile's ``ENV`` (parsed from it), its ``CMD`` (``python -m server``), an
   API key (the image listens on 0.0.0.0), a free port;
4. /readyz must answer 200, ``import torch`` must fail in that venv, and SIGTERM must end the
   server with status 0.

Prints each step and exits 1 on the first failure.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCKERFILE = ROOT / "docker" / "Dockerfile"
SOURCES = ("pyproject.toml", "README.md", "avatar_runtime", "server", "clients")


def dockerfile_env(path: Path = DOCKERFILE) -> dict[str, str]:
    """The ``ENV`` of the Dockerfile's last stage, as name -> value."""
    text = path.read_text().replace("\\\n", " ")
    stage = text.rsplit("\nFROM ", 1)[-1]
    env: dict[str, str] = {}
    for line in stage.splitlines():
        if line.startswith("ENV "):
            env.update(re.findall(r"(\w+)=(\S+)", line[4:]))
    return env


def dockerfile_cmd(path: Path = DOCKERFILE) -> list[str]:
    line = [ln for ln in path.read_text().splitlines() if ln.startswith("CMD ")][-1]
    return json.loads(line[4:])


def step(text: str) -> None:
    print(f"==> {text}", flush=True)


def run(cmd: list[str], **kwargs) -> None:  # noqa: ANN003
    subprocess.run(cmd, check=True, **kwargs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", type=Path, help="build here and keep it (default: a temp dir)")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="image-smoke-"))
    try:
        step("system packages from apt-packages.txt")
        run([str(ROOT / "scripts" / "install_system_packages.sh"), str(ROOT / "apt-packages.txt")])
        step(f"fresh venv in {work / 'venv'}")
        run([sys.executable, "-m", "venv", str(work / "venv")])
        python = str(work / "venv" / "bin" / "python")
        reqs = work / "requirements.txt"
        with open(reqs, "w") as f:
            run([python, str(ROOT / "scripts" / "runtime_requirements.py"),
                 str(ROOT / "pyproject.toml")], stdout=f)
        run([python, "-m", "pip", "install", "-q", "-r", str(reqs)])
        src = work / "src"
        src.mkdir()
        for name in SOURCES:
            if (ROOT / name).is_dir():
                shutil.copytree(ROOT / name, src / name,
                                ignore=shutil.ignore_patterns("__pycache__"))
            else:
                shutil.copy(ROOT / name, src / name)
        run([python, "-m", "pip", "install", "-q", "--no-deps", str(src)])
        has_torch = subprocess.run([python, "-c", "import torch"], capture_output=True)
        if has_torch.returncode == 0:
            raise SystemExit("torch is importable in the image's venv")
        step("the image's /app layout and ENV")
        app = work / "app"
        shutil.copytree(ROOT / "avatars" / "default", app / "avatars" / "default")
        shutil.copytree(ROOT / "clients" / "web", app / "clients" / "web")
        env = {k: v.replace("/app", str(app)) for k, v in dockerfile_env().items()}
        env["PATH"] = f"{work / 'venv' / 'bin'}:{os.environ['PATH']}"
        env["HOME"] = env["XDG_CACHE_HOME"] = str(work / "tmp")
        (work / "tmp").mkdir()
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        env |= {"AVATAR_PORT": str(port), "AVATAR_API_KEYS": '["smoke-test-key"]'}
        cmd = dockerfile_cmd()
        step(f"CMD {' '.join(cmd)} on port {port}")
        proc = subprocess.Popen(cmd, cwd=app, env={**os.environ, **env})
        try:
            deadline = time.monotonic() + 120
            while True:
                try:
                    with urllib.request.urlopen(f"http://127.0.0.1:{port}/readyz",
                                                timeout=2) as r:
                        if r.status == 200:
                            print(r.read().decode())
                            break
                except OSError:
                    pass
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise SystemExit("the server did not get ready")
                time.sleep(0.5)
            step("SIGTERM")
            proc.send_signal(signal.SIGTERM)
            if proc.wait(60) != 0:
                raise SystemExit(f"the server exited with {proc.returncode}")
        finally:
            if proc.poll() is None:
                proc.kill()
        step("ok: the image's steps install, start and drain")
        return 0
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
