"""``/v1/sessions``: create (admission), say, interrupt, style, look up, delete.

A session is made here and streamed over ``WS /v1/sessions/{id}/stream`` with the ticket this
returns (``routes/stream.py``, docs/protocol.md). Sessions belong to the key that made them;
another key's session is a 404.
"""

from __future__ import annotations

import base64
import json
from typing import Annotated, Any, Literal

from fastapi import APIRouter, File, Form, Path, Request, Response, UploadFile
from pydantic import BaseModel, ConfigDict, Field

from avatar_runtime.session import Style, Utterance
from avatar_runtime.session.utterance import parse_model
from server.deps import AUTH, Key, State, errors
from server.errors import Invalid
from server.protocol import CloseCode, StreamClose

router = APIRouter(prefix="/v1/sessions", tags=["sessions"])
SessionId = Annotated[str, Path(max_length=64)]


class CreateSession(BaseModel):
    model_config = ConfigDict(extra="forbid")

    avatar: Annotated[str, Field(min_length=1, max_length=64)] | None = None
    """The avatar id (GET /v1/avatars); default: the server's default avatar."""
    format: Literal["rgba", "webm-vp8", "webm-vp9", "mp4-h264-packed"] = "rgba"
    """Video payload of the stream: raw RGBA with the matte in A, or a live stream for a
    MediaSource: WebM (VP8 or VP9 with alpha) or fragmented MP4 (H.264, the matte packed beside
    the colour); docs/protocol.md."""
    style: Style | None = None
    """The style the session starts in; default: the avatar's default preset."""
    tts: bool = True
    """Speak text utterances with the built-in TTS (audio is streamed) unless one says
    otherwise; False: text moves the face in silence."""
    sidecar: bool = False
    """Also send, before each video frame, a ``frame`` text message with the frame's animation
    parameters ``[x_mouth | x_eyes | x_pose]`` (518) and its viseme as OVR, Azure and Polly
    IDs: enough to drive another avatar from the same animation (docs/protocol.md)."""


class SessionCreated(BaseModel):
    session_id: str
    stream_url: str
    """``ws(s)://`` URL of the stream; open it with the ticket within ``expires_in_s``."""
    whep_url: str
    """``http(s)://`` URL to POST a WHEP offer to (``application/sdp``, the ticket as ``Bearer``)
    instead of opening ``stream_url``: the session then plays over WebRTC (docs/protocol.md)."""
    session_url: str
    """``http(s)://`` URL of the session (``/say``, ``/interrupt``, ``/style``, DELETE) on the
    replica that holds it."""
    ticket: str
    """Single use, for this session only: the subprotocol ``avatar.ticket.<ticket>`` (with
    ``avatar.v1``) or ``?ticket=``."""
    expires_in_s: float
    avatar: str
    fps: int
    width: int
    height: int
    format: str


class SayResult(BaseModel):
    utterance_id: str
    duration_s: float
    """Length of the utterance's frames, lead and trail silence included."""
    frames: int
    """Video frames the utterance will stream (``duration_s`` x fps)."""
    visemes: list[int]
    """The viseme ID of each frame (OVR-15 order)."""
    alignment: str | None = None
    """For audio: how its timings were found (``auto`` runs sphinx, else warp; ``words+...``
    without a transcript); docs/speech.md."""
    transcript: str | None = None
    """For audio: the transcript given, or the words recognised in it."""


class InterruptRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    utterance_id: Annotated[str, Field(min_length=1, max_length=32)] | None = None
    """One utterance; omitted: the one playing and every queued one."""


class StyleRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    style: Style


@router.post("", status_code=201, response_model=SessionCreated,
             summary="Create a session (admission control: 503 at capacity or draining, 429 "
                     "over the key's limits, both with Retry-After)",
             responses=errors(*AUTH, 404, 429, 503))
async def create(state: State, key: Key, body: CreateSession, request: Request) -> Any:
    avatars = state.avatars
    avatar = avatars.get(body.avatar or avatars.default_id or "default")
    session, ticket = state.manager.create(key, avatar, style=body.style, tts=body.tts,
                                           sidecar=body.sidecar, video_format=body.format)
    base = state.settings.public_url or str(request.base_url).rstrip("/")
    ws_base = "wss" + base[5:] if base.startswith("https") else "ws" + base[4:]
    w, h = avatar.engine.size
    return SessionCreated(session_id=session.id, ticket=ticket,
                          stream_url=f"{ws_base}/v1/sessions/{session.id}/stream",
                          session_url=f"{base}/v1/sessions/{session.id}",
                          whep_url=f"{base}/v1/sessions/{session.id}/whep",
                          expires_in_s=state.settings.ticket_ttl_s, avatar=avatar.id,
                          fps=avatar.engine.fps, width=w, height=h, format=body.format)


