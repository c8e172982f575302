"""``/v1/avatars``: what avatars the server has, their styles and style maps, and the styles
made from an example (``avatar_runtime/session/named_styles.py``)."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Path, Response
from pydantic import BaseModel, ConfigDict, Field

from avatar_runtime.session.named_styles import MAX_REFERENCE_S, NAME
from server.deps import AUTH, Key, State, errors
from server.errors import NotFound

router = APIRouter(prefix="/v1/avatars", tags=["avatars"])
AvatarId = Annotated[str, Path(max_length=64)]
StyleName = Annotated[str, Path(max_length=64)]


class StyleFromExample(BaseModel):
    """A reference performance to name a style after."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    name: Annotated[str, Field(pattern=NAME.pattern)]
    """The style's name, then usable as ``{"preset": name}`` in ``say`` and ``set_style``."""
    params: Annotated[list[list[float]], Field(min_length=1, max_length=int(MAX_REFERENCE_S * 25))]
    """The reference: (frames, 518) parameters at the avatar's fps (a session's sidecar
    ``params``, one list per frame), at least 2.5 s and at most 60 s."""


class NamedStyleOut(BaseModel):
    name: str
    frames: int
    """Frames of the reference it was encoded from."""
    z_style: list[float]


@router.get("", summary="The avatars and their style presets", responses=errors(*AUTH))
async def list_avatars(state: State, _: Key) -> dict[str, Any]:
    return {"avatars": [a.summary() for a in state.avatars.loaded.values()],
            "default": state.avatars.default_id}


@router.get("/{avatar_id}", summary="One avatar: size, fps, dims, presets with 2-D points, "
            "style map", responses=errors(*AUTH, 404))
async def get_avatar(state: State, _: Key, avatar_id: AvatarId) -> dict[str, Any]:
    return state.avatars.get(avatar_id).summary()


@router.get("/{avatar_id}/style-map.png", response_class=Response,
            summary="The 2-D style map picture (presets marked); GET /v1/avatars/{id} gives "
                    "its extent and pixel box",
            responses={200: {"content": {"image/png": {}}}, **errors(*AUTH, 404)})
async def style_map(state: State, _: Key, avatar_id: AvatarId) -> Response:
    png = state.avatars.get(avatar_id).style_map_png()
    return Response(png, media_type="image/png",
                    headers={"Cache-Control": "public, max-age=3600"})


@router.post("/{avatar_id}/styles", status_code=201, response_model=NamedStyleOut,
             summary="Name a style after a reference performance (its z_style by the bundle's "
                     "style encoder); kept by this server process",
             responses=errors(*AUTH, 404, 409))
async def add_style(state: State, _: Key, avatar_id: AvatarId,
                    body: StyleFromExample) -> dict[str, Any]:
    library = state.avatars.get(avatar_id).engine.named_styles
    style = await asyncio.to_thread(library.add, body.name, body.params)
    return style.summary()


@router.get("/{avatar_id}/styles", summary="The styles named from examples on this process",
            responses=errors(*AUTH, 404))
async def list_styles(state: State, _: Key, avatar_id: AvatarId) -> dict[str, Any]:
    library = state.avatars.get(avatar_id).engine.named_styles
    return {"styles": [s.summary() for s in library.styles()], "cap": library.cap}


@router.delete("/{avatar_id}/styles/{name}", status_code=204, response_class=Response,
               summary="Forget a style named from an example", responses=errors(*AUTH, 404))
async def delete_style(state: State, _: Key, avatar_id: AvatarId, name: StyleName) -> Response:
    if not state.avatars.get(avatar_id).engine.named_styles.remove(name):
        raise NotFound(f"avatar {avatar_id!r} has no style named {name!r} from an example")
    return Response(status_code=204)
