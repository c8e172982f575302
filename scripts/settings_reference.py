"""Rewrite the settings table of docs/server.md and docs/deploy.md from the ``Settings`` model.

    .venv/bin/python scripts/settings_reference.py [--check]

``--check`` only says whether the pages are current (exit 1 if not); tests/server/test_docs.py
runs the same comparison, so a stale table fails ``make test``.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PAGES = (ROOT / "docs" / "server.md", ROOT / "docs" / "deploy.md")
BEGIN, END = "<!-- settings:begin -->\n", "<!-- settings:end -->"


def render(page: str) -> str:
    from server.settings import settings_reference

    head, rest = page.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}{settings_reference()}{END}{tail}"


def main() -> int:
    stale = []
    for path in PAGES:
        page = path.read_text()
        new = render(page)
        if new == page:
            continue
        stale.append(path.relative_to(ROOT))
        if "--check" not in sys.argv[1:]:
            path.write_text(new)
    if "--check" in sys.argv[1:]:
        print(f"stale: {', '.join(map(str, stale))}" if stale else "the settings tables are "
              "current")
        return 1 if stale else 0
    print(f"wrote the settings table of {', '.join(map(str, stale)) or 'nothing (current)'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
