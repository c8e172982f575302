"""The machine line every benchmark prints first (DESIGN.md section 7: figures name the machine)."""

from __future__ import annotations

import os
import platform

from avatar_runtime.session.capacity import cpu_model


def machine_line() -> str:
    """``machine: <cpu>, <n> logical cores, <os>, python <version>``."""
    return (f"machine: {cpu_model()}, {os.cpu_count()} logical cores, {platform.platform()}, "
            f"python {platform.python_version()}")
