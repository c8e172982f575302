"""The web client (``clients/web``) at ``/``, its files under ``/web/``; not in the OpenAPI.

The server only serves the directory (it imports nothing of the client); without one (an image
built without it, or ``AVATAR_WEB_ROOT`` unset and no checkout) ``/`` is a JSON 404.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles


def mount_web(app: FastAPI, root: Path) -> None:
    """Serve ``root/index.html`` at ``/`` and ``root`` under ``/web/``."""
    index = root / "index.html"
    app.mount("/web", StaticFiles(directory=root), name="web")

    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(index, media_type="text/html",
                            headers={"Cache-Control": "no-cache",
                                     "X-Content-Type-Options": "nosniff"})
