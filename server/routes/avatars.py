"""``/v1/avatars``: what avatars the server has, their styles, and their style maps."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Response

from server.deps import AUTH, Key, State, errors

router = APIRouter(prefix="/v1/avatars", tags=["avatars"])
AvatarId = Annotated[str, Path(max_length=64)]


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
