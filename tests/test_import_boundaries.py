"""The import arrows of DESIGN.md section 2, checked at run time and in the source.

``server -> avatar_runtime <- training <- exporters``; clients import none of ours; the serving
path never loads torch, and the runtime never loads the web framework.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: package -> top-level modules it must never import (ours and third-party).
FORBIDDEN = {
    "avatar_runtime": {
        "torch",
        "fastapi",
        "starlette",
        "uvicorn",
        "server",
        "training",
        "exporters",
        "clients",
        "onnx",
    },
    "server": {"torch", "training", "exporters", "clients", "onnx"},
    "training": {"server", "exporters", "clients", "fastapi"},
    "exporters": {"server", "clients", "fastapi"},
    "clients": {"avatar_runtime", "server", "training", "exporters", "torch"},
}


def _loaded_after(statement: str) -> set[str]:
    code = f"import sys\n{statement}\nprint(' '.join(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        check=True,
    )
    return set(out.stdout.split())


def test_runtime_loads_neither_torch_nor_fastapi() -> None:
    mods = _loaded_after(
        "import avatar_runtime, avatar_runtime.bundle, avatar_runtime.render.raster, "
        "avatar_runtime.session, avatar_runtime.media, avatar_runtime.bench, avatar_runtime.cli; "
        "avatar_runtime.cli.build_parser()"
    )
    assert "torch" not in mods
    assert "fastapi" not in mods and "starlette" not in mods
    assert "avatar_runtime.render.raster" in mods  # the import really happened
    assert "avatar_runtime.session.session" in mods and "training.cli" in mods


def test_server_loads_no_torch() -> None:
    mods = _loaded_after(
        "import server.run, server.cli, server.routes.stream; from server.app import create_app; "
        "from server.settings import Settings; create_app(Settings()).openapi()"
    )
    assert "server.routes.sessions" in mods and "fastapi" in mods  # the app was built
    assert "torch" not in mods and "onnx" not in mods and "training" not in mods


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_source_import_arrows(package: str) -> None:
    offenders = [
        f"{path.relative_to(ROOT)} imports {sorted(_imports(path) & FORBIDDEN[package])}"
        for path in sorted((ROOT / package).rglob("*.py"))
        if _imports(path) & FORBIDDEN[package]
    ]
    assert not offenders, "; ".join(offenders)
