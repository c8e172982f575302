"""The settings tables of docs/server.md and docs/deploy.md are what ``Settings`` generates."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_settings_reference_is_current():
    spec = importlib.util.spec_from_file_location("settings_reference",
                                                  ROOT / "scripts" / "settings_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    from server.settings import Settings

    for path in module.PAGES:
        page = path.read_text()
        assert module.render(page) == page, (f"{path.name} is stale: run "
                                             ".venv/bin/python scripts/settings_reference.py")
        for name in Settings.model_fields:
            assert f"`AVATAR_{name.upper()}`" in page
