"""``avatar serve``: the server, with flags over the ``AVATAR_*`` settings."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub) -> None:  # noqa: ANN001 (argparse subparsers)
    """Add ``serve`` to the ``avatar`` subparsers."""
    p = sub.add_parser("serve", help="serve the avatars over HTTP and WebSocket",
                       description="Flags override the AVATAR_* environment settings "
                                   "(docs/server.md lists them all).")
    p.add_argument("--host", help="interface (default 127.0.0.1; others need AVATAR_API_KEYS)")
    p.add_argument("--port", type=int, help="port (default 8000)")
    p.add_argument("--bundles", type=Path, help="directory of avatar bundles, or one bundle "
                   "(default: avatars/)")
    p.add_argument("--profile", choices=("cpu", "paper"), help="runtime profile (default cpu)")
    p.set_defaults(func=_serve)


def _serve(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from avatar_runtime.errors import AvatarError
    from server.run import serve
    from server.settings import Settings

    overrides = {k: v for k, v in (("host", args.host), ("port", args.port),
                                   ("bundles", args.bundles), ("profile", args.profile))
                 if v is not None}
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        first = exc.errors(include_url=False)[0]
        raise AvatarError(f"bad settings: {str(first['msg']).removeprefix('Value error, ')}") \
            from None
    serve(settings)
    return 0
