"""``POST /v1/render``: one utterance to one encoded file, no session, no clock.

WebM (VP8 or VP9) keeps the alpha matte; MP4 (H.264) has none, so its frames are composited over
``background``. With ``tts`` the file has the speech too (Opus in WebM, AAC in MP4). The render
runs on the avatar's compute workers off the event loop, one at a time per server (it shares the
cores with the live streams); a second one meanwhile gets 503 with Retry-After.
"""

from __future__ import annotations

import asyncio
import re
import tempfile
from pathlib import Path as FilePath
from typing import Annotated, Literal

from fastapi import APIRouter, Response
from pydantic import Field, field_validator

from avatar_runtime.session import Utterance, render_to_file
from server.deps import AUTH, Key, State, errors
from server.errors import Invalid, Unavailable

router = APIRouter(tags=["render"])
COLOUR = re.compile(r"^#[0-9a-fA-F]{6}$")
MEDIA_TYPES = {"webm": "video/webm", "mp4": "video/mp4"}


class RenderRequest(Utterance):
    """An utterance (the fields of ``say``) and how to encode it."""

    avatar: Annotated[str, Field(min_length=1, max_length=64)] | None = None
    format: Literal["webm", "mp4"] = "webm"
    codec: Literal["vp8", "vp9", "h264"] | None = None
    """webm: vp8 (default) or vp9; mp4: h264."""
    background: Annotated[str, Field(pattern=COLOUR.pattern)] = "#ffffff"
    """``#rrggbb`` under the avatar in MP4 (which has no alpha)."""

    @field_validator("codec")
    @classmethod
    def _codec(cls, codec: str | None, info) -> str | None:  # noqa: ANN001
        fmt = info.data.get("format", "webm")
        if codec is not None and (codec == "h264") != (fmt == "mp4"):
            raise ValueError(f"codec {codec} does not go in {fmt}: webm takes vp8/vp9, mp4 h264")
        return codec


@router.post("/v1/render", response_class=Response,
             summary="Render one utterance to a WebM (alpha) or MP4 file",
             responses={200: {"content": {"video/webm": {}, "video/mp4": {}}},
                        **errors(*AUTH, 404, 503)})
async def render(state: State, _: Key, body: RenderRequest) -> Response:
    avatars = state.avatars
    avatar = avatars.get(body.avatar or avatars.default_id or "default")
    fields = set(Utterance.model_fields) & body.model_fields_set
    utterance = Utterance.model_validate(body.model_dump(include=fields))
    if state.renders.locked():
        raise Unavailable("a render is already running; try again shortly", code="busy",
                          retry_after_s=5)
    h = body.background.lstrip("#")
    colour = (int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16))
    async with state.renders:
        with tempfile.TemporaryDirectory(prefix="avatar-render-") as tmp:
            path = FilePath(tmp) / f"render.{body.format}"
            frames = await asyncio.to_thread(
                render_to_file, avatar.engine, utterance, path, seed=state.settings.seed or 0,
                max_duration_s=state.settings.max_utterance_s, codec=body.codec,
                background=colour)
            if frames == 0:
                raise Invalid("the utterance has no frames")
            data = path.read_bytes()
    return Response(data, media_type=MEDIA_TYPES[body.format],
                    headers={"X-Frames": str(frames), "X-Fps": str(avatar.engine.fps)})
