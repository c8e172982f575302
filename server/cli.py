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
    p = sub.add_parser("drain", help="drain a running server and wait for its sessions to end "
                       "(a Kubernetes preStop hook)")
    p.add_argument("--url", default="http://127.0.0.1:8000")
    p.add_argument("--timeout", type=float, default=None,
                   help="seconds to wait (default: AVATAR_DRAIN_TIMEOUT_S + 5)")
    p.set_defaults(func=_drain)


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
        where = f"AVATAR_{str(first['loc'][0]).upper()}: " if first["loc"] else ""
        raise AvatarError(f"bad settings: {where}"
                          f"{str(first['msg']).removeprefix('Value error, ')}") from None
    serve(settings)
    return 0


def _drain(args: argparse.Namespace) -> int:
    """POST /admin/drain (with the first of ``AVATAR_API_KEYS``), then wait until the server
    holds no session or the time is up; the server itself closes them with 1012 at its drain
    timeout."""
    import json
    import os
    import time
    import urllib.parse
    import urllib.request

    from avatar_runtime.errors import AvatarError

    keys = json.loads(os.environ.get("AVATAR_API_KEYS") or "[]")
    headers = {"Authorization": f"Bearer {keys[0]}"} if keys else {}
    timeout = args.timeout
    if timeout is None:
        timeout = float(os.environ.get("AVATAR_DRAIN_TIMEOUT_S") or 30.0) + 5.0
    if urllib.parse.urlsplit(args.url).scheme not in ("http", "https"):
        raise AvatarError(f"--url must be an http(s) URL, not {args.url!r}")  # for urlopen
    try:
        request = urllib.request.Request(f"{args.url}/admin/drain", method="POST",
                                         headers=headers)
        with urllib.request.urlopen(request, timeout=5):  # nosec B310
            pass
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with urllib.request.urlopen(f"{args.url}/metrics",  # nosec B310
                                        timeout=5) as r:
                metrics = r.read().decode()
            held = next((float(line.split()[1]) for line in metrics.splitlines()
                         if line.startswith("active_sessions ")), 0.0)
            if held == 0:
                return 0
            time.sleep(0.5)
    except OSError as exc:
        raise AvatarError(f"cannot drain {args.url}: {exc}") from None
    return 0
