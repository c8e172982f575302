"""``python -m server``: the same as ``avatar serve`` (settings from ``AVATAR_*`` and flags)."""

import sys

from avatar_runtime.cli import main

sys.exit(main(["serve", *sys.argv[1:]]))
