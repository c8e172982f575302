"""Rewrite the settings table of docs/server.md from the ``Settings`` model.

    .venv/bin/python scripts/settings_reference.py [--check]

``--check`` only says whether the page is current (exit 1 if not); tests/server/test_docs.py
runs the same comparison, so a stale table fails ``make test``.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PAGE = ROOT / "docs" / "server.md"
BEGIN, END = "<!-- settings:begin -->\n", "<!-- settings:end -->"


def render(page: str) -> str:
    from server.settings import settings_reference

    head, rest = page.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}{settings_reference()}{END}{tail}"


def main() -> int:
    page = PAGE.read_text()
    new = render(page)
    if "--check" in sys.argv[1:]:
        current = new == page
        print("docs/server.md settings table is " + ("current" if current else "stale"))
        return 0 if current else 1
    PAGE.write_text(new)
    print(f"wrote the settings table of {PAGE.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
