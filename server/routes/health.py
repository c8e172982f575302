"""``/livez``, ``/readyz``, ``/metrics`` and ``/admin/drain``.

``/livez`` answers while the event loop turns and touches no model. ``/readyz`` is strict: 200
only once the bundles are verified, loaded and warmed, while not draining and with session
headroom; otherwise 503 with the reason as the error code (``loading``, ``bundle_invalid``,
``draining``, ``at_capacity``). ``?verbose=true`` adds each avatar's state.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse

from server.deps import AUTH, Key, State, errors
from server.errors import error_body

router = APIRouter(tags=["health"])


@router.get("/livez", summary="Liveness: the event loop turns")
async def livez() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/readyz", summary="Readiness: bundles loaded and warm, not draining, headroom",
            responses=errors(503))
async def readyz(state: State, verbose: bool = False) -> Any:
    avatars, manager = state.avatars, state.manager
    detail: dict[str, Any] = {}
    if verbose:
        detail["avatar_states"] = {**{a: "ready" for a in avatars.loaded},
                             **{a: f"failed: {why}" for a, why in avatars.failed.items()}}
    if not avatars.done:
        code, message = "loading", "the avatar bundles are still loading"
    elif not avatars.loaded:
        code, message = "bundle_invalid", "no avatar could be loaded: " + "; ".join(
            f"{a}: {why}" for a, why in avatars.failed.items())[:400]
    elif manager.draining:
        code, message = "draining", "the server is draining"
    elif manager.headroom <= 0:
        code, message = "at_capacity", f"all {manager.max_sessions} sessions are in use"
    else:
        return {"status": "ready", "avatars": sorted(avatars.loaded),
                "sessions": len(manager.sessions), "max_sessions": manager.max_sessions,
                "capacity": {a.id: capacity_summary(a) for a in avatars.loaded.values()},
                **detail}
    return JSONResponse(error_body(code, message, **detail), status_code=503,
                        headers={"Retry-After": "5"})


def capacity_summary(avatar: Any) -> dict[str, Any]:
    """What the avatar's calibration chose and measured (``/readyz``)."""
    cap = avatar.capacity
    return {"tier": cap.tier, "realtime": cap.realtime, "realtime_streams": cap.realtime_streams,
            "max_sessions": cap.max_sessions, "duty": cap.duty,
            "idle_ratio": round(cap.idle_ratio, 4), "cpu": cap.cpu,
            "tiers": cap.as_dict()["costs"],
            "headroom": round(avatar.engine.scheduler.headroom, 3)
            if avatar.engine.scheduler is not None else None}


@router.get("/metrics", summary="Prometheus metrics", response_class=Response,
            responses={200: {"content": {"text/plain": {}}}})
async def metrics(state: State) -> Response:
    return Response(state.metrics.render(),
                    media_type="text/plain; version=0.0.4; charset=utf-8")


@router.post("/admin/drain", status_code=202, responses=errors(*AUTH),
             summary="Drain: readiness 503, no new sessions; running utterances finish, then "
                     "every session closes with 1012")
async def drain(state: State, _: Key) -> dict[str, Any]:
    state.start_drain()
    return {"draining": True, "sessions": len(state.manager.sessions),
            "timeout_s": state.settings.drain_timeout_s}
