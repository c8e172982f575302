"""The machine line every benchmark prints first (DESIGN.md section 7: figures name the machine)."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path
from typing import Any

from avatar_runtime.session.capacity import cpu_model


def machine_line() -> str:
    """``machine: <cpu>, <n> logical cores, <os>, python <version>``."""
    return (f"machine: {cpu_model()}, {os.cpu_count()} logical cores, {platform.platform()}, "
            f"python {platform.python_version()}")


def write_json(path: str | Path, doc: Any) -> None:
    """A benchmark's figures as indented JSON at ``path`` (folders made as needed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1, default=str) + "\n")
