"""Debug fault hooks for the reliability tests (``AVATAR_FAULTS=1``; production refuses them).

Each fault is armed by ``POST /debug/faults`` and, where it names one, hits one session only:

==================  ==========================================================================
``inference_error``  the next render of ``session`` (or, without one, of ``avatar``) raises in
                     the render worker, as an ORT failure would: that stream closes 1011
``block_render``     the next render of ``avatar`` holds its render worker ``seconds`` (a hung
                     model): every session of the process is late meanwhile, none drifts
``block_loop``       the event loop sleeps ``seconds`` synchronously (loop lag shows it)
``slow_encoder``     the next ``count`` encodes of ``session`` (or of every encoded stream)
                     each take ``seconds`` longer
``tts_error``        the next synthesis of ``avatar`` raises ``TTSError`` (say: 422 tts_failed)
``aligner_error``    the next alignment of a recording raises ``RecognizerUnavailableError``
                     (say: 503 recognizer_unavailable)
``crash``            the process dies by SIGKILL ``seconds`` after the reply (the supervisor's
                     restart is then the test)
==================  ==========================================================================

One-shot faults restore what they replaced when they fire, so an armed fault never outlives
its first victim. A listening session shows its style's idle loop, which is not rendered: a
render fault fires when the session next speaks.
"""

from __future__ import annotations

import asyncio
import os
import signal
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from avatar_runtime.errors import RecognizerUnavailableError, RenderError, TTSError

if TYPE_CHECKING:
    from server.app import ServerState

FaultKind = Literal["inference_error", "block_render", "block_loop", "slow_encoder",
                    "tts_error", "aligner_error", "crash"]


class Fault(BaseModel):
    """The body of ``POST /debug/faults``."""

    model_config = ConfigDict(extra="forbid")

    fault: FaultKind
    session: Annotated[str, Field(max_length=64)] | None = None
    """The session it hits (``inference_error``, ``slow_encoder``)."""
    avatar: Annotated[str, Field(max_length=64)] | None = None
    """The avatar it hits (default: the server's default avatar)."""
    seconds: Annotated[float, Field(ge=0, le=30)] = 1.0
    count: Annotated[int, Field(ge=1, le=10_000)] = 25
    """How many encodes ``slow_encoder`` slows."""


class SlowEncodes:
    """``slow_encoder`` armed for a connection: ``count`` encodes, each ``seconds`` late."""

    def __init__(self, seconds: float, count: int) -> None:
        self.seconds, self.left = seconds, count
        self._lock = threading.Lock()

    def wait(self) -> None:
        """Called by the encode thread before each encode."""
        with self._lock:
            if self.left <= 0:
                return
            self.left -= 1
        time.sleep(self.seconds)


def arm(state: ServerState, f: Fault) -> dict[str, str]:
    """Arm ``f`` (module docstring); returns what was armed.

    Raises:
        NotFound: an unknown session or avatar (from the managers).
    """
    if f.fault == "block_loop":
        time.sleep(f.seconds)  # on purpose: loop lag must show it
        return {"armed": "block_loop"}
    if f.fault == "crash":
        asyncio.get_running_loop().call_later(f.seconds, os.kill, os.getpid(), signal.SIGKILL)
        return {"armed": "crash"}
    if f.session is not None and f.fault in ("inference_error", "slow_encoder"):
        target = state.manager.get(f.session)
        if f.fault == "inference_error":
            target.runtime.fault = RenderError("injected fault: inference_error")
        else:
            target.slow_encodes = SlowEncodes(f.seconds, f.count)
        return {"armed": f.fault, "session": f.session}
    if f.fault == "slow_encoder":
        for s in state.manager.sessions.values():
            s.slow_encodes = SlowEncodes(f.seconds, f.count)
        return {"armed": "slow_encoder"}
    if f.fault == "aligner_error":
        from avatar_runtime.speech import default_aligner

        _once(default_aligner(), "align", RecognizerUnavailableError(
            "injected fault: aligner_error"))
        return {"armed": "aligner_error"}
    engine = state.avatars.get(f.avatar or state.avatars.default_id or "default").engine
    if f.fault == "tts_error":
        _once(engine.tts, "synthesize", TTSError("injected fault: tts_error"))
    elif f.fault == "inference_error":
        _once(engine, "refine", RenderError("injected fault: inference_error"))
    else:  # block_render: holds the render worker, as a hung model would
        _replace(engine, "prepare", lambda call: (time.sleep(f.seconds), call())[1])
    return {"armed": f.fault}


def _once(obj: object, name: str, exc: Exception) -> None:
    """``obj.name`` raises ``exc`` on its next call, then is itself again."""
    _replace(obj, name, lambda call: _raise(exc))


def _raise(exc: Exception) -> None:
    raise exc


def _replace(obj: object, name: str, once: Callable[[Callable], object]) -> None:
    """The next call of ``obj.name(...)`` is ``once(original)`` instead, which restores it."""
    original = getattr(obj, name)
    shadowed = name in vars(obj)

    def replaced(*args: object, **kwargs: object) -> object:
        if shadowed:
            setattr(obj, name, original)
        else:
            delattr(obj, name)
        return once(lambda: original(*args, **kwargs))

    setattr(obj, name, replaced)
