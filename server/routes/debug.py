"""Debug-only routes (``AVATAR_FAULTS=1``, refused with ``AVATAR_ENV=production``).

``GET /debug/sessions`` lists the sessions; ``POST /debug/faults`` arms one of the fault hooks of
``server.faults`` for the reliability tests.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.deps import AUTH, Key, State, errors
from server.faults import Fault, arm

router = APIRouter(prefix="/debug", tags=["debug"])


@router.get("/sessions", responses=errors(*AUTH))
async def sessions(state: State, _: Key) -> dict[str, Any]:
    return {"sessions": [s.info() for s in state.manager.sessions.values()]}


@router.post("/faults", responses=errors(*AUTH, 404))
async def faults(state: State, _: Key, body: Fault) -> dict[str, str]:
    return arm(state, body)
