"""Debug-only routes (``AVATAR_FAULTS=1``, refused with ``AVATAR_ENV=production``).

``GET /debug/sessions`` lists the sessions; ``POST /debug/faults`` arms a fault for reliability
tests: ``inference_error`` (the next render of an avatar raises), ``block_loop`` (the event loop
sleeps ``seconds`` synchronously).
"""

from __future__ import annotations

import time
from typing import Annotated, Any, Literal

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from avatar_runtime.errors import RenderError
from server.deps import AUTH, Key, State, errors

router = APIRouter(prefix="/debug", tags=["debug"])


class Fault(BaseModel):
    model_config = ConfigDict(extra="forbid")

    fault: Literal["inference_error", "block_loop"]
    avatar: Annotated[str, Field(max_length=64)] | None = None
    seconds: Annotated[float, Field(ge=0, le=30)] = 1.0


@router.get("/sessions", responses=errors(*AUTH))
async def sessions(state: State, _: Key) -> dict[str, Any]:
    return {"sessions": [s.info() for s in state.manager.sessions.values()]}


@router.post("/faults", responses=errors(*AUTH, 404))
async def faults(state: State, _: Key, body: Fault) -> dict[str, str]:
    if body.fault == "block_loop":
        time.sleep(body.seconds)  # noqa: ASYNC251 (on purpose: loop lag must show it)
        return {"armed": "block_loop"}
    avatar = state.avatars.get(body.avatar or state.avatars.default_id or "default")
    engine = avatar.engine
    refine = engine.refine

    def failing(raster):  # noqa: ANN001, ANN202
        engine.refine = refine  # once
        raise RenderError("injected fault: inference_error")

    engine.refine = failing
    return {"armed": "inference_error"}