@router.get("/{session_id}", summary="A session's state", responses=errors(*AUTH, 404))
async def get(state: State, key: Key, session_id: SessionId) -> dict[str, Any]:
    return state.manager.get(session_id, key).info()


@router.post("/{session_id}/say", response_model=SayResult,
             summary="Queue an utterance: exactly one of text, audio (base64, optional "
                     "transcript), phonemes, visemes, polly_marks, azure_visemes, textgrid; "
                     "optional style and tts", responses=errors(*AUTH, 404, 409, 413, 503))
async def say(state: State, key: Key, session_id: SessionId, body: Utterance) -> Any:
    session = state.manager.get(session_id, key)
    if not session.tts and body.text is not None and body.tts is None:
        body = body.model_copy(update={"tts": False})
    return await _say(session, body)


@router.post("/{session_id}/say/audio", response_model=SayResult,
             summary="Queue speech audio uploaded as multipart/form-data (any container; "
                     "optional transcript and style)", responses=errors(*AUTH, 404, 409, 413, 503))
async def say_audio(state: State, key: Key, session_id: SessionId,
                    audio: Annotated[UploadFile, File(description="speech: WAV, FLAC, MP3, "
                                                      "Ogg/WebM Opus, AAC/M4A")],
                    transcript: Annotated[str | None, Form(max_length=20_000)] = None,
                    style: Annotated[str | None, Form(max_length=8192,
                                                      description="a preset name or a style "
                                                      "as JSON")] = None) -> Any:
    session = state.manager.get(session_id, key)
    data = await audio.read()
    fields: dict[str, Any] = {"audio": base64.b64encode(data).decode("ascii")}
    if transcript is not None and transcript.strip():
        fields["transcript"] = transcript
    if style is not None:
        try:
            fields["style"] = json.loads(style) if style.lstrip()[:1] in ("{", "[") else style
        except json.JSONDecodeError:
            raise Invalid("style is neither a preset name nor JSON") from None
    return await _say(session, parse_model(Utterance, fields, "utterance"))


async def _say(session: Any, body: Utterance) -> SayResult:
    session.touch()
    uid = await session.runtime.say(body)
    tl = session.runtime.timelines[uid]
    audio = body.audio is not None
    return SayResult(utterance_id=uid, duration_s=tl.duration_s, frames=len(tl.visemes),
                     visemes=tl.visemes.tolist(), alignment=tl.alignment,
                     transcript=tl.text if audio else None)


@router.post("/{session_id}/interrupt", summary="Stop one utterance, or all",
             responses=errors(*AUTH, 404, 409))
async def interrupt(state: State, key: Key, session_id: SessionId,
                    body: InterruptRequest | None = None) -> dict[str, list[str]]:
    session = state.manager.get(session_id, key)
    uid = None if body is None else body.utterance_id
    stopped = await session.runtime.interrupt(uid)
    if session.connection is not None:
        session.connection.queue.drop_utterances(set(stopped))
    session.touch()
    return {"interrupted": stopped}


@router.post("/{session_id}/style", summary="Change the session's style (idle and later "
             "utterances without their own)", responses=errors(*AUTH, 404, 409))
async def set_style(state: State, key: Key, session_id: SessionId,
                    body: StyleRequest) -> dict[str, bool]:
    session = state.manager.get(session_id, key)
    await session.runtime.set_style(body.style)
    session.touch()
    return {"ok": True}


@router.delete("/{session_id}", status_code=204, response_class=Response,
               summary="End a session (its stream closes with 1000)",
               responses=errors(*AUTH, 404))
async def delete(state: State, key: Key, session_id: SessionId) -> Response:
    session = state.manager.get(session_id, key)
    await state.manager.end(session, StreamClose(CloseCode.NORMAL, "deleted",
                                                 "the session was deleted"), "deleted")
    return Response(status_code=204)
